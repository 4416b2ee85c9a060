// A dual active-set method (Goldfarb and Idnani, Math. Programming 27, 1983) for the dense
// strictly convex QP of jaxmpc.solve_qp, as plain C++ (no XLA include; the FFI wrapper is
// qp_solve_ffi.cc):
//
//   min 1/2 z'Hz + g'z  s.t.  lo <= A z <= hi,   A = [C; I]  (p = m + n rows),
//
// with H positive definite. It starts at the unconstrained minimum and adds, one at a time,
// the side violated most (relative to its row norm) among those violated beyond their own
// limit (the acceptance test's, qp_check.h: a loose bound on one row loosens no other row);
// each step keeps the active sides' multipliers nonnegative (a side whose multiplier would
// turn negative is dropped first), so every iterate is dual feasible and the method ends at
// the optimum in finitely many steps. A side whose normal lies in the span of the active ones
// is never added while it is within its limit; one violated beyond it drops active sides, or,
// where none can be dropped, ends the iteration (Exit::kNoStep: the problem may be
// infeasible). Factors: H = L L', J = L^-T Q and R (upper triangular) with J' N_active =
// [R; 0], updated by Givens rotations on each change: an iteration costs O(n^2), no
// refactorization.
//
// The answer is then judged by the acceptance test (`verdict`, qp_check.h), and only an
// accepted answer is reported SOLVED (qp_status.h): this kernel is a fast path, never the last
// word (jaxmpc.solvers._native_qp falls back to the interior point method).
//
// Multipliers follow jaxmpc's sign: y = lam_hi - lam_lo on each row of A. Bounds of magnitude
// >= NO_BOUND are none (as on the Python side); infinite bounds are sides that are never
// added; equality rows (lo == hi) are added first and never dropped.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "qp_check.h"
#include "qp_status.h"

namespace jaxmpc {

// out[lo:hi] -= sum_{r < R} rows[r n + lo : r n + hi] * factors[r n] (R fixed: unrolled,
// the running `out` stays in L1 and is written once per R rows).
template <int R, typename T>
inline void subtract_block(T* __restrict out, const T* __restrict rows,
                           const T* __restrict factors, int64_t n, int64_t lo, int64_t hi) {
  T f[R];
  for (int r = 0; r < R; ++r) f[r] = factors[r * n];
  for (int64_t i = lo; i < hi; ++i) {
    T s = rows[i] * f[0];
    for (int r = 1; r < R; ++r) s += rows[r * n + i] * f[r];
    out[i] -= s;
  }
}

// out[lo:hi(k_end)] -= sum_{k < count} rows[k n + ...] * factors[k n], four rows k per pass
// (`hi(k_end)`: the end of the range for the pass whose last row is k_end - 1). The blocked
// inner step of the Cholesky factorization (columns of L) and of forming L^-1 (rows of M).
template <typename T, typename End>
void subtract_rows(T* out, const T* rows, const T* factors, int64_t n, int64_t count,
                   int64_t lo, End hi) {
  int64_t k = 0;
  for (; k + 4 <= count; k += 4)
    subtract_block<4>(out, rows + k * n, factors + k * n, n, lo, hi(k + 4));
  for (; k < count; ++k) subtract_block<1>(out, rows + k * n, factors + k * n, n, lo, hi(k + 1));
}

template <typename T>
struct Solver {
  int64_t n = 0, m = 0, p = 0;
  const T *H = nullptr, *g = nullptr, *C = nullptr;
  std::vector<T> lo, hi;  // (p,) the bounds, huge ones infinite
  std::vector<T> L;       // (n, n) column-major Cholesky factor of H
  std::vector<T> J;       // (n, n) column-major: J[c n + r]
  bool J_formed = false;
  std::vector<T> R;       // (n, n) column-major, upper triangle of the first q columns used
  std::vector<T> z, u, d, step, r, norm, scale;
  std::vector<int64_t> act;  // active sides: row index, + p for the upper side
  std::vector<char> is_eq;
  CheckWork<T> work;
  bool convex = false;  // H factored (set by solve)
  int64_t q = 0;

  // Point at one problem; the work arrays keep their capacity from call to call (one
  // Solver per thread: no allocation once the largest problem has been seen).
  void reset(int64_t n_, int64_t m_, const T* H_, const T* g_, const T* C_, const T* lo_,
             const T* hi_) {
    n = n_, m = m_, p = m_ + n_, H = H_, g = g_, C = C_;
    const T huge = T(NO_BOUND);
    lo.resize(p);
    hi.resize(p);
    for (int64_t i = 0; i < p; ++i) {  // drop_huge_bounds (idempotent; NaN stays NaN)
      lo[i] = lo_[i] <= -huge ? -std::numeric_limits<T>::infinity() : lo_[i];
      hi[i] = hi_[i] >= huge ? std::numeric_limits<T>::infinity() : hi_[i];
    }
    for (auto* v : {&J, &R, &L}) v->resize(n * n);
    for (auto* v : {&z, &u, &d, &step, &r}) v->resize(n);
    for (auto* v : {&norm, &scale}) v->resize(p);
    act.clear();
    act.reserve(n);
    is_eq.assign(p, 0);
    std::fill(z.begin(), z.end(), T(0));
    q = 0;
    J_formed = false;
    convex = false;
  }

