r"""Dense convex QP solver: jit-, vmap- and grad-safe, with a status code.

Notation. One problem is

.. math::

    \min_z \tfrac12 z^\top H z + g^\top z
    \quad\text{s.t.}\quad l \le C z \le u,\qquad lb \le z \le ub,

with ``H: (n, n)`` symmetric PSD (only its symmetric part ``(H + H')/2`` is used), ``g: (n,)``,
``C: (m, n)``, bounds that may be infinite, and ``l == u`` meaning an equality row.  Stack the
rows as ``A = [C; I]`` (``p = m + n`` rows) with bounds ``lo = [l; lb]`` and ``hi = [u; ub]``.

Multipliers. ``y = lam_hi - lam_lo`` per row (positive: upper bound active, negative: lower
bound active), so the KKT conditions read

.. math::

    H z + g + C^\top y + y_{box} = 0,\quad
    y_i \ge 0 \text{ if } (Az)_i = hi_i,\quad y_i \le 0 \text{ if } (Az)_i = lo_i,\quad
    y_i = 0 \text{ otherwise}.

Preprocessing (once, at the face, for every method). Bounds of magnitude ``>= 1e20``
(`settings.NO_BOUND`) mean none and become infinite (the one sanitizer,
`_scaling.drop_huge_bounds`); every finite bound below that is a constraint. ``tol`` is floored
once, per dtype (`settings.floor_tol`).

The acceptance test (:mod:`._acceptance`, `jaxmpc.solvers.accept`). Every method's answer is
SOLVED only if it passes the one test, in the units of the given problem: each row against its
own bound (``viol_i <= tol (min(1, |A_i|) + |b_i|) + 100 eps |A_i| |z|``, so one loose bound
loosens no other row), stationarity per column, complementarity per side, everything finite
(a NaN anywhere fails), and ``H`` shown positive semidefinite by a factorization. A method
that stops without such an answer reports MAX_ITER; PRIMAL_INFEASIBLE and DUAL_INFEASIBLE come
only with a ray that passes the certificate test of the same module (returned in ``y, y_box``
or ``z``); NaN in the data is NUMERICAL_ERROR; an ``H`` that fails the convexity factorization
is NOT_CONVEX. The C++ kernel computes the same test (``native/src/qp_check.h``).

The methods (``method=``; the result of each is a `_contract.MethodResult`, turned into the
`QPSolution` once, with its derivative, at the face):

* ``"ipm"`` (:mod:`._ipm`): an infeasible-start primal-dual interior point method with
  Mehrotra's predictor-corrector on the Ruiz-equilibrated problem (:mod:`._scaling`), one
  ``n x n`` Cholesky of the reduced normal equations
  ``(H + C' D_C C + D_box + rho I) dz = r`` per iteration (``D = lam/s`` per side), a static
  regularization and, where roundoff breaks a factorization, that iteration redone with ``D``
  capped and ``M`` shifted (`settings.Settings`), polishing on the guessed active set, and
  OSQP's infeasibility tests on its diverging iterates (then checked as above). A converged
  answer that the test rejects in the given units gets two active-set rounds from its active
  set. The loop is a ``lax.while_loop`` with a static ``max_iter``: a vmapped batch runs until
  its slowest member stops (finished members are frozen).
* ``"active_set"`` (:mod:`._active_set_iter`): rounds of one Cholesky factorization on a
  guessed active set (:mod:`._active_set`) and the test; a rejected guess adds its most
  violated sides and drops its most wrong-sign multipliers. From a warm start's active set at
  most ``ActiveSetOptions.warm_rounds``, cold from the equality rows at most ``cold_rounds``;
  ``iterations`` counts rounds.
* ``"native"`` (:mod:`._native_qp`): the C++ Goldfarb-Idnani dual active-set kernel (CPU; needs
  ``H`` positive definite: the condensed OCP's is, ``R > 0``); ``iterations`` counts the
  sides it added.
* ``"admm"`` (:mod:`.admm`): OSQP-style ADMM of matrix-vector products, for large batches on a
  GPU.
* ``"auto"`` (default): the rule of `select_method`. On a CPU with the kernels: one FFI call
  (one problem or a vmapped batch), the kernel and, where it is not accepted, a C++ interior
  point method (:mod:`._native_qp`; cold, in double also for float32 data, every status of
  the contract): no JAX interior point method in the program (XLA's CPU runtime costs every
  operation of an executable at each call, branch taken or not: README, "A regression").
  Elsewhere the warm round and more rounds, then the JAX interior point method, each behind
  a ``lax.cond``; under ``vmap`` the JAX interior point method for every member.

Differentiation. ``z``, ``y`` and ``y_box`` carry a ``jax.custom_jvp`` (hence also reverse mode
by transposition) from implicit differentiation of the KKT conditions of the active set at the
solution: with ``a`` the active rows, ``K = [[H, A_a'], [A_a, 0]]`` and
``d(z, y_a) = -K^{-1} (dH z + dg + dC'y, dC_a z - d b_a)``.  One LU of ``K`` serves every
tangent/cotangent (``jnp.linalg.solve`` reuses it in the transpose).  At weakly active rows
(zero multiplier on the bound) the solution is not differentiable; such rows count as inactive.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import jaxmpc.solvers._active_set_iter as _active_set_iter
import jaxmpc.solvers._empty as _empty
import jaxmpc.solvers._ipm as _ipm
import jaxmpc.solvers._native_qp as _native_qp
import jaxmpc.solvers._scaling as _scaling

from ..tracing import traced_once
from ._contract import QP, MethodResult, QPSolution, to_solution
from .admm import ADMMOptions
from .admm import solve as _solve_admm
from .settings import floor_tol
from .status import QPStatus

__all__ = [
    "METHODS",
    "QP",
    "ActiveSetOptions",
    "QPSolution",
    "QPStatus",
    "select_method",
    "solve_qp",
]

Array = jax.Array
METHODS = ("auto", "ipm", "active_set", "native", "admm")
"""The values `solve_qp` accepts as ``method`` (module docstring: what each runs)."""
_FIELDS = ("H", "g", "C", "l", "u", "lb", "ub")


class ActiveSetOptions(NamedTuple):
    """Static settings of the active-set rounds (``method="auto"`` and ``"active_set"``).

    Attributes:
      warm_rounds: rounds from a warm start's active set (each one Cholesky factorization).
      cold_rounds: rounds from the equality rows alone, without a warm start.
      cold_max_n: without a warm start, the rounds (and on a CPU the kernel) run only for
        ``n <= cold_max_n`` (``"auto"``); a rejected cold start costs its rounds on top of
        the interior point method, and grows with ``n`` (`benchmarks/bench.py`'s horizon
        rows measure it).
    """

    warm_rounds: int = 6
    cold_rounds: int = 8
    cold_max_n: int = 128


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def validate(qp: QP, warm_start: QPSolution | None, max_iter, tol) -> QP:
    """``qp`` with every field an array of one floating dtype; raises ``TypeError`` /
    ``ValueError`` naming the argument for a wrong type, shape, iteration limit or tolerance,
    or crossed concrete bounds."""
    if not isinstance(qp, QP):
        raise TypeError(f"qp: expected a jaxmpc.QP, got {type(qp).__name__}")
    if not isinstance(max_iter, int | np.integer) or isinstance(max_iter, bool) or max_iter < 1:
        raise ValueError(f"max_iter: expected a static Python int >= 1, got {max_iter!r}")
    if not isinstance(tol, float | int | np.floating) or not tol > 0:
        raise ValueError(f"tol: expected a static Python float > 0, got {tol!r}")
    arrs = {}
    for name in _FIELDS:
        x = getattr(qp, name)
        if not hasattr(x, "dtype"):
            x = np.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise TypeError(f"qp.{name}: expected a floating dtype, got {x.dtype}")
        arrs[name] = x
    H, g, C = arrs["H"], arrs["g"], arrs["C"]
    if g.ndim != 1:
        raise ValueError(f"qp.g: expected shape (n,), got {g.shape}")
    n = g.shape[0]
    if H.shape != (n, n):
        raise ValueError(f"qp.H: expected shape (n, n) = {(n, n)} (n from g), got {H.shape}")
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"qp.C: expected shape (m, n) with n = {n}, got {C.shape}")
    m = C.shape[0]
    for name, size in (("l", m), ("u", m), ("lb", n), ("ub", n)):
        if arrs[name].shape != (size,):
            raise ValueError(f"qp.{name}: expected shape ({size},), got {arrs[name].shape}")
    for lo, hi in (("l", "u"), ("lb", "ub")):
        a, b = arrs[lo], arrs[hi]
        if _is_concrete(a) and _is_concrete(b) and np.any(np.asarray(a) > np.asarray(b)):
            i = int(np.argmax(np.asarray(a) > np.asarray(b)))
            raise ValueError(f"qp.{lo} <= qp.{hi} expected elementwise; violated at index {i}")
    dtype = jnp.result_type(*arrs.values())
    if warm_start is not None:
        if not isinstance(warm_start, QPSolution):
            raise TypeError(f"warm_start: expected a QPSolution or None, got {type(warm_start)}")
        for name, size in (("z", n), ("y", m), ("y_box", n)):
            shape = jnp.shape(getattr(warm_start, name))
            if shape != (size,):
                raise ValueError(f"warm_start.{name}: expected shape ({size},), got {shape}")
    return QP(*(jnp.asarray(arrs[k], dtype) for k in _FIELDS))


def _check_method(method, options):
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    wanted = {"admm": ADMMOptions, "auto": ActiveSetOptions, "active_set": ActiveSetOptions}
    kind = wanted.get(method)
    if options is not None and (kind is None or not isinstance(options, kind)):
        expected = "None" if kind is None else f"a {kind.__name__} or None"
        raise TypeError(
            f"options: expected {expected} for method={method!r}, got {type(options).__name__}"
        )


def _check_native(qp: QP):
    if not _native_qp.usable(qp):
        raise ValueError(
            f"method='native': no native kernel for {qp.g.dtype} here (see "
            "jaxmpc.native.status()); use method='auto' or 'active_set'"
        )
    if jax.default_backend() != "cpu":
        raise ValueError("method='native': the kernel runs on the CPU only; use method='auto'")


def _warm_round_first(qp: QP, warm: bool) -> bool:
    """Whether ``"auto"`` tries a warm start's round before the CPU kernel (below float64)."""
    return warm and jnp.finfo(qp.g.dtype).bits < 64


