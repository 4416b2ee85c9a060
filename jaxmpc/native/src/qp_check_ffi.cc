// The XLA FFI handler of the acceptance test alone (qp_check.h), for a candidate computed
// elsewhere (the JAX active-set rounds on a CPU). No algorithm here; the solves are
// qp_solve_ffi.cc's.
//
// Arguments H (..., n, n), g (..., n), C (..., m, n), lo, hi (..., p) with p = m + n (the rows
// of [C; I]), z (..., n), y (..., p), convex (...) int32 (1: H shown positive semidefinite);
// attribute tol. Results verdict (..., 3) = (accepted 1/0, primal residual, dual residual),
// excess and limit (..., 2, p) (lower sides first), as jaxmpc.solvers.accept's Verdict.

#include <cstdint>

#include "qp_buffers.h"
#include "qp_check.h"
#include "thread_pool.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// The fewest problems a task of the thread pool takes (thread_pool.h).
constexpr int64_t kMinChunk = 16;

template <ffi::DataType DT>
ffi::Error qp_check_impl(ffi::Buffer<DT> H, ffi::Buffer<DT> g, ffi::Buffer<DT> C,
                         ffi::Buffer<DT> lo, ffi::Buffer<DT> hi, ffi::Buffer<DT> z,
                         ffi::Buffer<DT> y, ffi::Buffer<ffi::S32> convex, double tol,
                         ffi::ResultBuffer<DT> verdict, ffi::ResultBuffer<DT> excess,
                         ffi::ResultBuffer<DT> limit) {
  using T = ffi::NativeType<DT>;
  jaxmpc::BatchSizes sz;
  if (!jaxmpc::batch_sizes(g, C, sz))
    return ffi::Error::InvalidArgument("qp_check: g must have rank >= 1, C >= 2");
  const int64_t n = sz.n, m = sz.m, p = sz.p, batch = sz.batch;
  auto check = [&](int64_t begin, int64_t end) {
    static thread_local jaxmpc::CheckWork<T> work;
    for (int64_t b = begin; b < end; ++b) {
      const jaxmpc::Verdict<T> v = jaxmpc::accept(
          n, m, H.typed_data() + b * n * n, g.typed_data() + b * n, C.typed_data() + b * m * n,
          lo.typed_data() + b * p, hi.typed_data() + b * p, z.typed_data() + b * n,
          y.typed_data() + b * p, static_cast<T>(tol), convex.typed_data()[b] != 0, work,
          excess->typed_data() + b * 2 * p, limit->typed_data() + b * 2 * p);
      T* out = verdict->typed_data() + b * 3;
      out[0] = v.ok ? T(1) : T(0);
      out[1] = v.primal_residual;
      out[2] = v.dual_residual;
    }
  };
  if (!jaxmpc::parallel_for(batch, kMinChunk, check))
    return ffi::Error::Internal("qp_check: a check failed (out of memory?)");
  return ffi::Error::Success();
}

template <ffi::DataType DT>
constexpr auto qp_check_binding() {
  return jaxmpc::qp_data_args<DT>()  // H, g, C, lo, hi
      .template Arg<ffi::Buffer<DT>>()  // z (n,)
      .template Arg<ffi::Buffer<DT>>()  // y (p,)
      .template Arg<ffi::Buffer<ffi::S32>>()  // convex ()
      .template Attr<double>("tol")
      .template Ret<ffi::Buffer<DT>>()  // (ok, primal residual, dual residual) (3,)
      .template Ret<ffi::Buffer<DT>>()  // excess (2, p)
      .template Ret<ffi::Buffer<DT>>();  // limit (2, p)
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_check_f64, qp_check_impl<ffi::F64>,
                              qp_check_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_check_f32, qp_check_impl<ffi::F32>,
                              qp_check_binding<ffi::F32>());
