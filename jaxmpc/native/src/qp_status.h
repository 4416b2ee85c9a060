// The statuses and the three numbers the native QP kernel shares with the Python side, in one
// place: the kernel's own exit reasons (`Exit`), jaxmpc's status codes (`QPStatus`, the values
// of jaxmpc/solvers/status.py) and the mapping between them (`qp_status`). The constants
// equal jaxmpc/solvers/settings.py's (tests/test_native_build.py reads this file and compares).
#pragma once

#include <cstdint>
#include <limits>

namespace jaxmpc {

// A bound at or beyond this magnitude means none (lo <= -NO_BOUND: no lower side, hi >=
// NO_BOUND: no upper side), as jaxmpc.solvers._scaling.drop_huge_bounds does.
constexpr double NO_BOUND = 1e20;
// The smallest tolerance of a dtype, in units of its machine epsilon.
constexpr double TOL_FLOOR_EPS = 100.0;
// Roundoff allowance of a row or column test, in eps times the magnitude of its products.
constexpr double ROUNDOFF_EPS = 100.0;

template <typename T>
constexpr T eps() {
  return std::numeric_limits<T>::epsilon();
}

// settings.floor_tol: tol floored at TOL_FLOOR_EPS machine epsilons (NaN tol: the floor).
template <typename T>
inline T floor_tol(T tol) {
  const T floor = T(TOL_FLOOR_EPS) * eps<T>();
  return tol > floor ? tol : floor;
}

template <typename T>
constexpr T roundoff() {
  return T(ROUNDOFF_EPS) * eps<T>();
}

// Why the dual active-set iteration stopped.
enum class Exit : int32_t {
  kConverged = 0,    // no side violated beyond its own limit
  kNotDefinite = 1,  // H's Cholesky factorization failed (not positive definite)
  kNoStep = 2,       // the side to add is dependent on the active ones and violated
  kMaxIter = 3,      // the iteration limit
  kNonFinite = 4,    // non-finite data (H, g, C), a NaN bound, or a non-finite iterate
};

// jaxmpc.QPStatus (jaxmpc/solvers/status.py).
enum QPStatus : int32_t {
  SOLVED = 0,
  MAX_ITER = 1,
  PRIMAL_INFEASIBLE = 2,
  DUAL_INFEASIBLE = 3,
  NUMERICAL_ERROR = 4,
  NOT_CONVEX = 8,  // not reported by the kernel (its failed Cholesky is NUMERICAL_ERROR)
};

// The status the kernel reports: SOLVED only where the acceptance test passed; non-finite
// data or a Hessian that did not factor: NUMERICAL_ERROR; anything else (iteration limit, no
// step, an answer the test rejected): MAX_ITER.
inline int32_t qp_status(Exit exit, bool accepted) {
  if (exit == Exit::kNotDefinite || exit == Exit::kNonFinite) return NUMERICAL_ERROR;
  return accepted ? SOLVED : MAX_ITER;
}

}  // namespace jaxmpc