def _native_cpu(qp: QP, small: bool) -> bool:
    """Whether ``"auto"`` runs the native kernel and its C++ interior point method (static)."""
    return _native_qp.usable(qp) and jax.default_backend() == "cpu" and small


def select_method(qp: QP, warm_start: QPSolution | None = None, options=None) -> list[str]:
    """The rule of ``method="auto"`` for one problem, as the ordered list of stages it tries
    (each stage runs only where the ones before it were rejected by the acceptance test):

    1. on a CPU with the native kernels built (`jaxmpc.native.available`) and
       ``n <= cold_max_n``: ``"native"``, warm start or not in float64 (the kernel's Cholesky
       factorization is its convexity proof; a warm round before it cost more than it saved),
       after the warm round (below) in float32; then ``"native_ipm"``, the C++ interior point
       method, in the kernel's own FFI call (no JAX interior point method in the program);
    2. elsewhere, with a warm start, ``"warm_round"``: one active-set round on its active set,
       then ``"active_set"`` (more rounds, from the warm set or, cold and ``n <=
       cold_max_n``, from the equality rows);
    3. ``"ipm"``, the JAX interior point method (where no ``"native_ipm"`` ran before it).

    Only the interior point methods report infeasibility. Under ``jax.vmap``: ``["native",
    "native_ipm"]`` on a CPU with the kernels (one call for the batch, over the kernel
    library's threads), elsewhere ``["ipm"]`` (a ``lax.cond`` with a batched predicate runs
    both branches). Shapes and dtype decide it, never values.
    """
    opts = ActiveSetOptions() if options is None else options
    n = jnp.shape(qp.g)[0]
    small = n <= opts.cold_max_n
    if _native_cpu(qp, small):
        first = ["warm_round"] if _warm_round_first(qp, warm_start is not None) else []
        return first + ["native", "native_ipm"]
    stages = ["warm_round"] if warm_start is not None else []
    if small or warm_start is not None:
        stages.append("active_set")
    return stages + ["ipm"]


