// The XLA FFI handlers of the whole CPU QP solve: the dual active-set kernel
// (dual_active_set.h) and, where its answer is not accepted, the interior point method
// (interior_point.h), in one call; and the certificate tests alone (qp_certificate.h), for
// the tests. No algorithm here.
//
// qp_solve: arguments H (..., n, n), g (..., n), C (..., m, n), lo, hi (..., p) with p = m + n
// (the rows of [C; I]); attributes tol (floored in the kernel), max_iter (the kernel's limit
// on sides added), ipm_max_iter and stages (1: the kernel alone, 2: the interior point method
// alone, 3: the kernel, then the interior point method where it was not accepted). Results
// z (..., n), y, act_lo, act_hi (..., p), residuals (..., 3) = (accepted 1/0, primal residual,
// dual residual) of the acceptance test (qp_check.h), status (...) a jaxmpc.QPStatus code
// (qp_status.h) and iterations (...) (sides the kernel added plus interior point
// iterations). The batch is spread over the threads of thread_pool.h, each problem solved by
// its thread's own workspace (results independent of the thread count).
//
// qp_certificate: arguments H, g, C, lo, hi as above, y (..., p), d (..., n); result (..., 3)
// int32: is_convex(H), primal_certificate(y), dual_certificate(d).
//
// jaxmpc_native_ipm_solves(): how many interior point solves this library ran (all threads;
// a diagnostic counter the tests read to see whether the fallback ran).

#include <atomic>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "qp_buffers.h"
#include "dual_active_set.h"
#include "interior_point.h"
#include "qp_certificate.h"
#include "qp_status.h"
#include "thread_pool.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

std::atomic<int64_t> ipm_solves{0};

constexpr int64_t kMinChunk = 4;

// drop_huge_bounds into lo, hi.
template <typename T>
void sanitize(const T* lo_in, const T* hi_in, int64_t p, std::vector<T>& lo, std::vector<T>& hi) {
  const T huge = T(jaxmpc::NO_BOUND), inf = std::numeric_limits<T>::infinity();
  lo.resize(p), hi.resize(p);
  for (int64_t i = 0; i < p; ++i) {
    lo[i] = lo_in[i] <= -huge ? -inf : lo_in[i];
    hi[i] = hi_in[i] >= huge ? inf : hi_in[i];
  }
}

template <ffi::DataType DT>
ffi::Error qp_solve_impl(ffi::Buffer<DT> H, ffi::Buffer<DT> g, ffi::Buffer<DT> C,
                         ffi::Buffer<DT> lo, ffi::Buffer<DT> hi, double tol, int64_t max_iter,
                         int64_t ipm_max_iter, int64_t stages, ffi::ResultBuffer<DT> z,
                         ffi::ResultBuffer<DT> y, ffi::ResultBuffer<DT> act_lo,
                         ffi::ResultBuffer<DT> act_hi, ffi::ResultBuffer<DT> residuals,
                         ffi::ResultBuffer<ffi::S32> status,
                         ffi::ResultBuffer<ffi::S32> iterations) {
  using T = ffi::NativeType<DT>;
  jaxmpc::BatchSizes sz;
  if (!jaxmpc::batch_sizes(g, C, sz))
    return ffi::Error::InvalidArgument("qp_solve: g must have rank >= 1, C >= 2");
  if (stages < 1 || stages > 3) return ffi::Error::InvalidArgument("qp_solve: stages in 1..3");
  const int64_t n = sz.n, m = sz.m, p = sz.p;
  auto solve = [&](int64_t begin, int64_t end) {
    static thread_local jaxmpc::Solver<T> kernel;
    static thread_local jaxmpc::InteriorPoint<T> ipm;
    static thread_local std::vector<T> lo_s, hi_s;
    for (int64_t b = begin; b < end; ++b) {
      const T *Hb = H.typed_data() + b * n * n, *gb = g.typed_data() + b * n,
              *Cb = C.typed_data() + b * m * n;
      T *zb = z->typed_data() + b * n, *yb = y->typed_data() + b * p,
        *lob = act_lo->typed_data() + b * p, *hib = act_hi->typed_data() + b * p,
        *res = residuals->typed_data() + b * 3;
      int32_t* st = status->typed_data() + b;
      int64_t its = 0;
      if (stages & 1) {
        kernel.reset(n, m, Hb, gb, Cb, lo.typed_data() + b * p, hi.typed_data() + b * p);
        const jaxmpc::Exit exit = kernel.solve(static_cast<T>(tol), max_iter, &its);
        kernel.outputs(zb, yb, lob, hib);
        const jaxmpc::Verdict<T> v = kernel.verdict(static_cast<T>(tol), yb);
        res[0] = v.ok ? T(1) : T(0), res[1] = v.primal_residual, res[2] = v.dual_residual;
        *st = jaxmpc::qp_status(exit, v.ok);
        if (v.ok || !(stages & 2)) {
          iterations->typed_data()[b] = static_cast<int32_t>(its);
          continue;
        }
      }
      sanitize(lo.typed_data() + b * p, hi.typed_data() + b * p, p, lo_s, hi_s);
      int64_t ipm_its = 0;
      ipm_solves.fetch_add(1, std::memory_order_relaxed);
      *st = ipm.run(n, m, Hb, gb, Cb, lo_s.data(), hi_s.data(), static_cast<T>(tol),
                    ipm_max_iter, zb, yb, lob, hib, &ipm_its);
      res[0] = *st == jaxmpc::SOLVED ? T(1) : T(0);
      res[1] = ipm.verdict.primal_residual, res[2] = ipm.verdict.dual_residual;
      iterations->typed_data()[b] = static_cast<int32_t>(its + ipm_its);
    }
  };
  if (!jaxmpc::parallel_for(sz.batch, kMinChunk, solve))
    return ffi::Error::Internal("qp_solve: a solve failed (out of memory?)");
  return ffi::Error::Success();
}

