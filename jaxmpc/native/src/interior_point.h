// A dense primal-dual interior point method for the QP of jaxmpc.solve_qp, in plain C++ (no
// XLA include; the binding is qp_solve_ffi.cc):
//
//   min 1/2 z'Hz + g'z  s.t.  lo <= A z <= hi,   A = [C; I]  (p = m + n rows),
//
// H symmetric positive semidefinite (singular and zero allowed), infinite sides absent,
// lo == hi an equality row. The algorithm follows jaxmpc/solvers/_ipm*.py (not iteration for
// iteration): Ruiz equilibration (ruiz.h); an infeasible start from a weighted projection;
// Mehrotra predictor-corrector steps on the reduced normal equations
//   (H + C' D_C C + D_box + reg I) dz = r,   D = lam_lo/s_lo + lam_hi/s_hi (capped),
// equality rows carrying a free multiplier with proximal weight d_eq (D = d_eq there: a
// regularization that keeps duplicated and dependent rows factorable), one Cholesky
// factorization per iteration with a pivot floor (dense_cholesky.h) and one step of iterative
// refinement per solve; a polish on the guessed active set (proximal method of multipliers)
// once the iterate is near optimal. Every computation is in double, also for float32 data.
//
// The contract (qp_status.h codes), decided in the dtype of the data: NUMERICAL_ERROR for
// non-finite data; NOT_CONVEX where H fails is_convex (qp_certificate.h); PRIMAL_INFEASIBLE
// for trivially crossed bounds or a multiplier ray that passes primal_certificate;
// DUAL_INFEASIBLE for a direction that passes dual_certificate; SOLVED only for an answer
// the acceptance test (qp_check.h) accepts; MAX_ITER otherwise.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "ipm_system.h"
#include "qp_certificate.h"
#include "qp_check.h"
#include "qp_status.h"
#include "ruiz.h"

namespace jaxmpc {

// The numbers of the method (double arithmetic, scaled problem; relative to scale_H = max(max
// |H|, 1)), as settings.py's float64 block.
struct IpmConstants {
  static constexpr double reg = 1e-10;       // static regularization of the matrix
  static constexpr double d_eq = 1e8;        // proximal weight of equality rows
  static constexpr double d_max = 6.7e23;    // cap of lam / s (eps^-1.5)
  static constexpr double rho_polish = 1e4;  // polish penalty
  static constexpr double prox_polish = 1e-9;
  static constexpr double weak = 100.0;      // s^2 <= weak mu: weakly active (polish)
  static constexpr double step = 0.99;       // fraction to the boundary
  static constexpr double d_fallback = 1e8;  // cap of lam / s where a step broke down
  static constexpr double reg_fallback = 1e-8;  // and the regularization then
  static constexpr double tol_loose = 1e-6;  // polishes are tried below this residual
  static constexpr double start_bound = 1e4; // sides beyond: left out of the start projection
  static constexpr int polish_solves = 8;
  static constexpr int max_polish = 8;  // polish factorizations of one solve
};

template <typename T>
struct InteriorPoint : ReducedSystem {
  using K = IpmConstants;
  const T *Ho = nullptr, *go = nullptr, *Co = nullptr, *loo = nullptr, *hio = nullptr;
  std::vector<double> lo, hi;  // the scaled problem's bounds (H, g, C: ReducedSystem)
  Scaling sc;
  std::vector<char> has, eq;  // has (2p): finite inequality side (lower sides first); eq (p)
  std::vector<double> z, dz, s, lam, ye, y;  // s, lam (2p)
  std::vector<double> target, Az, Adz, r_d, r, r_e, x, ds, dlam, ds_aff, dlam_aff, yk;
  std::vector<char> act, act_prev;  // (2p) active sides of the last polish
  std::vector<T> zt, yt, work_t;
  std::vector<double> work;
  CheckWork<T> check;
  double scale_H = 1, mu = 0, mu_polished = 0;
  int64_t n_sides = 0;
  bool quadratic = false;
  Verdict<T> verdict;

  // ---- data ----------------------------------------------------------------------------

  // Flags of the data in its own dtype: bad (non-finite H, g, C or a NaN bound), trivial
  // (lo = +inf, hi = -inf or lo > hi somewhere).
  void flags(bool& bad, bool& trivial) const {
    bad = !all_finite(Ho, n * n) || !all_finite(go, n) || !all_finite(Co, m * n) ||
          any_nan(loo, p) || any_nan(hio, p);
    trivial = false;
    const T inf = std::numeric_limits<T>::infinity();
    for (int64_t i = 0; i < p; ++i)
      if (loo[i] == inf || hio[i] == -inf || loo[i] > hio[i]) trivial = true;
  }