def solve_qp(
    qp: QP,
    *,
    warm_start: QPSolution | None = None,
    max_iter: int = 50,
    tol: float = 1e-9,
    method: str = "auto",
    options: ActiveSetOptions | ADMMOptions | None = None,
) -> QPSolution:
    """Solve one convex QP (module docstring: the problem, the methods, the acceptance test).

    Args:
      qp: the problem; see [`QP`][jaxmpc.QP] for shapes.  Arrays of one floating dtype (mixed
        dtypes are promoted); float32 and float64 both work; the solution has that dtype.
      warm_start: a previous [`QPSolution`][jaxmpc.QPSolution] of a problem with the same
        shapes: its active set (the multipliers' signs) is tried first by the active-set
        methods, and its ``z, y, y_box`` seed the interior point method and ADMM.
      max_iter: static iteration limit of the interior point method (of ADMM for
        ``method="admm"``: a few hundred to thousands).
      tol: static relative tolerance of the acceptance test, floored at ``100 eps`` of the
        dtype (`jaxmpc.solvers.settings.floor_tol`; about 1.2e-5 in float32).
      method: static; ``"auto"`` (the rule of `select_method`), ``"ipm"`` (the interior point
        method alone), ``"active_set"`` (the JAX active-set rounds alone), ``"native"`` (the
        C++ dual active-set kernel alone: CPU, needs ``H`` positive definite), ``"admm"``
        (matrix-vector iterations, for large ``vmap`` batches on a GPU). A method that finds
        no accepted answer reports MAX_ITER (``"active_set"`` and ``"native"`` never report
        infeasibility).
      options: static; `ActiveSetOptions` for ``"auto"`` and ``"active_set"``,
        `jaxmpc.solvers.admm.ADMMOptions` for ``"admm"``, ``None`` for the defaults.

    Returns:
      QPSolution: ``z, y, y_box`` are differentiable (implicit differentiation) with
      respect to every array of ``qp``; ``status`` is SOLVED only where the answer passed the
      acceptance test.

    Examples:
        `min 1/2 ||z||^2 - z_1 - z_2` subject to `z_1 + z_2 <= 1`, `0 <= z <= 1`: the
        solution is `(1/2, 1/2)`, with multiplier `1/2` on the active row.

        >>> import jax.numpy as jnp
        >>> from jaxmpc.solvers import QP, QPStatus, solve_qp
        >>> qp = QP(H=jnp.eye(2), g=-jnp.ones(2), C=jnp.ones((1, 2)), l=jnp.array([-jnp.inf]),
        ...         u=jnp.ones(1), lb=jnp.zeros(2), ub=jnp.ones(2))
        >>> sol = solve_qp(qp)
        >>> QPStatus(int(sol.status)).name
        'SOLVED'
        >>> [round(float(v), 5) for v in sol.z], round(float(sol.y[0]), 5)
        ([0.5, 0.5], 0.5)
    """
    _check_method(method, options)
    qp = validate(qp, warm_start, max_iter, tol)
    tol = floor_tol(tol, qp.g.dtype)
    qp = _scaling.drop_huge_bounds(qp)
    data = jax.tree.map(lax.stop_gradient, qp)
    warm = None
    if warm_start is not None:
        dtype = qp.g.dtype
        w = [jnp.asarray(v, dtype) for v in (warm_start.z, warm_start.y, warm_start.y_box)]
        warm = tuple(lax.stop_gradient(jnp.where(jnp.isfinite(v), v, 0.0)) for v in w)
    if method == "native":
        _check_native(qp)
    return to_solution(qp, _run_method(method, options, max_iter, tol, data, warm))


