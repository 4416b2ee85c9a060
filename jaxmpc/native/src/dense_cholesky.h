// The interior point method's linear algebra (interior_point.h), in double: a dense Cholesky
// factorization with a pivot floor (dynamic regularization: a pivot that roundoff drove to or
// below zero is replaced, so every factorization is defined) and its two triangular solves.
// No XLA include.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

namespace jaxmpc {

// M (n, n) row-major symmetric (lower triangle read) -> L (row-major lower, overwrites M).
// A pivot below `floor_rel` times the largest diagonal is set to that value; returns how many
// were (0 for a positive definite M with room to spare).
inline int64_t cholesky_floored(int64_t n, double* M, double floor_rel) {
  double diag_max = 0;
  for (int64_t i = 0; i < n; ++i) diag_max = std::fmax(diag_max, std::fabs(M[i * n + i]));
  const double floor = floor_rel * (diag_max > 0 ? diag_max : 1.0);
  int64_t floored = 0;
  for (int64_t j = 0; j < n; ++j) {
    double* lj = M + j * n;
    double d = lj[j];
    for (int64_t k = 0; k < j; ++k) d -= lj[k] * lj[k];
    if (!(d > floor)) d = floor, ++floored;
    const double ljj = std::sqrt(d), inv = 1.0 / ljj;
    lj[j] = ljj;
    for (int64_t i = j + 1; i < n; ++i) {
      double* li = M + i * n;
      double s = li[j];
#pragma omp simd reduction(- : s)
      for (int64_t k = 0; k < j; ++k) s -= li[k] * lj[k];
      li[j] = s * inv;
    }
  }
  return floored;
}

// x = L'^-1 L^-1 x in place (L from cholesky_floored).
inline void cholesky_solve(int64_t n, const double* L, double* x) {
  for (int64_t i = 0; i < n; ++i) {
    const double* li = L + i * n;
    double s = x[i];
    for (int64_t k = 0; k < i; ++k) s -= li[k] * x[k];
    x[i] = s / li[i];
  }
  for (int64_t i = n - 1; i >= 0; --i) {
    const double xi = x[i] / L[i * n + i];
    x[i] = xi;
    const double* li = L + i * n;
    for (int64_t k = 0; k < i; ++k) x[k] -= li[k] * xi;
  }
}

}  // namespace jaxmpc
