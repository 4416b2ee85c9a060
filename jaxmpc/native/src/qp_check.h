// The acceptance test of jaxmpc.solve_qp in C++: the same formulas as the JAX function
// `accept` of jaxmpc/solvers/_acceptance.py (its module docstring states them), compared with
// it in tests/test_native.py. No XLA include: plain arrays in, a verdict out.
//
// The problem: min 1/2 z'Hz + g'z s.t. lo <= A z <= hi, A = [C; I] (p = m + n rows), H (n, n),
// C (m, n) row-major; lo, hi (p,) with huge bounds already infinite; y (p,) the row
// multipliers, positive on an upper side. With a = A z, mag = |A| |z|, scale_i = min(1,
// max_j |A_ij|) (1 on a box row), tol floored and rho = ROUNDOFF_EPS eps:
//   a finite side passes where its violation <= tol (scale_i + |bound|) + rho mag_i;
//   column j passes where |Hs z + g + A'y|_j <= tol (1 + max(|g_j|, (|Hs||z|)_j, (|A|'|y|)_j));
//   a side passes complementarity where y_rel * slack_rel <= tol, y_rel = its multiplier's
//   part (y+ above, y- below) / (1 + max|y|), slack_rel = (its slack)+ / (scale_i + |bound| +
//   mag_i), 1 on an infinite side;
//   everything finite (H, g, C, z, y; no NaN bound) and `convex` (H factored).
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "qp_status.h"