def _dispatch(method, options, max_iter: int, tol: float, data: QP, warm) -> MethodResult:
    """The chosen method on the validated, sanitized problem (no gradients)."""
    if data.g.shape[0] == 0:  # no variables (e.g. an OCP with nu = 0): no method to run
        return _empty.solve(data, tol)
    if method == "ipm":
        return _ipm.solve_method(data, warm, max_iter, tol)
    if method == "admm":
        admm_warm = None if warm is None else (warm[0], jnp.concatenate(warm[1:]))
        return _solve_admm(data, admm_warm, max_iter, tol, options)
    if method == "native":
        return _native_qp.solve(data, tol)
    if method == "active_set":
        return _solve_active_set(data, warm, tol, options or ActiveSetOptions())
    return _solve_auto(data, warm, max_iter, tol, options or ActiveSetOptions())


# Traced once per method, settings and shapes (`jaxmpc.tracing`): a closed loop calls
# the QP in several places, and under `vmap` every enclosing `while_loop` traces its body again.
_run_method = traced_once(_dispatch, static_argnums=(0, 1, 2, 3))


def _solve_active_set(qp: QP, warm, tol: float, opts: ActiveSetOptions) -> MethodResult:
    """The JAX active-set rounds alone: from the warm start's active set or, cold, from the
    equality rows (MAX_ITER where every round is rejected); ``iterations``: rounds run."""
    cold = warm is None
    y0, yb0 = _cold_start(qp)[1:] if cold else warm[1:]
    rounds = opts.cold_rounds if cold else opts.warm_rounds
    fraction = _active_set_iter.COLD_FRACTION if cold else _active_set_iter.WARM_FRACTION
    best, k = _active_set_iter.solve_rounds(qp, y0, yb0, tol, rounds, fraction)
    return best._replace(iterations=k)


