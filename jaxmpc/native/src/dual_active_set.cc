// A dual active-set method (Goldfarb and Idnani, Math. Programming 27, 1983) for the dense
// strictly convex QP of jaxmpc.solve_qp, as one CPU kernel:
//
//   min 1/2 z'Hz + g'z  s.t.  lo <= A z <= hi,   A = [C; I]  (p = m + n rows),
//
// with H positive definite. It starts at the unconstrained minimum and adds, one at a time,
// the side violated most (relative to its row norm); each step keeps the active sides'
// multipliers nonnegative (a side whose multiplier would turn negative is dropped first), so
// every iterate is dual feasible and the method ends at the optimum in finitely many steps.
// Factors: H = L L', J = L^-T Q and R (upper triangular) with J' N_active = [R; 0], updated by
// Givens rotations on each change: an iteration costs O(n^2), no refactorization.
//
// Status: 0 solved (no side violated beyond the stopping limit), 1 H not positive definite,
// 2 no step possible (the added side is dependent on the active ones and violated: the
// problem may be infeasible), 3 iteration limit, 4 a non-finite value. Whatever the status,
// the caller checks optimality itself (jaxmpc.solvers._native_qp) and otherwise falls back
// to the interior point method: this kernel is a fast path, never the last word.
//
// Multipliers follow jaxmpc's sign: y = lam_hi - lam_lo on each row of A. Infinite bounds are
// sides that are never added; equality rows (lo == hi) are added first and never dropped.

#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

