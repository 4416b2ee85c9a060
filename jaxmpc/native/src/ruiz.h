// Ruiz equilibration of a QP, as jaxmpc/solvers/_scaling.py's `equilibrate` (3 steps on
// [[H, C'], [C, 0]], each dividing every column and row by the square root of its inf-norm,
// norms clipped to [1e-4, 1e4]; the cost factor from OSQP's rule), in double. No XLA include.
//
// With z = D x and the rows of C times E, the scaled problem is
//   min c/2 x'(D H D)x + c (D g)'x  s.t.  E lo_C <= E C D x <= E hi_C,  lb/D <= x <= ub/D,
// and its multipliers map back as y_C = E y_x / c, y_box = y_box_x / (c D).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace jaxmpc {

struct Scaling {
  std::vector<double> col, row;  // D (n,), E (m,)
  double cost = 1;
};

inline double ruiz_factor(double v) {
  if (!(v > 0)) return 1.0;
  return 1.0 / std::sqrt(std::min(std::max(v, 1e-4), 1e4));
}

// D, E and c of H (n, n) and C (m, n), row-major and finite.
inline void equilibrate(int64_t n, int64_t m, const double* H, const double* g, const double* C,
                        Scaling& sc, std::vector<double>& work) {
  sc.col.assign(n, 1.0);
  sc.row.assign(m, 1.0);
  work.resize(n + m);
  double* cn = work.data();
  double* rn = work.data() + n;
  for (int it = 0; it < 3; ++it) {
    std::fill(cn, cn + n + m, 0.0);
    for (int64_t i = 0; i < n; ++i)
      for (int64_t j = 0; j < n; ++j)
        cn[j] = std::max(cn[j], std::fabs(H[i * n + j]) * sc.col[i] * sc.col[j]);
    for (int64_t i = 0; i < m; ++i)
      for (int64_t j = 0; j < n; ++j) {
        const double v = std::fabs(C[i * n + j]) * sc.row[i] * sc.col[j];
        cn[j] = std::max(cn[j], v);
        rn[i] = std::max(rn[i], v);
      }
    for (int64_t j = 0; j < n; ++j) sc.col[j] *= ruiz_factor(cn[j]);
    for (int64_t i = 0; i < m; ++i) sc.row[i] *= ruiz_factor(rn[i]);
  }
  double h_col = 0, g_max = 0;
  for (int64_t j = 0; j < n; ++j) {
    double c = 0;
    for (int64_t i = 0; i < n; ++i)
      c = std::max(c, std::fabs(H[i * n + j]) * sc.col[i] * sc.col[j]);
    h_col += c;
    g_max = std::max(g_max, std::fabs(sc.col[j] * g[j]));
  }
  h_col = n > 0 ? h_col / double(n) : 0.0;
  const double big = std::max(h_col, g_max);
  sc.cost = big > 0 ? 1.0 / std::min(std::max(big, 1e-4), 1e4) : 1.0;
}

}  // namespace jaxmpc