  // Row i of A times v, and |A_i| |v| (the roundoff magnitude of the product).
  T row_dot_mag(int64_t i, const T* v, T& mag) const {
    if (i >= m) {
      mag = std::fabs(v[i - m]);
      return v[i - m];
    }
    T s;
    jaxmpc::row_dot_mag(C + i * n, v, n, s, mag);
    return s;
  }

  // A side's violation and its excess over its own limit (the acceptance test's).
  T excess(int64_t i, T viol, T bound, T mag, T tol) const {
    return side_excess(viol, bound, scale[i], mag, tol);
  }

  // Whether the data are finite (no NaN bound; infinite bounds are fine), and each row's
  // norm and scale (min(1, max |A_ij|)), in one read of C.
  bool prepare() {
    if (!all_finite(H, n * n) || !all_finite(g, n)) return false;
    if (any_nan(lo.data(), p) || any_nan(hi.data(), p)) return false;
    for (int64_t i = 0; i < m; ++i) {
      const T* c = C + i * n;
      T ss = 0, big = 0;
      for (int64_t k = 0; k < n; ++k) {
        ss += c[k] * c[k];
        big = std::fabs(c[k]) > big ? std::fabs(c[k]) : big;
        if (!std::isfinite(c[k])) return false;
      }
      norm[i] = ss > 0 ? std::sqrt(ss) : T(1);
      scale[i] = big < T(1) ? big : T(1);
    }
    for (int64_t i = m; i < p; ++i) norm[i] = 1, scale[i] = 1;
    for (int64_t i = 0; i < p; ++i) is_eq[i] = lo[i] == hi[i];
    return true;
  }

  // Row i of A times v.
  T row_dot(int64_t i, const T* v) const {
    if (i >= m) return v[i - m];
    const T* c = C + i * n;
    T s = 0;
#pragma omp simd reduction(+ : s)
    for (int64_t k = 0; k < n; ++k) s += c[k] * v[k];
    return s;
  }

  // Factor H = L L' (L column-major, left-looking, four earlier columns per pass: the column
  // being computed stays in L1) and set z = -H^-1 g. False where H is not positive definite.
  // J = L^-T is formed only when a first side is added (`form_J`): an unconstrained optimum
  // costs the factorization alone.
  bool start() {
    // L[j n + i]: row i, column j (only i >= j is written and read)
    T diag_max = 0;
    for (int64_t j = 0; j < n; ++j) {
      diag_max = std::fmax(diag_max, std::fabs(H[j * n + j]));
      for (int64_t i = j; i < n; ++i) L[j * n + i] = T(0.5) * (H[i * n + j] + H[j * n + i]);
    }
    const T pivot_min = std::numeric_limits<T>::epsilon() * T(n) * diag_max;
    for (int64_t j = 0; j < n; ++j) {
      T* lj = &L[j * n];  // column j -= sum_k<j L[j,k] column k, on rows j..n-1
      subtract_rows(lj, L.data(), L.data() + j, n, j, j, [&](int64_t) { return n; });
      if (!(lj[j] > pivot_min)) return false;
      const T ljj = std::sqrt(lj[j]), inv = T(1) / ljj;
      lj[j] = ljj;
      for (int64_t i = j + 1; i < n; ++i) lj[i] *= inv;
    }
    // z = -L'^-1 L^-1 g: forward (column axpys), then backward (column dots).
    for (int64_t i = 0; i < n; ++i) z[i] = -g[i];
    for (int64_t k = 0; k < n; ++k) {
      const T* __restrict lk = &L[k * n];
      T* __restrict zv = z.data();
      const T zk = zv[k] / lk[k];
      zv[k] = zk;
      for (int64_t i = k + 1; i < n; ++i) zv[i] -= lk[i] * zk;
    }
    for (int64_t k = n - 1; k >= 0; --k) {
      const T* lk = &L[k * n];
      T s = z[k];
#pragma omp simd reduction(- : s)
      for (int64_t i = k + 1; i < n; ++i) s -= lk[i] * z[i];
      z[k] = s / lk[k];
    }
    J_formed = false;
    return true;
  }