  // The scaled problem in double, and the kinds of the rows.
  void setup() {
    H.resize(n * n), g.resize(n), C.resize(m * n), lo.resize(p), hi.resize(p);
    for (int64_t i = 0; i < n; ++i)
      for (int64_t j = 0; j < n; ++j)
        H[i * n + j] = 0.5 * (double(Ho[i * n + j]) + double(Ho[j * n + i]));
    for (int64_t k = 0; k < n; ++k) g[k] = go[k];
    for (int64_t k = 0; k < m * n; ++k) C[k] = Co[k];
    equilibrate(n, m, H.data(), g.data(), C.data(), sc, work);
    const double c = sc.cost;
    scale_H = 1, quadratic = false;
    for (int64_t i = 0; i < n; ++i) {
      for (int64_t j = 0; j < n; ++j) {
        double& h = H[i * n + j];
        h *= c * sc.col[i] * sc.col[j];
        scale_H = std::max(scale_H, std::fabs(h));
        quadratic = quadratic || h != 0;
      }
      g[i] *= c * sc.col[i];
    }
    for (int64_t i = 0; i < m; ++i)
      for (int64_t j = 0; j < n; ++j) C[i * n + j] *= sc.row[i] * sc.col[j];
    for (int64_t i = 0; i < p; ++i) {
      const double f = i < m ? sc.row[i] : 1.0 / sc.col[i - m];
      lo[i] = double(loo[i]) * f, hi[i] = double(hio[i]) * f;
    }
    has.assign(2 * p, 0), eq.assign(p, 0);
    n_sides = 0;
    for (int64_t i = 0; i < p; ++i) {
      eq[i] = std::isfinite(lo[i]) && loo[i] == hio[i];
      has[i] = std::isfinite(lo[i]) && !eq[i];
      has[p + i] = std::isfinite(hi[i]) && !eq[i];
      n_sides += has[i] + has[p + i];
    }
    for (auto* v : {&z, &dz, &r_d, &rhs, &x, &t}) v->assign(n, 0.0);
    for (auto* v : {&Az, &Adz, &r_e, &D, &w, &ye, &y, &yk}) v->assign(p, 0.0);
    for (auto* v : {&s, &lam, &r, &ds, &dlam, &ds_aff, &dlam_aff}) v->assign(2 * p, 0.0);
    act.assign(2 * p, 0), act_prev.assign(2 * p, 2);
    M.resize(n * n);
  }

  // ---- iterate -------------------------------------------------------------------------

  double reg() const { return K::reg * scale_H; }
  double d_eq() const { return K::d_eq * scale_H; }

  // The start: the weighted projection of -H^-1 g towards the (moderate) finite sides.
  void start() {
    std::vector<double>& b = yk;  // W b per row
    for (int64_t i = 0; i < p; ++i) {
      double wi = 0, bi = 0;
      if (eq[i]) {
        wi = d_eq(), bi = d_eq() * lo[i];
      } else {
        if (has[i] && std::fabs(lo[i]) <= K::start_bound) wi += 1, bi += lo[i];
        if (has[p + i] && std::fabs(hi[i]) <= K::start_bound) wi += 1, bi += hi[i];
      }
      D[i] = wi, b[i] = bi;
    }
    factor(reg());
    At_mul(b.data(), x.data());
    for (int64_t k = 0; k < n; ++k) x[k] -= g[k];
    std::vector<double> bb(x);
    solve(bb.data(), z.data(), reg());
    A_mul(z.data(), Az.data());
    for (int64_t i = 0; i < p; ++i) {
      s[i] = has[i] ? std::max(Az[i] - lo[i], 1.0) : 1.0;
      s[p + i] = has[p + i] ? std::max(hi[i] - Az[i], 1.0) : 1.0;
      // s lam = 1 on every side: a far (loose) bound starts with a small multiplier, not
      // with a complementarity product of its distance.
      lam[i] = has[i] ? 1.0 / s[i] : 0.0;
      lam[p + i] = has[p + i] ? 1.0 / s[p + i] : 0.0;
      ye[i] = 0;
    }
    std::fill(dz.begin(), dz.end(), 0.0);
    std::fill(yk.begin(), yk.end(), 0.0);
  }

