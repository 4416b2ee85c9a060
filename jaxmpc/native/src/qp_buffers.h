// The FFI view of a (batched) QP, shared by the handlers of qp_solve_ffi.cc and
// qp_check_ffi.cc: its five data arguments, bound in one order, and its sizes from g (..., n)
// and C (..., m, n): n, m, p = m + n (the rows of [C; I]) and the batch (the product of the
// leading dimensions, not element_count / n: n may be 0).
#pragma once

#include <cstddef>
#include <cstdint>

#include "xla/ffi/api/ffi.h"

namespace jaxmpc {

// The binding's first five arguments: H (..., n, n), g (..., n), C (..., m, n), lo, hi
// (..., p); each handler appends its own arguments, attributes and results.
template <xla::ffi::DataType DT>
constexpr auto qp_data_args() {
  using Buffer = xla::ffi::Buffer<DT>;
  return xla::ffi::Ffi::Bind()
      .template Arg<Buffer>()   // H
      .template Arg<Buffer>()   // g
      .template Arg<Buffer>()   // C
      .template Arg<Buffer>()   // lo
      .template Arg<Buffer>();  // hi
}

struct BatchSizes {
  int64_t n = 0, m = 0, p = 0, batch = 1;
};

// False for bad ranks (g below 1, C below 2).
template <typename G, typename CC>
bool batch_sizes(const G& g, const CC& C, BatchSizes& out) {
  auto gd = g.dimensions();
  auto cd = C.dimensions();
  if (gd.size() < 1 || cd.size() < 2) return false;
  out.n = gd[gd.size() - 1], out.m = cd[cd.size() - 2], out.p = out.m + out.n;
  out.batch = 1;
  for (std::size_t k = 0; k + 1 < gd.size(); ++k) out.batch *= gd[k];
  return true;
}

}  // namespace jaxmpc
