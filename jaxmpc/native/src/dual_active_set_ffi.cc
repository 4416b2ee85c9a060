// The XLA FFI handlers of the dual active-set kernel (dual_active_set.h): unpack the buffers,
// run one Solver per problem of the batch (the batch spread over the threads of
// thread_pool.h), write the outputs. No algorithm here.
//
// Arguments H (..., n, n), g (..., n), C (..., m, n), lo, hi (..., p) with p = m + n (the rows
// of [C; I]); attributes tol (floored in the kernel) and max_iter. Results z (..., n), y, act_lo,
// act_hi (..., p), residuals (..., 3) = (accepted 1/0, primal residual, dual residual) of the
// acceptance test (qp_check.h), status (...) a jaxmpc.QPStatus code (qp_status.h) and
// iterations (...).
//
// The acceptance test alone (qp_check.h), for a candidate computed elsewhere (the JAX
// active-set rounds on a CPU): arguments H, g, C, lo, hi as above, z (..., n), y (..., p),
// convex (...) int32 (1: H shown positive semidefinite); attribute tol. Results verdict
// (..., 3) = (accepted 1/0, primal residual, dual residual), excess and limit (..., 2, p)
// (lower sides first), as jaxmpc.solvers.accept's Verdict.

#include <cstdint>

#include "dual_active_set.h"
#include "qp_status.h"
#include "thread_pool.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// The fewest problems a task of the thread pool takes (thread_pool.h).
constexpr int64_t kMinChunk = 4;

// The sizes of a (batched) problem from g (..., n) and C (..., m, n); false for bad ranks.
struct Sizes {
  int64_t n = 0, m = 0, p = 0, batch = 1;
};

template <typename G, typename CC>
bool sizes_of(const G& g, const CC& C, Sizes& out) {
  auto gd = g.dimensions();
  auto cd = C.dimensions();
  if (gd.size() < 1 || cd.size() < 2) return false;
  out.n = gd[gd.size() - 1], out.m = cd[cd.size() - 2], out.p = out.m + out.n;
  // The batch from the leading dimensions (not element_count / n: n may be 0).
  out.batch = 1;
  for (size_t k = 0; k + 1 < gd.size(); ++k) out.batch *= gd[k];
  return true;
}

template <ffi::DataType DT>
ffi::Error dual_active_set_impl(ffi::Buffer<DT> H, ffi::Buffer<DT> g, ffi::Buffer<DT> C,
                                ffi::Buffer<DT> lo, ffi::Buffer<DT> hi, double tol,
                                int64_t max_iter, ffi::ResultBuffer<DT> z,
                                ffi::ResultBuffer<DT> y, ffi::ResultBuffer<DT> act_lo,
                                ffi::ResultBuffer<DT> act_hi,
                                ffi::ResultBuffer<DT> residuals,
                                ffi::ResultBuffer<ffi::S32> status,
                                ffi::ResultBuffer<ffi::S32> iterations) {
  using T = ffi::NativeType<DT>;
  Sizes sz;
  if (!sizes_of(g, C, sz))
    return ffi::Error::InvalidArgument("dual_active_set: g must have rank >= 1, C >= 2");
  const int64_t n = sz.n, m = sz.m, p = sz.p, batch = sz.batch;
  // Problems independent of each other, each solved by its thread's own Solver (a workspace
  // only: the results do not depend on which thread solves which problem, nor on the number
  // of threads).
  auto solve = [&](int64_t begin, int64_t end) {
    static thread_local jaxmpc::Solver<T> s;
    for (int64_t b = begin; b < end; ++b) {
      s.reset(n, m, H.typed_data() + b * n * n, g.typed_data() + b * n,
              C.typed_data() + b * m * n, lo.typed_data() + b * p, hi.typed_data() + b * p);
      int64_t its = 0;
      const jaxmpc::Exit exit = s.solve(static_cast<T>(tol), max_iter, &its);
      T* yb = y->typed_data() + b * p;
      T* res = residuals->typed_data() + b * 3;
      s.outputs(z->typed_data() + b * n, yb, act_lo->typed_data() + b * p,
                act_hi->typed_data() + b * p);
      const jaxmpc::Verdict<T> v = s.verdict(static_cast<T>(tol), yb);
      res[0] = v.ok ? T(1) : T(0);
      res[1] = v.primal_residual;
      res[2] = v.dual_residual;
      status->typed_data()[b] = jaxmpc::qp_status(exit, v.ok);
      iterations->typed_data()[b] = static_cast<int32_t>(its);
    }
  };
  if (!jaxmpc::parallel_for(batch, kMinChunk, solve))
    return ffi::Error::Internal("dual_active_set: a solve failed (out of memory?)");
  return ffi::Error::Success();
}

