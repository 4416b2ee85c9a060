// The interior point method's reduced system (interior_point.h), in double: the scaled
// problem's products with A = [C; I] and H, and the one matrix of every step,
//   M = H + C' diag(D_C) C + diag(D_box) + eps I   (D (p,), set by the caller),
// factored by a Cholesky factorization with a pivot floor (dense_cholesky.h) and solved with
// one step of iterative refinement. No XLA include.
#pragma once

#include <cstdint>
#include <vector>

#include "dense_cholesky.h"

namespace jaxmpc {

struct ReducedSystem {
  static constexpr double pivot_floor = 1e-14;  // relative to the largest diagonal
  int64_t n = 0, m = 0, p = 0;
  std::vector<double> H, g, C;  // (n, n), (n,), (m, n) row-major
  std::vector<double> D, M, t, w, rhs;  // D, w (p); M (n, n): L after `factor`; t, rhs (n)

  // a' v over n entries (the row products of A_mul and H_mul).
  static double dot(const double* a, const double* v, int64_t n) {
    double acc = 0;
#pragma omp simd reduction(+ : acc)
    for (int64_t j = 0; j < n; ++j) acc += a[j] * v[j];
    return acc;
  }

  void A_mul(const double* v, double* out) const {
    for (int64_t i = 0; i < m; ++i) out[i] = dot(&C[i * n], v, n);
    for (int64_t j = 0; j < n; ++j) out[m + j] = v[j];
  }

  // out = A' v (+ out where `add`).
  void At_mul(const double* v, double* out, bool add = false) const {
    for (int64_t j = 0; j < n; ++j) out[j] = (add ? out[j] : 0.0) + v[m + j];
    for (int64_t i = 0; i < m; ++i) {
      const double vi = v[i];
      if (vi == 0) continue;
      const double* c = &C[i * n];
      for (int64_t j = 0; j < n; ++j) out[j] += c[j] * vi;
    }
  }

  void H_mul(const double* v, double* out) const {
    for (int64_t i = 0; i < n; ++i) out[i] = dot(&H[i * n], v, n);
  }

  // L of M = H + C' diag(W_C) C + diag(W_box + eps) (W = D), in M.
  void factor(double eps) {
    for (int64_t i = 0; i < n; ++i)
      for (int64_t j = 0; j <= i; ++j) M[i * n + j] = H[i * n + j];
    for (int64_t r_ = 0; r_ < m; ++r_) {
      const double d = D[r_];
      if (d == 0) continue;
      const double* c = &C[r_ * n];
      for (int64_t i = 0; i < n; ++i) {
        const double ci = d * c[i];
        if (ci == 0) continue;
        double* mi = &M[i * n];
        for (int64_t j = 0; j <= i; ++j) mi[j] += ci * c[j];
      }
    }
    for (int64_t i = 0; i < n; ++i) M[i * n + i] += D[m + i] + eps;
    cholesky_floored(n, M.data(), pivot_floor);
  }

  // x = M^-1 b with one step of iterative refinement against M applied as H + A'DA + eps.
  void solve(const double* b, double* out, double eps) {
    for (int64_t k = 0; k < n; ++k) out[k] = b[k];
    cholesky_solve(n, M.data(), out);
    H_mul(out, t.data());
    A_mul(out, w.data());
    for (int64_t i = 0; i < p; ++i) w[i] *= D[i];
    At_mul(w.data(), t.data(), true);
    for (int64_t k = 0; k < n; ++k) rhs[k] = b[k] - t[k] - eps * out[k];
    cholesky_solve(n, M.data(), rhs.data());
    for (int64_t k = 0; k < n; ++k) out[k] += rhs[k];
  }

};

}  // namespace jaxmpc
