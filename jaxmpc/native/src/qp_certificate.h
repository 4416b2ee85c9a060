// The convexity rule and the two infeasibility certificates of jaxmpc.solve_qp in C++: the
// same formulas as `is_convex`, `primal_certificate` and `dual_certificate` of
// jaxmpc/solvers/_acceptance.py (its module docstring states them), compared with them in
// tests/test_native_ipm.py. No XLA include.
//
// Notation as qp_check.h: H (n, n), C (m, n) row-major, lo, hi (p,) the bounds of A = [C; I]
// (huge bounds already infinite), y (p,) a row ray (positive on an upper side), d (n,) a ray
// of the variables. `e` is Settings.eps_inf of the dtype.
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "qp_check.h"

namespace jaxmpc {

// settings.Settings.eps_inf and .convex_shift (float64 / float32).
template <typename T>
constexpr T eps_inf() {
  return sizeof(T) >= 8 ? T(1e-7) : T(1e-4);
}
template <typename T>
constexpr T convex_shift() {
  return sizeof(T) >= 8 ? T(1e-9) : T(1e-4);
}

// NaN-propagating max of |x| over len values (jnp.max(jnp.abs(x), initial=0)).
template <typename T>
inline T abs_max(const T* x, int64_t len) {
  T out = 0;
  for (int64_t k = 0; k < len; ++k) out = nan_max(out, std::fabs(x[k]));
  return out;
}

// is_convex: (H + H')/2 + convex_shift (1 + max|H|) I has a Cholesky factorization with
// positive finite pivots (LAPACK's potrf rule). `work` (n n) is overwritten. Empty H: true.
template <typename T>
bool is_convex(int64_t n, const T* H, std::vector<T>& work) {
  if (n == 0) return true;
  const T shift = convex_shift<T>() * (T(1) + abs_max(H, n * n));
  work.resize(n * n);
  T* L = work.data();  // row-major lower triangle
  for (int64_t i = 0; i < n; ++i)
    for (int64_t j = 0; j <= i; ++j)
      L[i * n + j] = T(0.5) * (H[i * n + j] + H[j * n + i]) + (i == j ? shift : T(0));
  for (int64_t j = 0; j < n; ++j) {
    T d = L[j * n + j];
    for (int64_t k = 0; k < j; ++k) d -= L[j * n + k] * L[j * n + k];
    if (!(d > T(0)) || !std::isfinite(d)) return false;
    const T ljj = std::sqrt(d);
    L[j * n + j] = ljj;
    for (int64_t i = j + 1; i < n; ++i) {
      T s = L[i * n + j];
      for (int64_t k = 0; k < j; ++k) s -= L[i * n + k] * L[j * n + k];
      L[i * n + j] = s / ljj;
    }
  }
  return true;
}

// primal_certificate: `y` proves lo <= [C; I] z <= hi infeasible. `work` (2 n) is scratch.
template <typename T>
bool primal_certificate(int64_t n, int64_t m, const T* C, const T* lo, const T* hi, const T* y,
                        std::vector<T>& work) {
  const T e = eps_inf<T>();
  const int64_t p = m + n;
  work.assign(2 * n, T(0));
  T* Aty = work.data();
  T* absA_y = work.data() + n;
  T stray = 0, support = 0, weight = 0, total = 0;
  for (int64_t i = 0; i < p; ++i) {
    const bool fin_lo = std::isfinite(lo[i]), fin_hi = std::isfinite(hi[i]);
    T y_hi = y[i] > 0 ? y[i] : T(0), y_lo = -y[i] > 0 ? -y[i] : T(0);
    if (std::isnan(y[i])) y_hi = y_lo = y[i];  // jnp.maximum propagates NaN
    stray += (fin_hi ? T(0) : y_hi) + (fin_lo ? T(0) : y_lo);
    y_hi = fin_hi ? y_hi : T(0);
    y_lo = fin_lo ? y_lo : T(0);
    const T w = y_hi - y_lo;
    total += std::fabs(w);
    support += (fin_hi ? hi[i] : T(0)) * y_hi - (fin_lo ? lo[i] : T(0)) * y_lo;
    weight += (fin_hi ? std::fabs(hi[i]) : T(0)) * y_hi + (fin_lo ? std::fabs(lo[i]) : T(0)) * y_lo;
    if (i < m) {
      const T* c = C + i * n;
      for (int64_t j = 0; j < n; ++j)
        Aty[j] += c[j] * w, absA_y[j] += std::fabs(c[j]) * std::fabs(w);
    } else {
      Aty[i - m] += w;
      absA_y[i - m] += std::fabs(w);
    }
  }
  T reach = 0, aty_sum = 0;
  bool free_ok = true;
  for (int64_t j = 0; j < n; ++j) {
    const T box = nan_max(std::fabs(lo[m + j]), std::fabs(hi[m + j]));
    aty_sum += Aty[j];
    if (std::isfinite(box)) {
      reach += std::fabs(Aty[j]) * box;
    } else if (!(std::fabs(Aty[j]) <= e * absA_y[j])) {
      free_ok = false;
    }
  }
  return total > 0 && stray <= e * total && free_ok && support + reach < -e * weight &&
         std::isfinite(support + aty_sum);
}

// dual_certificate: `d` proves the QP unbounded below. `work` (n) is scratch.
template <typename T>
bool dual_certificate(int64_t n, int64_t m, const T* H, const T* g, const T* C, const T* lo,
                      const T* hi, const T* d, std::vector<T>& work) {
  const T e = eps_inf<T>();
  const T d_max = abs_max(d, n);
  T h_max = 0, hd_max = 0, slope = 0, g_abs = 0, ad_sum = 0;
  for (int64_t i = 0; i < n; ++i) {
    T s = 0;
    for (int64_t j = 0; j < n; ++j) {
      const T h = T(0.5) * (H[i * n + j] + H[j * n + i]);
      h_max = nan_max(h_max, std::fabs(h));
      s += h * d[j];
    }
    hd_max = nan_max(hd_max, std::fabs(s));
    slope += g[i] * d[i];
    g_abs += std::fabs(g[i]) * std::fabs(d[i]);
  }
  h_max = nan_max(h_max, T(1));
  bool cone = true;
  const T inf = std::numeric_limits<T>::infinity();
  for (int64_t i = 0; i < m + n; ++i) {
    T ad, norm;
    if (i < m) {
      const T* c = C + i * n;
      ad = 0, norm = 0;
      for (int64_t j = 0; j < n; ++j) ad += c[j] * d[j], norm = nan_max(norm, std::fabs(c[j]));
    } else {
      ad = d[i - m], norm = 1;
    }
    ad_sum += ad;
    const T lim = e * norm * d_max;
    const T up = std::isfinite(hi[i]) ? ad - lim : -inf;
    const T down = std::isfinite(lo[i]) ? -ad - lim : -inf;
    if (!(nan_max(up, down) <= T(0))) cone = false;
  }
  (void)work;
  return d_max > 0 && hd_max <= e * h_max * d_max && slope < -e * g_abs && cone &&
         std::isfinite(slope + ad_sum);
}

}  // namespace jaxmpc