template <ffi::DataType DT>
constexpr auto qp_solve_binding() {
  return jaxmpc::qp_data_args<DT>()  // H, g, C, lo, hi
      .template Attr<double>("tol")
      .template Attr<int64_t>("max_iter")
      .template Attr<int64_t>("ipm_max_iter")
      .template Attr<int64_t>("stages")
      .template Ret<ffi::Buffer<DT>>()  // z (n,)
      .template Ret<ffi::Buffer<DT>>()  // y (p,)
      .template Ret<ffi::Buffer<DT>>()  // act_lo (p,)
      .template Ret<ffi::Buffer<DT>>()  // act_hi (p,)
      .template Ret<ffi::Buffer<DT>>()  // (ok, primal residual, dual residual) (3,)
      .template Ret<ffi::Buffer<ffi::S32>>()  // status ()
      .template Ret<ffi::Buffer<ffi::S32>>();  // iterations ()
}

template <ffi::DataType DT>
ffi::Error qp_certificate_impl(ffi::Buffer<DT> H, ffi::Buffer<DT> g, ffi::Buffer<DT> C,
                               ffi::Buffer<DT> lo, ffi::Buffer<DT> hi, ffi::Buffer<DT> y,
                               ffi::Buffer<DT> d, ffi::ResultBuffer<ffi::S32> out) {
  using T = ffi::NativeType<DT>;
  jaxmpc::BatchSizes sz;
  if (!jaxmpc::batch_sizes(g, C, sz))
    return ffi::Error::InvalidArgument("qp_certificate: g must have rank >= 1, C >= 2");
  const int64_t n = sz.n, m = sz.m, p = sz.p;
  std::vector<T> work;
  for (int64_t b = 0; b < sz.batch; ++b) {
    const T *Hb = H.typed_data() + b * n * n, *gb = g.typed_data() + b * n,
            *Cb = C.typed_data() + b * m * n, *lb = lo.typed_data() + b * p,
            *hb = hi.typed_data() + b * p;
    int32_t* o = out->typed_data() + b * 3;
    o[0] = jaxmpc::is_convex(n, Hb, work);
    o[1] = jaxmpc::primal_certificate(n, m, Cb, lb, hb, y.typed_data() + b * p, work);
    o[2] = jaxmpc::dual_certificate(n, m, Hb, gb, Cb, lb, hb, d.typed_data() + b * n, work);
  }
  return ffi::Error::Success();
}

template <ffi::DataType DT>
constexpr auto qp_certificate_binding() {
  return jaxmpc::qp_data_args<DT>()  // H, g, C, lo, hi
      .template Arg<ffi::Buffer<DT>>()  // y (p,)
      .template Arg<ffi::Buffer<DT>>()  // d (n,)
      .template Ret<ffi::Buffer<ffi::S32>>();  // (convex, primal, dual) (3,)
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_solve_f64, qp_solve_impl<ffi::F64>,
                              qp_solve_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_solve_f32, qp_solve_impl<ffi::F32>,
                              qp_solve_binding<ffi::F32>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_certificate_f64, qp_certificate_impl<ffi::F64>,
                              qp_certificate_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_qp_certificate_f32, qp_certificate_impl<ffi::F32>,
                              qp_certificate_binding<ffi::F32>());

extern "C" JAXMPC_EXPORT int64_t jaxmpc_native_ipm_solves() {
  return ipm_solves.load(std::memory_order_relaxed);
}
