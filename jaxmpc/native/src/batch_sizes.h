// The sizes of a (batched) QP of the FFI handlers (qp_solve_ffi.cc, qp_check_ffi.cc), from
// g (..., n) and C (..., m, n): n, m, p = m + n (the rows of [C; I]) and the batch (the
// product of the leading dimensions, not element_count / n: n may be 0).
#pragma once

#include <cstddef>
#include <cstdint>

namespace jaxmpc {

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
