r"""Bounded active-set correction rounds behind :func:`jaxmpc.solve_qp`.

Notation as in :mod:`._active_set`: rows of ``[C; I]`` (``p = m + n``), active sides
``Sides(dn, up): (p,)`` bool.

From a guessed active set (a warm start's multipliers, or nothing but the equality rows), each
round solves the QP with the active sides held as equalities (``_active_set.solve_on``: one
Cholesky factorization) and checks optimality to ``tol`` (``_active_set.check``). A rejected
candidate corrects its set as a primal-dual active-set method does, the worst sides first:
the sides violated beyond the primal limit by at least a fraction of the largest violation
are added (a violated lower side replaces an active upper one of the same row), the sides
whose multipliers have a wrong sign beyond the dual slack by at least that fraction of the
largest are dropped (``WARM_FRACTION`` from a warm start, ``COLD_FRACTION`` from nothing);
equality rows stay. The next round starts its multiplier steps from the last multipliers.
The rounds stop at the first accepted candidate, when the correction changes nothing, or
after a static number of rounds (``lax.while_loop``: jit-, vmap- and grad-safe; the data
carries no gradient here, the implicit derivative is attached by the caller). An accepted
candidate satisfies the KKT conditions to ``tol``: it is an optimum, whatever path led to it;
one not accepted is left to the interior point method.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from ._active_set import Check, Sides, check, guess, prepare, result, solve_on
from ._contract import MethodResult
from .status import QPStatus

# Sides changed per round: those within this fraction of the largest violation (wrong sign).
# From a warm start, changing every one at once (a plain primal-dual active-set step) cycled
# on the OCP's degenerate vertices (box and cumulative rows active together) and one at a time
# needed about twice the rounds; 0.5 accepted as many as the 3 largest without a sort. From
# nothing (cold), changing all at once did best. The acceptance of the bench loop's warm
# rounds is measured by `benchmarks/bench.py` (its "warm round" column in
# `benchmarks/results/bench-cpu-quick.md`).
WARM_FRACTION = 0.5
COLD_FRACTION = 0.0


def correct(s: Sides, chk: Check, eq, fraction: float) -> Sides:
    """The next active set after the rejected check ``chk``: the sides violated beyond their
    limits by at least ``fraction`` (static) of the largest excess added, the sides whose
    multipliers have a wrong sign beyond ``y_slack`` by at least ``fraction`` of the largest
    dropped, equality rows ``eq: (p,)`` kept."""
    excess = chk.excess  # (2, p)
    worst = jnp.max(excess, axis=0)
    add = (worst > 0) & (worst >= fraction * jnp.max(worst))
    add_lo, add_hi = add & (excess[0] > 0), add & (excess[1] > 0)
    wrong = chk.wrong - chk.y_slack
    drop = (wrong > 0) & (wrong >= fraction * jnp.max(wrong))
    dn = ((s.dn & ~drop) | add_lo) & ~add_hi
    up = ((s.up & ~drop) | add_hi) & ~add_lo
    return Sides(dn | eq, up | eq)


def _ok(r: MethodResult):
    return r.status == QPStatus.SOLVED


def _changed(a: Sides, b: Sides):
    return jnp.any(a.dn != b.dn) | jnp.any(a.up != b.up)


def first_round(qp, y0, yb0, tol: float):
    """The first round, from the active set of ``y0: (m,)``, ``yb0: (n,)``: ``(Data, Sides,
    MethodResult, Check)``. ``qp``: a validated ``QP`` with huge bounds dropped and no gradients;
    ``tol`` static."""
    d = prepare(qp, tol)
    s = guess(d, y0, yb0)
    z, y, y_box = solve_on(d, s, y0)
    chk = check(d, s, z, y, y_box)
    return d, s, result(s, z, y, y_box, chk), chk


def more_rounds(d, s: Sides, first: MethodResult, chk: Check, rounds: int, fraction: float):
    """Rounds ``2..rounds`` (static; ``fraction``: see ``correct``) after the rejected first
    one (``s, first, chk``: its sides, candidate and check), in a ``lax.while_loop`` that stops
    at the first accepted candidate or an unchanged set: ``(the last MethodResult, rounds run)``.
    The first round runs outside the loop: a loop round costs ~1.5x as much on a CPU (it fuses
    less), and most warm starts are accepted there."""
    nxt = correct(s, chk, d.eq, fraction)

    def cond(c):
        k, _, best, changed = c
        return (k < rounds) & ~_ok(best) & changed

    def body(c):
        k, s, best, _ = c
        z, y, y_box = solve_on(d, s, best.y[: d.C.shape[0]])
        chk = check(d, s, z, y, y_box)
        nxt = correct(s, chk, d.eq, fraction)
        return k + 1, nxt, result(s, z, y, y_box, chk), _changed(nxt, s)

    k, _, best, _ = lax.while_loop(cond, body, (jnp.int32(1), nxt, first, _changed(nxt, s)))
    return best, k


def solve_rounds(qp, y0, yb0, tol: float, rounds: int, fraction: float = WARM_FRACTION):
    """At most ``rounds`` (static, >= 1) rounds from the active set of ``y0``, ``yb0``:
    ``(the last MethodResult (ok where accepted), rounds run)``; the later rounds run only where
    the first is rejected (``lax.cond``)."""
    d, s, first, chk = first_round(qp, y0, yb0, tol)
    return lax.cond(
        _ok(first),
        lambda: (first, jnp.int32(1)),
        lambda: more_rounds(d, s, first, chk, rounds, fraction),
    )