def _cold_start(qp: QP):
    dtype = qp.g.dtype
    zeros = jnp.zeros(qp.g.shape, dtype)
    return zeros, jnp.zeros((qp.C.shape[0],), dtype), zeros


def _solve_auto(qp: QP, warm, max_iter: int, tol: float, opts: ActiveSetOptions) -> MethodResult:
    """The rule of `select_method`: on a CPU with the kernels one native call (after a warm
    round behind a ``lax.cond`` in float32), one problem or the batch; elsewhere the JAX
    stages, each behind a ``lax.cond``, or (``custom_vmap``) the JAX interior point method."""
    cold = warm is None
    start = _cold_start(qp) if cold else warm
    rounds = opts.cold_rounds if cold else opts.warm_rounds
    fraction = _active_set_iter.COLD_FRACTION if cold else _active_set_iter.WARM_FRACTION
    small = qp.g.shape[0] <= opts.cold_max_n

    def ipm(qp, start):
        return _ipm.solve_method(qp, None if cold else start, max_iter, tol)

    def then(result, fallback):
        return lax.cond(result.status == QPStatus.SOLVED, lambda: result, fallback)

    def rounds_path(qp, start):
        d, s, first, chk = _active_set_iter.first_round(qp, start[1], start[2], tol)
        more = lambda: _active_set_iter.more_rounds(d, s, first, chk, rounds, fraction)[0]  # noqa: E731
        return then(first, more)

    def native(qp, start):
        # The kernel, then (same call) the C++ interior point method; it starts cold.
        return _native_qp.solve(qp, tol, stages=_native_qp.KERNEL_THEN_IPM, ipm_max_iter=max_iter)

    def native_path(qp, start):
        if not _warm_round_first(qp, not cold):  # float64: a warm round first cost the
            return native(qp, start)  # bench loop's warm solves twice the kernel alone
        # float32, warm: the round first (on the kernel's rougher float32 answers the arm's
        # SQP missed its step tolerance), then the native call.
        first = _active_set_iter.first_round(qp, start[1], start[2], tol)[2]
        return then(first, lambda: native(qp, start))

    def jax_path(qp, start):
        if cold and not small:
            return ipm(qp, start)
        return then(rounds_path(qp, start), lambda: ipm(qp, start))

    @jax.custom_batching.custom_vmap
    def run(qp, start):
        if not (_native_qp.usable(qp) and small):
            return jax_path(qp, start)
        # Chosen per platform when lowered: the CPU's program holds the native call alone.
        return lax.platform_dependent(qp, start, cpu=native_path, default=jax_path)

    @run.def_vmap
    def _run_batched(axis_size, in_batched, qp, start):
        in_axes = jax.tree.map(lambda b: 0 if b else None, tuple(in_batched))
        # Chosen at trace time (as `select_method` describes it).
        body = native if _native_cpu(qp, small) else ipm
        out = jax.vmap(body, in_axes=in_axes)(qp, start)
        return out, jax.tree.map(lambda _: True, out)

    return run(qp, start)