  // J = L^-T, column-major: its memory is M = L^-1 row-major, built row by row
  // (row i of M = -(sum_k<i L[i,k] row k of M) / L[i,i]; row k is zero beyond column k).
  void form_J() {
    std::fill(J.begin(), J.end(), T(0));
    for (int64_t i = 0; i < n; ++i) {
      T* mi = &J[i * n];
      subtract_rows(mi, J.data(), L.data() + i, n, i, 0, [](int64_t end) { return end; });
      const T inv = T(1) / L[i * n + i];
      for (int64_t t = 0; t < i; ++t) mi[t] *= inv;
      mi[i] = inv;
    }
    J_formed = true;
  }

  // d = J' n_side (n_side = +a_i lower, -a_i upper).
  void direction(int64_t side) {
    const int64_t i = side % p;
    const T sign = side >= p ? T(-1) : T(1);
    if (i >= m) {
      for (int64_t k = 0; k < n; ++k) d[k] = sign * J[k * n + (i - m)];
      return;
    }
    const T* c = C + i * n;
    for (int64_t k = 0; k < n; ++k) {
      const T* jk = &J[k * n];
      T s = 0;
#pragma omp simd reduction(+ : s)
      for (int64_t t = 0; t < n; ++t) s += jk[t] * c[t];
      d[k] = sign * s;
    }
  }

  static void rotate(T* __restrict a, T* __restrict b, int64_t len, T c, T s) {
    for (int64_t k = 0; k < len; ++k) {
      const T x = a[k], y = b[k];
      a[k] = c * x + s * y;
      b[k] = c * y - s * x;
    }
  }

  // Add the side of the current d (d = J' n_side): zero d[q+1:] by rotating columns of J.
  void add(int64_t side, T multiplier) {
    for (int64_t j = n - 1; j > q; --j) {
      const T a = d[j - 1], b = d[j];
      if (b == T(0)) continue;
      const T h = std::sqrt(a * a + b * b), c = a / h, s = b / h;
      d[j - 1] = h;
      d[j] = 0;
      rotate(&J[(j - 1) * n], &J[j * n], n, c, s);
    }
    for (int64_t k = 0; k <= q; ++k) R[q * n + k] = d[k];
    act.push_back(side);
    u[q] = multiplier;
    ++q;
  }

  // Drop the active side at position l: shift R's columns left, restore the triangle.
  void drop(int64_t l) {
    for (int64_t c = l; c + 1 < q; ++c) {
      for (int64_t k = 0; k <= c + 1; ++k) R[c * n + k] = R[(c + 1) * n + k];
      u[c] = u[c + 1];
      act[c] = act[c + 1];
    }
    act.pop_back();
    --q;
    for (int64_t j = l; j < q; ++j) {  // R[j + 1, j] != 0: rotate rows j, j + 1
      const T a = R[j * n + j], b = R[j * n + j + 1];
      const T h = std::sqrt(a * a + b * b);
      if (h == T(0)) continue;
      const T c = a / h, s = b / h;
      for (int64_t col = j; col < q; ++col) {
        const T x = R[col * n + j], y = R[col * n + j + 1];
        R[col * n + j] = c * x + s * y;
        R[col * n + j + 1] = c * y - s * x;
      }
      R[j * n + j + 1] = 0;
      rotate(&J[j * n], &J[(j + 1) * n], n, c, s);
    }
  }

  // step = J[:, q:] d[q:], r = R^-1 d[:q].
  void steps() {
    for (int64_t i = 0; i < n; ++i) step[i] = 0;
    for (int64_t k = q; k < n; ++k) {
      const T* jk = &J[k * n];
      const T dk = d[k];
      for (int64_t i = 0; i < n; ++i) step[i] += jk[i] * dk;
    }
    for (int64_t k = q - 1; k >= 0; --k) {
      T s = d[k];
      for (int64_t c = k + 1; c < q; ++c) s -= R[c * n + k] * r[c];
      r[k] = s / R[k * n + k];
    }
  }

  bool eq_side(int64_t side) const { return is_eq[side % p]; }