enum Status : int32_t { kSolved = 0, kNotDefinite = 1, kNoStep = 2, kMaxIter = 3, kNonFinite = 4 };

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
  const T *H = nullptr, *g = nullptr, *C = nullptr, *lo = nullptr, *hi = nullptr;
  std::vector<T> L;      // (n, n) column-major Cholesky factor of H
  std::vector<T> J;      // (n, n) column-major: J[c n + r]
  bool J_formed = false;
  std::vector<T> R;      // (n, n) column-major, upper triangle of the first q columns used
  std::vector<T> z, u, d, step, r, Az, norm;
  std::vector<int64_t> act;  // active sides: row index, + p for the upper side
  std::vector<char> is_eq;
  mutable std::vector<T> check_Hz, check_Cty;
  int64_t q = 0;

  // Point at one problem; the work arrays keep their capacity from call to call (one
  // Solver per thread: no allocation once the largest problem has been seen).
  void reset(int64_t n_, int64_t m_, const T* H_, const T* g_, const T* C_, const T* lo_,
             const T* hi_) {
    n = n_, m = m_, p = m_ + n_, H = H_, g = g_, C = C_, lo = lo_, hi = hi_;
    for (auto* v : {&J, &R, &L}) v->resize(n * n);
    for (auto* v : {&z, &u, &d, &step, &r}) v->resize(n);
    for (auto* v : {&Az, &norm}) v->resize(p);
    act.clear();
    act.reserve(n);
    q = 0;
    J_formed = false;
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

  // Row i of A times v, and (first pass) its norm into `norm[i]`, in one read of the row.
  T row_dot_and_norm(int64_t i, const T* v) {
    if (i >= m) {
      norm[i] = 1;
      return v[i - m];
    }
    const T* c = C + i * n;
    T s = 0, ss = 0;
#pragma omp simd reduction(+ : s, ss)
    for (int64_t k = 0; k < n; ++k) s += c[k] * v[k], ss += c[k] * c[k];
    norm[i] = ss > 0 ? std::sqrt(ss) : T(1);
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

  // The side's bound in the n_side' z >= b form.
  T bound(int64_t side) const { return side >= p ? -hi[side - p] : lo[side]; }

  // Bring `side` into the active set (Goldfarb-Idnani steps 2a-2c). Returns a Status or -1.
  int32_t enter(int64_t side, T slack, T tiny) {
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
      if (!std::isfinite(t)) return kNoStep;
      for (int64_t k = 0; k < q; ++k) u[k] -= t * r[k];
      u_new += t;
      if (primal) {
        for (int64_t k = 0; k < n; ++k) z[k] += t * step[k];
        slack += t * along;
      }
      if (primal && t2 <= t1) {
        add(side, u_new);
        return -1;
      }
      u[l] = 0;
      drop(l);
    }
    return kNoStep;
  }

  int32_t solve(T tol, int64_t max_iter, int64_t* iterations) {
    *iterations = 0;
    is_eq.assign(p, 0);  // before any return: `outputs` reads it
    T b_norm = 0;
    for (int64_t i = 0; i < p; ++i) {
      if (std::isfinite(lo[i])) b_norm = std::fmax(b_norm, std::fabs(lo[i]));
      if (std::isfinite(hi[i])) b_norm = std::fmax(b_norm, std::fabs(hi[i]));
      is_eq[i] = lo[i] == hi[i];
    }
    if (!start()) {
      std::fill(z.begin(), z.end(), T(0));
      return kNotDefinite;
    }
    const T tiny = T(64) * std::numeric_limits<T>::epsilon();
    act.clear();
    q = 0;
    for (int64_t i = 0; i < p; ++i)
      if (is_eq[i]) {
        const T slack = row_dot(i, z.data()) - lo[i];
        const int64_t side = slack < 0 ? i : i + p;  // enter from the violated side
        const T s = slack < 0 ? slack : -slack;
        if (std::fabs(slack) <= tol * (T(1) + b_norm)) continue;
        const int32_t st = enter(side, s, tiny);
        if (st >= 0) return st;
      }
    for (int64_t it = 0; it < max_iter; ++it) {
      *iterations = it;
      T Az_max = 0, worst = 0;
      int64_t pick = -1;
      T pick_slack = 0;
      for (int64_t i = 0; i < p; ++i) {
        const T v = it == 0 ? row_dot_and_norm(i, z.data()) : row_dot(i, z.data());
        Az[i] = v;
        const T av = std::fabs(v);
        Az_max = av > Az_max ? av : Az_max;
        if (!std::isfinite(v)) return kNonFinite;
        const T lo_gap = lo[i] - v, hi_gap = v - hi[i];  // > 0: violated
        if (lo_gap / norm[i] > worst) worst = lo_gap / norm[i], pick = i, pick_slack = -lo_gap;
        if (hi_gap / norm[i] > worst) worst = hi_gap / norm[i], pick = i + p, pick_slack = -hi_gap;
      }
      if (pick < 0 || worst * norm[pick % p] <= tol * (T(1) + std::fmax(Az_max, b_norm)))
        return kSolved;
      const int32_t st = enter(pick, pick_slack, tiny);
      if (st >= 0) return st;
    }
    *iterations = max_iter;
    return kMaxIter;
  }

  // jaxmpc.solvers._active_set.check, the same formulas: whether (z, y) with the active
  // sides (act_lo, act_hi) is optimal to `tol` in the given units; the primal and dual
  // residuals. `y` holds jaxmpc's multipliers of all p rows (as `outputs` writes them).
  // `Az_fresh`: `Az` holds A z of the final z (the last pass before kSolved).
  bool check(T tol, bool Az_fresh, const T* y, const T* act_lo, const T* act_hi, T* p_res,
             T* d_res) const {
    const T inf = std::numeric_limits<T>::infinity();
    T b_norm = 0, g_norm = 0;
    for (int64_t i = 0; i < p; ++i) {
      if (std::isfinite(lo[i])) b_norm = std::fmax(b_norm, std::fabs(lo[i]));
      if (std::isfinite(hi[i])) b_norm = std::fmax(b_norm, std::fabs(hi[i]));
    }
    for (int64_t k = 0; k < n; ++k) g_norm = std::fmax(g_norm, std::fabs(g[k]));
    std::vector<T>& Hz = check_Hz;
    std::vector<T>& Cty = check_Cty;
    Hz.assign(n, T(0));
    Cty.assign(y + m, y + m + n);  // row-wise below: contiguous reads
    for (int64_t i = 0; i < n; ++i) {
      const T* __restrict Hi = H + i * n;
      T* __restrict out = Hz.data();
      const T zi = T(0.5) * z[i];
      T s = 0;
#pragma omp simd reduction(+ : s)
      for (int64_t t = 0; t < n; ++t) s += Hi[t] * z[t];
      for (int64_t t = 0; t < n; ++t) out[t] += Hi[t] * zi;  // (H' z) / 2
      out[i] += T(0.5) * s;                                     // (H z) / 2
    }
    for (int64_t i = 0; i < m; ++i) {
      const T* __restrict Ci = C + i * n;
      T* __restrict out = Cty.data();
      const T yi = y[i];
      for (int64_t t = 0; t < n; ++t) out[t] += Ci[t] * yi;
    }
    T rd_max = 0, Hz_max = 0, Cty_max = 0, finite = 0;
    for (int64_t k = 0; k < n; ++k) {
      const T rd = Hz[k] + g[k] + Cty[k];
      rd_max = std::fmax(rd_max, std::fabs(rd));
      Hz_max = std::fmax(Hz_max, std::fabs(Hz[k]));
      Cty_max = std::fmax(Cty_max, std::fabs(Cty[k]));
      finite += rd * T(0);  // NaN where anything is not finite
    }
    T viol = -inf, wrong = 0, gap = 0, Az_max = 0, y_max = 0;
    for (int64_t i = 0; i < p; ++i) {
      const T v = Az_fresh ? Az[i] : row_dot(i, z.data());
      viol = std::fmax(viol, std::fmax(lo[i] - v, v - hi[i]));
      const bool up = act_hi[i] > 0, dn = act_lo[i] > 0, eq = lo[i] == hi[i];
      if (!eq) wrong = std::fmax(wrong, up ? -y[i] : (dn ? y[i] : T(0)));
      if (up || dn) gap = std::fmax(gap, std::fabs(v - (up ? hi[i] : lo[i])));
      Az_max = std::fmax(Az_max, std::fabs(v));
      y_max = std::fmax(y_max, std::fabs(y[i]));
      finite += v * T(0) + y[i] * T(0);
    }
    *p_res = std::fmax(viol, T(0));
    *d_res = rd_max;
    tol = std::fmax(tol, T(100) * std::numeric_limits<T>::epsilon());
    const T lim_p = tol * (T(1) + std::fmax(Az_max, b_norm));
    const T lim_d = tol * (T(1) + std::fmax(std::fmax(Hz_max, Cty_max), g_norm));
    const T y_slack = tol * (T(1) + y_max);
    return finite == T(0) && *p_res <= lim_p && rd_max <= lim_d && wrong <= y_slack &&
           gap <= lim_p;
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
};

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
  auto gd = g.dimensions();
  auto cd = C.dimensions();
  if (gd.size() < 1 || cd.size() < 2)
    return ffi::Error::InvalidArgument("dual_active_set: g must have rank >= 1, C >= 2");
  const int64_t n = gd[gd.size() - 1], m = cd[cd.size() - 2], p = m + n;
  const int64_t batch = n ? static_cast<int64_t>(g.element_count()) / n : 0;
  for (int64_t b = 0; b < batch; ++b) {
    static thread_local Solver<T> s;
    s.reset(n, m, H.typed_data() + b * n * n, g.typed_data() + b * n, C.typed_data() + b * m * n,
            lo.typed_data() + b * p, hi.typed_data() + b * p);
    int64_t its = 0;
    const int32_t st = s.solve(static_cast<T>(tol), max_iter, &its);
    T* yb = y->typed_data() + b * p;
    T* lo_b = act_lo->typed_data() + b * p;
    T* hi_b = act_hi->typed_data() + b * p;
    T* res = residuals->typed_data() + b * 3;
    s.outputs(z->typed_data() + b * n, yb, lo_b, hi_b);
    const bool ok = s.check(static_cast<T>(tol), st == kSolved, yb, lo_b, hi_b, &res[1], &res[2]);
    res[0] = ok ? T(1) : T(0);
    status->typed_data()[b] = st;
    iterations->typed_data()[b] = static_cast<int32_t>(its);
  }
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
      .template Ret<ffi::Buffer<ffi::S32>>()  // status ()
      .template Ret<ffi::Buffer<ffi::S32>>();  // iterations ()
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_dual_active_set_f64, dual_active_set_impl<ffi::F64>,
                              dual_active_set_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_dual_active_set_f32, dual_active_set_impl<ffi::F32>,
                              dual_active_set_binding<ffi::F32>());
