"""The stages of one iteration of the interior point loop (see :mod:`._ipm`).

``measure`` (residuals and status of the iterate), ``direction`` (factor the one matrix,
then the interior point or projection solves), ``check_candidate`` (the polish's KKT test and
active-set correction), ``advance`` (the next state). Shapes: ``n`` variables, ``p = m + n``
rows, ``(2, p)`` per side.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

import jaxmpc.solvers._lapack as _lapack

from ._ipm_state import (
    DUAL_INFEASIBLE,
    IPM,
    MAX_ITER,
    NUMERICAL_ERROR,
    POLISH,
    PRIMAL_INFEASIBLE,
    SOLVED,
    START,
    Context,
    Settings,
    State,
)
from .status import RUNNING

Array = jax.Array
MAX_POLISH = 8  # polish attempts in a row
POLISH_SOLVES = 3
WEAK = 100.0  # s^2 <= WEAK mu: a side counts as (weakly) active for a polish


class Measure(NamedTuple):
    """Residuals and status of the current iterate."""

    y: Array  # (p,) row multipliers
    r_d: Array  # (n,) dual residual H z + g + A'y
    r: Array  # (2, p) slack residuals
    r_e: Array  # (p,) equality residuals
    res: Array  # (2,) reported primal violation and dual residual (inf-norms)
    gap: Array  # s'lam
    conv_full: Array  # bool: KKT to tol
    conv_loose: Array  # bool: KKT to tol_loose
    status: Array  # int: RUNNING or the status to stop with


class Direction(NamedTuple):
    """Outcome of this iteration's solves."""

    pol: Array  # bool: this iteration is a polish
    proj: Array  # bool: a weighted projection (polish or start), not an interior point step
    act: Array  # (2, p) active set the projection used
    act_ipm: Array  # (2, p) active set guessed from the interior point iterate
    x: Array  # (n,) the direction (interior point) or the projected point
    Ax: Array  # (p,)
    yc: Array  # (p,) candidate multipliers of a projection
    ds: Array  # (2, p) slack step
    dlam: Array  # (2, p) multiplier step
    alpha: Array  # (2,) primal and dual step lengths


class Candidate(NamedTuple):
    """The polish's KKT test."""

    ok: Array  # bool: (x, yc) satisfies the KKT conditions to tol
    retry: Array  # bool: polish again with act_new
    act_new: Array  # (2, p) corrected active set
    res: Array  # (2,) its primal violation and dual residual