namespace jaxmpc {

// s = c . v and mag = |c| . |v| over k < n, in one read of the row (the kernel's stopping
// rule and the test use this one function: the same a and mag to the last bit).
template <typename T>
inline void row_dot_mag(const T* __restrict c, const T* __restrict v, int64_t n, T& s, T& mag) {
  T a = 0, b = 0;
#pragma omp simd reduction(+ : a, b)
  for (int64_t k = 0; k < n; ++k) a += c[k] * v[k], b += std::fabs(c[k]) * std::fabs(v[k]);
  s = a;
  mag = b;
}

// min(1, max_j |c_j|) of a row of C (0 for a zero row, as jnp.max(initial=0)).
template <typename T>
inline T row_scale(const T* c, int64_t n) {
  T s = 0;
  for (int64_t k = 0; k < n; ++k) s = std::fabs(c[k]) > s ? std::fabs(c[k]) : s;
  return s < T(1) ? s : T(1);
}

// One side's limit: the violation the test allows.
template <typename T>
inline T side_limit(T bound, T scale, T mag, T tol) {
  return tol * (scale + std::fabs(bound)) + roundoff<T>() * mag;
}

// One side's excess over its limit (> 0: violated beyond the test): `viol` = lo - a or a - hi.
template <typename T>
inline T side_excess(T viol, T bound, T scale, T mag, T tol) {
  return viol - side_limit(bound, scale, mag, tol);
}

template <typename T>
struct Verdict {
  bool ok = false;
  T primal_residual = 0;  // max(0, max violation); NaN where a violation is NaN
  T dual_residual = 0;    // max_j |Hs z + g + A'y|_j; NaN where one is NaN
};

// Work arrays of `accept` (kept between calls: no allocation once the largest problem ran).
template <typename T>
struct CheckWork {
  std::vector<T> r, Hz_abs, Aty_abs;
};

template <typename T>
inline bool all_finite(const T* x, int64_t len) {
  for (int64_t k = 0; k < len; ++k)
    if (!std::isfinite(x[k])) return false;
  return true;
}

template <typename T>
inline bool any_nan(const T* x, int64_t len) {
  for (int64_t k = 0; k < len; ++k)
    if (std::isnan(x[k])) return true;
  return false;
}

// NaN-propagating max (jnp.max): std::fmax would drop a NaN.
template <typename T>
inline T nan_max(T a, T b) {
  if (std::isnan(a) || std::isnan(b)) return std::numeric_limits<T>::quiet_NaN();
  return a > b ? a : b;
}

// `excess`, `limit` (2 p each, lower sides first; nullptr: not written) receive each side's
// excess over its limit (-inf on an infinite side) and the limit, as the JAX Verdict's.
template <typename T>
Verdict<T> accept(int64_t n, int64_t m, const T* H, const T* g, const T* C, const T* lo,
                  const T* hi, const T* z, const T* y, T tol, bool convex, CheckWork<T>& w,
                  T* excess = nullptr, T* limit = nullptr) {
  const int64_t p = m + n;
  tol = floor_tol(tol);
  Verdict<T> out;
  bool ok = convex;
  // Everything finite (the JAX test's sum of H, g, C, z, y; elementwise here).
  ok = ok && all_finite(H, n * n) && all_finite(g, n) && all_finite(C, m * n) &&
       all_finite(z, n) && all_finite(y, p) && !any_nan(lo, p) && !any_nan(hi, p);
  T y_max = 0;
  for (int64_t i = 0; i < p; ++i) y_max = nan_max(y_max, std::fabs(y[i]));
  const T y_den = T(1) + y_max;
  // Stationarity: r = Hs z + g + C'y_C + y_box, with |Hs||z| and |C|'|y_C| + |y_box|.
  w.r.assign(g, g + n);
  w.Hz_abs.assign(n, T(0));
  w.Aty_abs.assign(n, T(0));
  for (int64_t i = 0; i < n; ++i) {
    w.r[i] += y[m + i];
    w.Aty_abs[i] = std::fabs(y[m + i]);
  }
  for (int64_t i = 0; i < n; ++i) {
    const T* Hi = H + i * n;
    T s = 0, sa = 0;
    for (int64_t j = 0; j < n; ++j) {
      const T h = T(0.5) * (Hi[j] + H[j * n + i]);
      s += h * z[j];
      sa += std::fabs(h) * std::fabs(z[j]);
    }
    w.r[i] += s;
    w.Hz_abs[i] = sa;
  }
  // Rows: the primal test and complementarity per side; C'y_C on the way.
  T p_res = 0;
  bool p_nan = false;
  for (int64_t i = 0; i < p; ++i) {
    T a, mag, scale;
    if (i < m) {
      const T* Ci = C + i * n;
      row_dot_mag(Ci, z, n, a, mag);
      scale = row_scale(Ci, n);
      const T yi = y[i], ayi = std::fabs(yi);
      for (int64_t j = 0; j < n; ++j) {
        w.r[j] += Ci[j] * yi;
        w.Aty_abs[j] += std::fabs(Ci[j]) * ayi;
      }
    } else {
      a = z[i - m];
      mag = std::fabs(a);
      scale = 1;
    }
    const T y_lo = (-y[i] > 0 ? -y[i] : T(0)) / y_den;
    const T y_hi = (y[i] > 0 ? y[i] : T(0)) / y_den;
    for (int side = 0; side < 2; ++side) {
      const T b = side == 0 ? lo[i] : hi[i];
      const T y_rel = side == 0 ? y_lo : y_hi;
      T slack_rel = 1;
      if (limit) limit[side * p + i] = side_limit(std::isfinite(b) ? b : T(0), scale, mag, tol);
      if (excess) excess[side * p + i] = -std::numeric_limits<T>::infinity();
      if (std::isfinite(b)) {
        const T viol = side == 0 ? b - a : a - b;
        if (std::isnan(viol)) p_nan = true;
        p_res = viol > p_res ? viol : p_res;
        const T over = side_excess(viol, b, scale, mag, tol);
        if (excess) excess[side * p + i] = over;
        if (!(over <= T(0))) ok = false;
        const T denom = scale + std::fabs(b) + mag;  // 0 only for an empty row at 0
        slack_rel = (-viol > 0 ? -viol : T(0)) / (denom > T(0) ? denom : T(1));
      }
      if (!(y_rel * slack_rel <= tol)) ok = false;
    }
  }
  T d_res = 0;
  for (int64_t j = 0; j < n; ++j) {
    const T rj = std::fabs(w.r[j]);
    d_res = nan_max(d_res, rj);
    T scale = std::fabs(g[j]);
    scale = nan_max(scale, w.Hz_abs[j]);
    scale = nan_max(scale, w.Aty_abs[j]);
    if (!(rj <= tol * (T(1) + scale))) ok = false;
  }
  out.ok = ok;
  out.primal_residual = p_nan ? std::numeric_limits<T>::quiet_NaN() : p_res;
  out.dual_residual = d_res;
  return out;
}

}  // namespace jaxmpc