  // Residuals of the iterate; returns the scaled gate measure max(pres, dres, gap).
  double residuals() {
    A_mul(z.data(), Az.data());
    H_mul(z.data(), t.data());
    double gap = 0, pres = 0, obj = 0;
    for (int64_t i = 0; i < p; ++i) {
      y[i] = lam[p + i] - lam[i] + ye[i];
      r[i] = has[i] ? Az[i] - lo[i] - s[i] : 0.0;
      r[p + i] = has[p + i] ? hi[i] - Az[i] - s[p + i] : 0.0;
      r_e[i] = eq[i] ? Az[i] - lo[i] : 0.0;
      gap += (has[i] ? s[i] * lam[i] : 0.0) + (has[p + i] ? s[p + i] * lam[p + i] : 0.0);
      const double den = 1.0 + std::fabs(Az[i]);
      if (has[i]) pres = std::max(pres, std::fabs(r[i]) / (den + std::fabs(lo[i])));
      if (has[p + i]) pres = std::max(pres, std::fabs(r[p + i]) / (den + std::fabs(hi[i])));
      if (eq[i]) pres = std::max(pres, std::fabs(r_e[i]) / (den + std::fabs(lo[i])));
    }
    At_mul(y.data(), r_d.data());
    double big = 0, dres = 0;
    for (int64_t k = 0; k < n; ++k) {
      big = std::max({big, std::fabs(t[k]), std::fabs(r_d[k]), std::fabs(g[k])});
      obj += z[k] * (0.5 * t[k] + g[k]);
      r_d[k] += t[k] + g[k];
      dres = std::max(dres, std::fabs(r_d[k]));
    }
    mu = n_sides > 0 ? gap / double(n_sides) : 0.0;
    return std::max({pres, dres / (1.0 + big), gap / std::max(1.0, std::fabs(obj))});
  }

  static double max_step(const std::vector<double>& v, const std::vector<double>& dv,
                         const std::vector<char>& mask) {
    double a = 1.0;
    for (size_t k = 0; k < v.size(); ++k)
      if (mask[k] && dv[k] < 0) a = std::min(a, -v[k] / dv[k]);
    return a;
  }

  // One Newton solve for the complementarity targets rc (2p) -> dz, ds, dlam (the matrix
  // factored with the shift `eps`).
  void newton(const std::vector<double>& rc, double eps) {
    for (int64_t i = 0; i < p; ++i) {
      double wi = 0;
      if (has[i]) wi += (rc[i] + lam[i] * r[i]) / s[i];
      if (has[p + i]) wi -= (rc[p + i] + lam[p + i] * r[p + i]) / s[p + i];
      if (eq[i]) wi += d_eq() * r_e[i];
      yk[i] = wi;
    }
    At_mul(yk.data(), x.data());
    for (int64_t k = 0; k < n; ++k) x[k] = -r_d[k] - x[k];
    std::vector<double>& b = work;
    b.assign(x.begin(), x.end());
    solve(b.data(), dz.data(), eps);
    A_mul(dz.data(), Adz.data());
    for (int64_t i = 0; i < p; ++i) {
      ds[i] = has[i] ? Adz[i] + r[i] : 0.0;
      ds[p + i] = has[p + i] ? -Adz[i] + r[p + i] : 0.0;
    }
    for (int64_t k = 0; k < 2 * p; ++k) dlam[k] = has[k] ? -(rc[k] + lam[k] * ds[k]) / s[k] : 0.0;
  }

  // A Mehrotra predictor-corrector step; false where it went non-finite (nothing changed).
  // `fallback`: lam / s capped lower and the matrix shifted more (the step is redone so where
  // the factorization of a degenerate optimum broke down).
  bool step(bool fallback = false) {
    const double d_cap = fallback ? K::d_fallback * scale_H : K::d_max;
    const double eps = fallback ? K::reg_fallback * scale_H : reg();
    for (int64_t i = 0; i < p; ++i) {
      double d = 0;
      if (has[i]) d += std::min(lam[i] / s[i], d_cap);
      if (has[p + i]) d += std::min(lam[p + i] / s[p + i], d_cap);
      if (eq[i]) d = d_eq();
      D[i] = d;
    }
    factor(eps);
    std::vector<double> rc(2 * p);
    for (int64_t k = 0; k < 2 * p; ++k) rc[k] = has[k] ? s[k] * lam[k] : 0.0;
    newton(rc, eps);
    double ap = max_step(s, ds, has), ad = max_step(lam, dlam, has);
    if (quadratic) ap = ad = std::min(ap, ad);
    double mu_aff = 0;
    for (int64_t k = 0; k < 2 * p; ++k)
      if (has[k]) mu_aff += (s[k] + ap * ds[k]) * (lam[k] + ad * dlam[k]);
    mu_aff = n_sides > 0 ? mu_aff / double(n_sides) : 0.0;
    const double sigma = mu > 0 ? std::min(1.0, std::pow(mu_aff / mu, 3)) : 0.0;
    ds_aff = ds, dlam_aff = dlam;
    for (int64_t k = 0; k < 2 * p; ++k)
      rc[k] = has[k] ? s[k] * lam[k] + ds_aff[k] * dlam_aff[k] - sigma * mu : 0.0;
    newton(rc, eps);
    ap = max_step(s, ds, has), ad = max_step(lam, dlam, has);
    if (quadratic) ap = ad = std::min(ap, ad);
    ap *= K::step, ad *= K::step;
    double check = 0;
    for (int64_t k = 0; k < n; ++k) check += dz[k];
    for (int64_t k = 0; k < 2 * p; ++k) check += ds[k] + dlam[k];
    if (!std::isfinite(check)) return false;
    const double tiny = 1e-300;
    for (int64_t k = 0; k < n; ++k) z[k] += ap * dz[k];
    for (int64_t k = 0; k < 2 * p; ++k) {
      if (!has[k]) continue;
      s[k] = std::max(s[k] + ap * ds[k], tiny);
      lam[k] = std::max(lam[k] + ad * dlam[k], tiny);
    }
    for (int64_t i = 0; i < p; ++i)
      if (eq[i]) ye[i] += ad * d_eq() * (Adz[i] + r_e[i]);
    return true;
  }