template <ffi::DataType DT>
constexpr auto dual_active_set_binding() {
  return ffi::Ffi::Bind()
      .template Arg<ffi::Buffer<DT>>()  // H (n, n)
      .template Arg<ffi::Buffer<DT>>()  // g (n,)
      .template Arg<ffi::Buffer<DT>>()  // C (m, n)
      .template Arg<ffi::Buffer<DT>>()  // lo (p,)
      .template Arg<ffi::Buffer<DT>>()  // hi (p,)
      .template Attr<double>("tol")
      .template Attr<int64_t>("max_iter")
      .template Ret<ffi::Buffer<DT>>()  // z (n,)
      .template Ret<ffi::Buffer<DT>>()  // y (p,)
      .template Ret<ffi::Buffer<DT>>()  // act_lo (p,)
      .template Ret<ffi::Buffer<DT>>()  // act_hi (p,)
      .template Ret<ffi::Buffer<DT>>()  // (ok, primal residual, dual residual) (3,)
      .template Ret<ffi::Buffer<ffi::S32>>()  // status (): jaxmpc.QPStatus
      .template Ret<ffi::Buffer<ffi::S32>>();  // iterations ()
}

template <ffi::DataType DT>
ffi::Error qp_check_impl(ffi::Buffer<DT> H, ffi::Buffer<DT> g, ffi::Buffer<DT> C,
                         ffi::Buffer<DT> lo, ffi::Buffer<DT> hi, ffi::Buffer<DT> z,
                         ffi::Buffer<DT> y, ffi::Buffer<ffi::S32> convex, double tol,
                         ffi::ResultBuffer<DT> verdict, ffi::ResultBuffer<DT> excess,
                         ffi::ResultBuffer<DT> limit) {
  using T = ffi::NativeType<DT>;
  Sizes sz;
  if (!sizes_of(g, C, sz))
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
  if (!jaxmpc::parallel_for(batch, 4 * kMinChunk, check))
    return ffi::Error::Internal("qp_check: a check failed (out of memory?)");
  return ffi::Error::Success();
}

template <ffi::DataType DT>
constexpr auto qp_check_binding() {
  return ffi::Ffi::Bind()
      .template Arg<ffi::Buffer<DT>>()  // H (n, n)
      .template Arg<ffi::Buffer<DT>>()  // g (n,)
      .template Arg<ffi::Buffer<DT>>()  // C (m, n)
      .template Arg<ffi::Buffer<DT>>()  // lo (p,)
      .template Arg<ffi::Buffer<DT>>()  // hi (p,)
      .template Arg<ffi::Buffer<DT>>()  // z (n,)
      .template Arg<ffi::Buffer<DT>>()  // y (p,)
      .template Arg<ffi::Buffer<ffi::S32>>()  // convex ()
      .template Attr<double>("tol")
      .template Ret<ffi::Buffer<DT>>()  // (ok, primal residual, dual residual) (3,)
      .template Ret<ffi::Buffer<DT>>()  // excess (2, p)
      .template Ret<ffi::Buffer<DT>>();  // limit (2, p)
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_dual_active_set_f64, dual_active_set_impl<ffi::F64>,
                              dual_active_set_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_dual_active_set_f32, dual_active_set_impl<ffi::F32>,
                              dual_active_set_binding<ffi::F32>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_check_f64, qp_check_impl<ffi::F64>,
                              qp_check_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_check_f32, qp_check_impl<ffi::F32>,
                              qp_check_binding<ffi::F32>());