def max_step(v, dv):
    """Largest ``alpha <= 1`` with ``v + alpha dv >= 0``, per leading index of ``v``."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio, axis=tuple(range(1, v.ndim))))


def regularize(cx: Context, cfg: Settings, st: State, D, diag_eps):
    """``(D, diag_eps)`` for ``M``: as given, or, once a factorization broke down (``D``
    spanning more orders of magnitude than the dtype holds, as at a degenerate optimum; the
    iteration is then redone, see ``advance``), ``D`` capped at ``d_fallback scale_H`` and the
    diagonal shifted by ``delta_dyn`` times a bound on ``max diag M``: a dynamic
    regularization that keeps every factorization defined, without a second factorization."""
    boost = st.boosted > 0
    D = jnp.where(boost, jnp.minimum(D, cfg.d_fallback * cx.scale_H), D)
    shift = cfg.delta_dyn * (cx.scale_H + jnp.max(D) * cx.a_col2)
    return D, diag_eps + jnp.where(boost, shift, 0.0)


def measure(cx: Context, cfg: Settings, st: State) -> Measure:
    """Residuals, convergence, infeasibility certificates and the status to stop with."""
    n, m = cx.g.shape[0], cx.C.shape[0]
    sgn, fs, feq, has = cx.sgn, cx.fs, cx.feq, cx.has
    z, dz, s, lam = st.z, st.dz, st.s, st.lam
    start = st.mode == START
    y = st.y
    HCz = cx.HC @ st.z_dz.T  # (n + m, 2): z, dz
    Hz, Hdz = HCz[:n, 0], HCz[:n, 1]
    Az = jnp.concatenate([HCz[n:, 0], z])
    Adz = jnp.concatenate([HCz[n:, 1], dz])
    Aty = cx.At(y)
    r_d = Hz + cx.g + Aty
    r = fs * (sgn * Az - s - cx.bb)  # (2, p)
    r_e = feq * (Az - cx.beq)
    viol = jnp.maximum(jnp.max(jnp.where(has, cx.bb - sgn * Az, 0.0), axis=0), jnp.abs(r_e))
    n_max = jnp.max(jnp.abs(jnp.stack([r_d, Hz, Aty, Hdz, dz])), axis=1)
    # Rows: |r0|, |r1|, |r_e|, |Az|, |y|, violation, ray tests (inequality, equality).
    p_max = jnp.max(
        jnp.stack(
            [
                *jnp.abs(r),
                jnp.abs(r_e),
                jnp.abs(Az),
                jnp.abs(y),
                viol,
                jnp.max(jnp.where(has, -sgn * Adz, -jnp.inf), axis=0),
                jnp.where(feq > 0, jnp.abs(Adz), -jnp.inf),
            ]
        ),
        axis=1,
    )
    # Sums: gap s'lam, Farkas support hi'y+ + lo'y-, z'Hz, g'z, g'dz (padded to p).
    pad = jnp.zeros((m,), z.dtype)
    sums = jnp.sum(
        jnp.stack(
            [
                s[0] * lam[0] + s[1] * lam[1],
                cx.bs[1] * jnp.maximum(y, 0.0) + cx.bs[0] * jnp.minimum(y, 0.0),
                jnp.concatenate([z * Hz, pad]),
                jnp.concatenate([cx.g * z, pad]),
                jnp.concatenate([cx.g * dz, pad]),
            ]
        ),
        axis=1,
    )
    gap = sums[0]
    pres = jnp.max(p_max[:3]) / (1.0 + jnp.maximum(p_max[3], cx.b_norm))
    dres = n_max[0] / (1.0 + jnp.maximum(jnp.maximum(n_max[1], n_max[2]), cx.g_norm))
    gap_ref = jnp.maximum(1.0, jnp.abs(0.5 * sums[2] + sums[3]))
    small = jnp.maximum(pres, dres), gap / gap_ref
    conv_full = (small[0] <= cfg.tol) & (small[1] <= cfg.tol) & ~start
    conv_loose = (small[0] <= cfg.tol_loose) & (small[1] <= cfg.tol_loose) & ~start
    y_norm, d_norm, e = p_max[4], n_max[4], cfg.eps_inf
    pinf = (y_norm > 0) & (n_max[2] <= e * y_norm) & (sums[1] < -e * y_norm)
    ray = (
        (d_norm > 0)
        & (n_max[3] <= e * cx.scale_H * d_norm)
        & (sums[4] < -e * d_norm)
        & (p_max[6] <= e * d_norm)
        & (p_max[7] <= e * d_norm)
    )
    finite = jnp.isfinite(jnp.sum(n_max) + jnp.sum(p_max[:6]) + gap)
    status = jnp.where(pinf, PRIMAL_INFEASIBLE, RUNNING)
    status = jnp.where(~pinf & ray, DUAL_INFEASIBLE, status)
    status = jnp.where(st.iterations >= cfg.max_iter, MAX_ITER, status)
    status = jnp.where(conv_full | start, RUNNING, status)
    status = jnp.where(finite | start, status, NUMERICAL_ERROR)
    status = jnp.where(cx.bad, NUMERICAL_ERROR, status)
    status = jnp.where(~cx.bad & cx.trivial, PRIMAL_INFEASIBLE, status)
    res = jnp.stack([p_max[5], n_max[0]])
    return Measure(y, r_d, r, r_e, res, gap, conv_full, conv_loose, status)


def direction(cx: Context, cfg: Settings, st: State, ms: Measure) -> Direction:
    """Factor ``M(D, eps)`` once, then 2 interior point solves (predictor, corrector), 3
    polish solves (proximal method of multipliers) or 1 start solve."""
    m = cx.C.shape[0]
    fs, feq, sgn, y = cx.fs, cx.feq, cx.sgn, ms.y
    s, lam, mode = st.s, st.lam, st.mode
    start = mode == START
    pol = (mode == POLISH) | ms.conv_full | (ms.conv_loose & (st.loose_tried == 0))
    proj = pol | start
    mu = ms.gap / cx.n_sides
    # Active: the multiplier dominates the slack with the right sign, or the slack is as
    # small as a weakly active side's (s ~ lam ~ sqrt(mu)) on a degenerate optimum.
    weak = s * s <= WEAK * mu
    act_ipm = (cx.has & (((lam > s) & (sgn * y < 0)) | weak)) | (feq > 0)
    act_ipm = jnp.where(feq > 0, jnp.stack([y <= 0, y > 0]), act_ipm).astype(y.dtype)
    act = jnp.where(mode == POLISH, st.act, act_ipm)
    # Projection weights W and targets b: polish rho on the active set; start 1 on every
    # finite side (towards the middle of two-sided rows) and d_eq on equalities.
    a = act[0] + act[1]
    w_start = fs[0] + fs[1] + cx.d_eq
    W = jnp.where(start, w_start, cx.rho * a)
    Wb = jnp.where(
        start, fs[0] * cx.bb[0] - fs[1] * cx.bb[1] + cx.d_eq * cx.beq, W * jnp.sum(act * cx.bs, 0)
    )
    Ds = jnp.minimum(fs * lam / s, cfg.d_max)
    D = jnp.where(proj, W, Ds[0] + Ds[1] + cx.d_eq)
    D, diag_eps = regularize(cx, cfg, st, D, jnp.where(pol, cx.prox, cx.reg))
    M = cx.H + (cx.C.T * D[:m]) @ cx.C + jnp.diag(D[m:] + diag_eps)
    L = _lapack.cholesky(M)
    zk0 = jnp.where(mode == POLISH, st.zc, st.z)
    yk0 = jnp.where(mode == POLISH, st.yc, a * y) * (W > 0) * ~start
    n_solves = jnp.where(pol, POLISH_SOLVES, jnp.where(start, 1, 2))

    def solve_once(k, c):
        dsl, sigma_mu, zk, yk, _, _, _ = c
        ds, dlam = dsl[:2], dsl[2:]
        rc = fs * (s * lam + ds * dlam - sigma_mu)
        w = fs * (rc + lam * ms.r) / s
        vec_n = jnp.where(proj, diag_eps * zk - cx.g, -ms.r_d)
        vec_p = jnp.where(proj, yk - Wb, w[0] - w[1] + cx.d_eq * ms.r_e)
        x = _lapack.cho_solve(L, vec_n - cx.At(vec_p))
        Ax = cx.A(x)
        ds = fs * (sgn * Ax + ms.r)
        dlam = -fs * (rc + lam * ds) / s
        alpha = max_step(jnp.stack([s, lam]), jnp.stack([ds, dlam]))
        mu_aff = jnp.sum((s + alpha[0] * ds) * (lam + alpha[1] * dlam)) / cx.n_sides
        sigma = jnp.clip((mu_aff / jnp.maximum(mu, cfg.tiny)) ** 3, 0.0, 1.0)
        yk = (W > 0) * (yk + W * Ax - Wb)
        return jnp.concatenate([ds, dlam]), sigma * mu, x, yk, x, Ax, alpha

    zs = jnp.zeros((4,) + s.shape[1:], s.dtype)
    c0 = (zs, jnp.zeros((), s.dtype), zk0, yk0, zk0, cx.A(zk0) * 0.0, jnp.ones((2,), s.dtype))
    dsl, _, _, yc, x, Ax, alpha = lax.fori_loop(0, n_solves, solve_once, c0)
    return Direction(pol, proj, act, act_ipm, x, Ax, yc, dsl[:2], dsl[2:], alpha)


def check_candidate(cx: Context, cfg: Settings, st: State, ms: Measure, dr: Direction):
    """KKT test of the projection ``(x, yc)`` and the active-set correction for a retry."""
    n = cx.g.shape[0]
    sgn, feq, bounded, act, x, Ax, yc = cx.sgn, cx.feq, cx.bounded, dr.act, dr.x, dr.Ax, dr.yc
    HCc = cx.HC @ x
    Atyc = cx.At(yc)
    rdc = HCc[:n] + cx.g + Atyc
    wrong = jnp.where(act * (1.0 - feq) > 0, sgn * yc, -jnp.inf)  # y < 0 on an upper side
    c_max = jnp.max(
        jnp.stack(
            [
                jnp.max(jnp.where(bounded, sgn * (cx.bs - Ax), 0.0), axis=0),
                jnp.max(wrong, axis=0),
                jnp.abs(Ax),
                jnp.abs(yc),
            ]
        ),
        axis=1,
    )
    nc_max = jnp.max(jnp.abs(jnp.stack([rdc, HCc[:n], Atyc])), axis=1)
    pres_c, dres_c = jnp.maximum(c_max[0], 0.0), nc_max[0]
    tol = cfg.tol
    lim_p = tol * (1.0 + jnp.maximum(c_max[2], cx.b_norm))
    lim_d = tol * (1.0 + jnp.maximum(jnp.maximum(nc_max[1], nc_max[2]), cx.g_norm))
    # After full interior point convergence accept what is no worse (as before polishing).
    lim_d = jnp.where(ms.conv_full, jnp.maximum(lim_d, ms.res[1]), lim_d)
    y_slack = jnp.where(ms.conv_full, 10.0, 1.0) * tol * (1.0 + c_max[3])
    ok = (
        dr.pol
        & (pres_c <= lim_p)
        & (c_max[1] <= y_slack)
        & (dres_c <= lim_d)
        & jnp.isfinite(pres_c + dres_c)
    )
    # Add violated sides, drop clearly wrong-sign multipliers (a weakly active side's tiny
    # wrong-sign multiplier is kept: dropping it makes the corrections cycle).
    violated = bounded & (sgn * (cx.bs - Ax) > lim_p)
    keep = (act > 0) & ((sgn * yc <= y_slack) | (feq > 0))
    act_new = ((keep | violated) & ~violated[::-1]).astype(x.dtype)
    retry = ~ok & ~ms.conv_full & (st.polishes + 1 < MAX_POLISH) & jnp.any(act_new != act)
    return Candidate(ok, retry, act_new, jnp.stack([pres_c, dres_c]))


def advance(cx: Context, cfg: Settings, st: State, ms: Measure, dr: Direction, cd: Candidate):
    """The next state: an interior point step, the start point, or the polish's outcome;
    the current state with its status where the loop stops (or a step went non-finite)."""
    has, sgn, tiny = cx.has, cx.sgn, cfg.tiny
    s, lam, ye, yc_prev, z = st.s, st.lam, st.ye, st.yc, st.z
    pol, start, ok = dr.pol, st.mode == START, cd.ok
    x, Ax, yc = dr.x, dr.Ax, dr.yc
    a_p, a_d = 0.99 * dr.alpha[0], 0.99 * dr.alpha[1]
    ones = jnp.where(has, 1.0, 0.0)
    # Interior point step; start: the projection's z with slacks and multipliers >= 1.
    ipm = (jnp.maximum(s + a_p * dr.ds, tiny), jnp.maximum(lam + a_d * dr.dlam, tiny))
    ipm = (jnp.where(has, ipm[0], 1.0), jnp.where(has, ipm[1], 0.0))
    ye_ipm = ye + a_d * cx.d_eq * (Ax + ms.r_e)
    s_start = jnp.where(has, jnp.maximum(sgn * Ax - cx.bb, 1.0), 1.0)
    act_pol = jnp.where(ok, dr.act, jnp.where(ms.conv_full, dr.act_ipm, cd.act_new))
    it, npol = st.iterations, st.polishes
    loose = jnp.maximum(st.loose_tried, ms.conv_loose.astype(s.dtype))
    zero = 0.0 * ye
    unboost = 0.0 * st.boosted  # the fallback serves one redone iteration
    polish = State.pack(
        jnp.where(ok, x, z), st.dz, x, s, jnp.where(ok, 0.0 * lam, lam), jnp.where(ok, yc, ye),
        yc, act_pol, it, npol + 1, jnp.where(ok | ms.conv_full, SOLVED, RUNNING),
        jnp.where(cd.retry, POLISH, IPM), jnp.where(ok, cd.res, ms.res), loose, unboost,
    )  # fmt: skip
    begin = State.pack(
        x,
        st.dz,
        x,
        s_start,
        ones,
        zero,
        zero,
        dr.act_ipm,
        it,
        0,
        RUNNING,
        IPM,
        ms.res,
        loose,
        unboost,
    )
    step = State.pack(
        z + a_p * x, x, st.zc, ipm[0], ipm[1], ye_ipm, yc_prev, dr.act_ipm,
        it + 1, 0, RUNNING, IPM, ms.res, loose, unboost,
    )  # fmt: skip
    new = jax.tree.map(
        lambda a, b, c: jnp.where(pol, a, jnp.where(start, b, c)), polish, begin, step
    )
    # A non-finite step (a factorization broke down) is redone from the same state with the
    # fallback regularization (for that one iteration); a non-finite step with it keeps the
    # iterate and stops.
    broken = ~jnp.isfinite(jnp.sum(new.zv) + jnp.sum(new.rv))
    done = ms.status != RUNNING
    failed = ~done & broken & (st.boosted > 0)
    stopped = st.stopped(jnp.where(failed, NUMERICAL_ERROR, ms.status), ms.res)
    redo = st.with_boost()

    def pick(u, r, v):
        return jnp.where(done | failed, u, jnp.where(broken, r, v))

    return jax.tree.map(pick, stopped, redo, new)