  // ---- candidates in the given units ---------------------------------------------------

  // (zt, yt) in T from the scaled (xs, ys).
  void unscale(const double* xs, const double* ys) {
    zt.resize(n), yt.resize(p);
    for (int64_t k = 0; k < n; ++k) zt[k] = T(sc.col[k] * xs[k]);
    for (int64_t i = 0; i < p; ++i)
      yt[i] = T(i < m ? sc.row[i] * ys[i] / sc.cost : ys[i] / (sc.cost * sc.col[i - m]));
  }

  bool accepted(const double* xs, const double* ys, T tol) {
    unscale(xs, ys);
    verdict = accept(n, m, Ho, go, Co, loo, hio, zt.data(), yt.data(), tol, true, check);
    return verdict.ok;
  }

  // The active sides of the iterate (weakly active ones included) -> act.
  void guess_active() {
    for (int64_t i = 0; i < p; ++i) {
      bool a_lo = false, a_hi = false;
      if (eq[i]) {
        a_lo = y[i] <= 0, a_hi = y[i] > 0;
      } else {
        a_lo = has[i] && (lam[i] > s[i] || s[i] * s[i] <= K::weak * mu);
        a_hi = has[p + i] && (lam[p + i] > s[p + i] || s[p + i] * s[p + i] <= K::weak * mu);
        if (a_lo && a_hi) (lam[i] >= lam[p + i] ? a_hi : a_lo) = false;
      }
      act[i] = a_lo, act[p + i] = a_hi;
    }
  }

  // One polish on the active set `act`: min f with those sides as equalities, by the
  // proximal method of multipliers (one factorization, a few solves) -> (xp, yk); true where
  // the answer passes the test.
  bool polish_once(T tol, std::vector<double>& xp) {
    const double rho = K::rho_polish * scale_H, prox = K::prox_polish * scale_H;
    target.assign(p, 0.0);
    for (int64_t i = 0; i < p; ++i) {
      const bool a = act[i] || act[p + i];
      D[i] = a ? rho : 0.0;
      target[i] = act[p + i] ? hi[i] : (act[i] ? lo[i] : 0.0);
      yk[i] = a ? y[i] : 0.0;
    }
    factor(prox);
    xp = z;
    std::vector<double>& b = work;
    b.assign(n, 0.0);
    for (int it = 0; it < K::polish_solves; ++it) {
      for (int64_t i = 0; i < p; ++i) Adz[i] = yk[i] - D[i] * target[i];
      At_mul(Adz.data(), b.data());
      for (int64_t k = 0; k < n; ++k) b[k] = prox * xp[k] - g[k] - b[k];
      solve(b.data(), xp.data(), prox);
      A_mul(xp.data(), Adz.data());
      for (int64_t i = 0; i < p; ++i)
        if (D[i] > 0) yk[i] += D[i] * (Adz[i] - target[i]);
    }
    return accepted(xp.data(), yk.data(), tol);
  }