  // Bring `side` into the active set (Goldfarb-Idnani steps 2a-2c). Returns true where it was added
  // (false: no step, the side is dependent on the active ones and no side can be dropped).
  bool enter(int64_t side, T slack, T tiny) {
    T u_new = 0;
    const T sign = side >= p ? T(-1) : T(1);
    const int64_t i = side % p;
    if (!J_formed) form_J();
    for (int64_t guard = 0; guard <= n + 1; ++guard) {
      direction(side);
      steps();
      T t1 = std::numeric_limits<T>::infinity();
      int64_t l = -1;
      for (int64_t k = 0; k < q; ++k)
        if (r[k] > tiny && !eq_side(act[k])) {
          const T ratio = u[k] / r[k];
          if (ratio < t1) t1 = ratio, l = k;
        }
      T d_all = 0, d_free = 0;  // |d|^2, |d[q:]|^2: the side is dependent where d[q:] ~ 0
      for (int64_t k = 0; k < n; ++k) d_all += d[k] * d[k];
      for (int64_t k = q; k < n; ++k) d_free += d[k] * d[k];
      const T along = sign * row_dot(i, step.data());  // n_side' step = |d[q:]|^2
      const bool primal = d_free > tiny * d_all && along > 0;
      const T t2 = primal ? -slack / along : std::numeric_limits<T>::infinity();
      const T t = std::fmin(t1, t2);
      if (!std::isfinite(t)) return false;
      for (int64_t k = 0; k < q; ++k) u[k] -= t * r[k];
      u_new += t;
      if (primal) {
        for (int64_t k = 0; k < n; ++k) z[k] += t * step[k];
        slack += t * along;
      }
      if (primal && t2 <= t1) {
        add(side, u_new);
        return true;
      }
      u[l] = 0;
      drop(l);
    }
    return false;
  }

  // Run the iteration at the floored `tol`; `iterations`: sides added in the main loop.
  Exit solve(T tol, int64_t max_iter, int64_t* iterations) {
    *iterations = 0;
    tol = floor_tol(tol);
    if (!prepare()) return Exit::kNonFinite;
    if (!start()) {
      std::fill(z.begin(), z.end(), T(0));
      return Exit::kNotDefinite;
    }
    convex = true;
    const T tiny = T(64) * eps<T>();
    act.clear();
    q = 0;
    for (int64_t i = 0; i < p; ++i)
      if (is_eq[i]) {
        T mag;
        const T slack = row_dot_mag(i, z.data(), mag) - lo[i];
        if (!std::isfinite(slack)) return Exit::kNonFinite;
        if (excess(i, std::fabs(slack), lo[i], mag, tol) <= T(0)) continue;
        const int64_t side = slack < 0 ? i : i + p;  // enter from the violated side
        if (!enter(side, -std::fabs(slack), tiny)) return Exit::kNoStep;
      }
    for (int64_t it = 0; it < max_iter; ++it) {
      *iterations = it;
      T worst = 0;
      int64_t pick = -1;
      T pick_slack = 0;
      for (int64_t i = 0; i < p; ++i) {
        T v = row_dot(i, z.data()), mag = 0;
        if (!std::isfinite(v)) return Exit::kNonFinite;
        T lo_gap = lo[i] - v, hi_gap = v - hi[i];  // > 0: violated (infinite: -inf)
        if (!(lo_gap > 0 || hi_gap > 0)) continue;
        // A violated row (few): its product again with the magnitude, as the test computes it.
        v = row_dot_mag(i, z.data(), mag);
        lo_gap = lo[i] - v, hi_gap = v - hi[i];
        // Only sides beyond their own limit count; among them, the largest violation
        // relative to the row norm is added.
        if (lo_gap > 0 && excess(i, lo_gap, lo[i], mag, tol) > 0 && lo_gap / norm[i] > worst)
          worst = lo_gap / norm[i], pick = i, pick_slack = -lo_gap;
        if (hi_gap > 0 && excess(i, hi_gap, hi[i], mag, tol) > 0 && hi_gap / norm[i] > worst)
          worst = hi_gap / norm[i], pick = i + p, pick_slack = -hi_gap;
      }
      if (pick < 0) return Exit::kConverged;
      if (!enter(pick, pick_slack, tiny)) return Exit::kNoStep;
    }
    *iterations = max_iter;
    return Exit::kMaxIter;
  }

  // Multipliers (jaxmpc's sign) and the active sides (equality rows: both).
  void outputs(T* z_out, T* y_out, T* act_lo, T* act_hi) const {
    for (int64_t k = 0; k < n; ++k) z_out[k] = z[k];
    for (int64_t i = 0; i < p; ++i) {
      y_out[i] = 0;
      act_lo[i] = is_eq[i] ? T(1) : T(0);
      act_hi[i] = is_eq[i] ? T(1) : T(0);
    }
    for (int64_t k = 0; k < q; ++k) {
      const int64_t side = act[k], i = side % p;
      const bool upper = side >= p;
      y_out[i] = upper ? u[k] : -u[k];
      if (!is_eq[i]) (upper ? act_hi : act_lo)[i] = T(1);
    }
  }

  // The acceptance test of the outputs (`y`: as `outputs` wrote it).
  Verdict<T> verdict(T tol, const T* y) {
    return accept(n, m, H, g, C, lo.data(), hi.data(), z.data(), y, tol, convex, work);
  }
};

}  // namespace jaxmpc