  // A rejected polish's corrected set (the JAX method's rule): add the sides its answer
  // violates, drop clearly wrong-sign multipliers; false where the set did not change.
  bool correct_active(double tol) {
    double y_max = 0;
    for (int64_t i = 0; i < p; ++i) y_max = std::max(y_max, std::fabs(yk[i]));
    const double y_slack = tol * (1.0 + y_max);
    bool changed = false;
    for (int64_t i = 0; i < p; ++i) {
      if (eq[i]) continue;
      const double a = Adz[i];
      const bool v_lo = has[i] && lo[i] - a > tol * (1.0 + std::fabs(lo[i]));
      const bool v_hi = has[p + i] && a - hi[i] > tol * (1.0 + std::fabs(hi[i]));
      bool n_lo = (act[i] && -yk[i] >= -y_slack) || v_lo;
      bool n_hi = (act[p + i] && yk[i] >= -y_slack) || v_hi;
      if (v_lo) n_hi = false;
      if (v_hi) n_lo = false;
      changed = changed || n_lo != bool(act[i]) || n_hi != bool(act[p + i]);
      act[i] = n_lo, act[p + i] = n_hi;
    }
    return changed;
  }

  // The polish from the iterate's guessed active set, corrected up to max_polish times; true
  // where an answer passed the test (z, y are then it). `budget`: factorizations left.
  bool polish(T tol, int64_t& budget) {
    guess_active();
    // The same set again only from an iterate much closer to the optimum.
    if (act == act_prev && mu > 1e-2 * mu_polished) return false;
    act_prev = act, mu_polished = mu;
    std::vector<double> xp;
    while (budget > 0) {
      --budget;
      const bool ok = polish_once(tol, xp);
      if (ok) {
        z = xp, y = yk;
        return true;
      }
      if (!correct_active(std::max(double(tol), 1e-12))) return false;
    }
    return false;
  }

  // ---- the method ----------------------------------------------------------------------

  // Solve (data in T, bounds sanitized: huge ones infinite) at the floored `tol`; writes z_out
  // (n), y_out, act_lo, act_hi (p), returns a QPStatus code; `iterations`: steps taken.
  int32_t run(int64_t n_, int64_t m_, const T* H_, const T* g_, const T* C_, const T* lo_,
              const T* hi_, T tol, int64_t max_iter, T* z_out, T* y_out, T* act_lo, T* act_hi,
              int64_t* iterations) {
    n = n_, m = m_, p = n_ + m_, Ho = H_, go = g_, Co = C_, loo = lo_, hio = hi_;
    *iterations = 0;
    tol = floor_tol(tol);
    verdict = Verdict<T>();
    for (int64_t k = 0; k < n; ++k) z_out[k] = 0;
    for (int64_t i = 0; i < p; ++i) y_out[i] = act_lo[i] = act_hi[i] = 0;
    bool bad, trivial;
    flags(bad, trivial);
    if (bad) return NUMERICAL_ERROR;
    if (!is_convex(n, Ho, work_t)) return NOT_CONVEX;
    if (trivial) return PRIMAL_INFEASIBLE;
    setup();
    start();
    int32_t status = MAX_ITER;
    int64_t budget = K::max_polish;
    bool polished = false;
    for (int64_t it = 0;; ++it) {
      *iterations = it;
      const double gate = residuals();
      if (gate <= 10.0 * double(tol) && accepted(z.data(), y.data(), tol)) {
        status = SOLVED;
        break;
      }
      if (gate <= std::max(double(tol), K::tol_loose) && budget > 0) {
        if (polish(tol, budget)) {
          status = SOLVED, polished = true;
          break;
        }
      }
      if (it > 0) {
        unscale(z.data(), y.data());
        if (primal_certificate(n, m, Co, loo, hio, yt.data(), work_t)) {
          status = PRIMAL_INFEASIBLE;
          break;
        }
        for (int64_t k = 0; k < n; ++k) zt[k] = T(sc.col[k] * dz[k]);
        if (dual_certificate(n, m, Ho, go, Co, loo, hio, zt.data(), work_t)) {
          for (int64_t k = 0; k < n; ++k) z_out[k] = zt[k];
          for (int64_t i = 0; i < p; ++i) y_out[i] = 0;
          return DUAL_INFEASIBLE;
        }
      }
      if (it >= max_iter || !(step() || step(true))) break;
    }
    unscale(z.data(), y.data());
    for (int64_t k = 0; k < n; ++k) z_out[k] = zt[k];
    for (int64_t i = 0; i < p; ++i) y_out[i] = yt[i];
    if (status == PRIMAL_INFEASIBLE) return status;
    if (status == MAX_ITER) accepted(z.data(), y.data(), tol);  // the residuals reported
    if (!polished) guess_active();
    for (int64_t i = 0; i < p; ++i) {
      act_lo[i] = (eq[i] || act[i]) ? T(1) : T(0);
      act_hi[i] = (eq[i] || act[p + i]) ? T(1) : T(0);
    }
    return status;
  }
};

}  // namespace jaxmpc
