r"""The loop behind :func:`jaxmpc.solve_qp`: interior point steps and active-set polishing.

Notation (see :mod:`jaxmpc.solvers.qp`). Rows ``A = [C; I]`` (``p = m + n``), bounds
``lo, hi: (p,)``.
Every finite side of an inequality row gets a slack and a multiplier, stored as ``(2, p)``
arrays (row 0: the lower side ``s0 = A z - lo``, row 1: the upper side ``s1 = hi - A z``);
infinite sides are masked out by ``fs``. Equality rows carry a free multiplier ``ye`` with a
proximal weight ``d_eq``. The multiplier of a row is ``y = lam1 - lam0 + ye``.

One matrix form serves every step,

.. math::

    M(D, \epsilon) = H + C^\top \mathrm{diag}(D_C)\, C + \mathrm{diag}(D_{box}) + \epsilon I,

factored once per ``lax.while_loop`` iteration and used for 1-3 solves:

* interior point (Mehrotra predictor-corrector): ``D = lam0/s0 + lam1/s1 + d_eq``, tiny
  ``epsilon``; a predictor and a corrector solve;
* weighted projection ``min f(z) + sum_i W_i/2 ((A z)_i - b_i)^2 + prox/2 |z - z_k|^2`` with
  multiplier updates ``y <- y + W (A z - b)`` (proximal method of multipliers): with
  ``W = rho a`` on an active set ``a`` this is the *polish*, three solves; with unit weights
  towards the bounds it is the cold *start* (one solve).

A polish is tried when the interior point iterate meets a loose tolerance, when it meets
``tol``, and first thing from a warm start's active set; a rejected candidate corrects its
active set (add violated sides, drop wrong-sign multipliers) and retries up to
``_MAX_POLISH`` times in a row. A candidate is accepted only if it satisfies the KKT
conditions to ``tol`` (primal and dual residuals; multipliers of the right sign), which is
optimality to ``tol``, so the loop stops there. State and data are packed into a few arrays
and all norms of an iteration are stacked into a few reductions: XLA's compile time grows with
the number of kernels, and so does the CPU time of an iteration (~7 us per kernel launch).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array

SOLVED, MAX_ITER, PRIMAL_INFEASIBLE, DUAL_INFEASIBLE, NUMERICAL_ERROR = range(5)
RUNNING = -1
IPM, POLISH, START = 0, 1, 2  # modes of the next iteration
_MAX_POLISH = 3  # polish attempts in a row
_POLISH_SOLVES = 3


class Problem(NamedTuple):
    """Sanitized data shared by every iteration."""

    H: Array  # (n, n) symmetric
    g: Array  # (n,)
    C: Array  # (m, n)
    HC: Array  # (n + m, n) = [H; C]
    rows: Array  # (8, p): bb0, bb1, fs0, fs1, feq, beq, bs0, bs1 (see `setup`)
    flags: Array  # (2,) bool: non-finite data, trivially infeasible bounds


class State(NamedTuple):
    zv: Array  # (3, n): z, dz (last step), zc (polish start / last candidate)
    rv: Array  # (8, p): s0, s1, lam0, lam1, ye, yc, act0, act1
    iv: Array  # (4,) int32: interior point steps, polish attempts, status, mode
    fv: Array  # (3,): reported primal and dual residual, 1 if the loose polish was tried


def setup(qp) -> Problem:
    """Sanitize ``qp`` and precompute the row data.

    ``bb = [lo; -hi]`` on finite inequality sides (else 0), ``fs`` their masks, ``feq`` the
    equality rows with right-hand side ``beq``, ``bs = [lo; hi]`` on every bounded side
    (equalities included, else 0): the bounds a polish enforces.
    """
    H, g, C, l, u, lb, ub = qp
    lo = jnp.concatenate([l, lb])
    hi = jnp.concatenate([u, ub])
    HC = jnp.concatenate([H, C])
    # x * 0 is NaN exactly for non-finite x: one reduction per array finds bad data.
    checks = jnp.any(
        jnp.stack([jnp.isnan(lo) | jnp.isnan(hi), (lo == jnp.inf) | (hi == -jnp.inf) | (lo > hi)]),
        axis=1,
    )
    bad = jnp.isnan(jnp.sum(HC * 0.0) + jnp.sum(g * 0.0)) | checks[0]
    trivial = checks[1]
    # A bad sample iterates on harmless numbers; its status is fixed by the checks.
    H = jnp.where(bad, 0.0, 0.5 * (H + H.T))
    C = jnp.where(bad, 0.0, C)
    g = jnp.where(bad, 0.0, g)
    fin = jnp.stack([jnp.isfinite(lo), jnp.isfinite(hi)]) & ~bad
    is_eq = (lo == hi) & fin[0]
    has = fin & ~is_eq
    lohi = jnp.where(fin, jnp.stack([lo, hi]), 0.0)
    rows = jnp.concatenate(
        [
            jnp.where(has, lohi * jnp.asarray([[1.0], [-1.0]], lo.dtype), 0.0),
            has.astype(lo.dtype),
            jnp.stack([is_eq.astype(lo.dtype), jnp.where(is_eq, lo, 0.0)]),
            lohi,
        ]
    )
    return Problem(H, g, C, jnp.concatenate([H, C]), rows, jnp.stack([bad, trivial]))


def _max_step(v, dv):
    """Largest ``alpha <= 1`` with ``v + alpha dv >= 0``, per leading index of ``v``."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio, axis=tuple(range(1, v.ndim))))


def solve(pb: Problem, warm, max_iter: int, tol: float) -> State:
    """Run the loop; ``warm`` is ``None`` or ``(z0, y0)`` with ``y0: (p,)``."""
    H, g, C, HC, rows, flags = pb
    dtype = g.dtype
    n, m = g.shape[0], C.shape[0]
    p = n + m
    f64 = dtype == jnp.float64
    eps = float(jnp.finfo(dtype).eps)
    tol = max(float(tol), 100.0 * eps)
    tol_loose = max(tol, 1e-6 if f64 else 1e-3)
    eps_inf = max(tol, 1e-7) if f64 else 1e-4
    tiny = float(jnp.finfo(dtype).tiny) * 1e10
    d_max = 1.0 / eps**1.5 if f64 else 1.0 / eps
    sgn = jnp.asarray([[1.0], [-1.0]], dtype)
    # Scalars: max |H|, max |g|, max |bounds|, number of finite inequality sides.
    sc = jnp.concatenate(
        [
            jnp.max(jnp.abs(jnp.stack([H.max(0), H.min(0), g])), axis=1),
            jnp.max(jnp.abs(rows[6:8]), axis=(0, 1), keepdims=True)[0],
            jnp.sum(rows[2:4], axis=(0, 1), keepdims=True)[0],
        ]
    )

    def derive(rows, sc, flags):
        """Named views of the packed data. Called inside the loop body on values passed
        through an optimization barrier, so that XLA fuses these cheap expressions into
        their consumers instead of hoisting each into a kernel of its own."""
        fs, feq = rows[2:4], rows[4]
        scale_H = jnp.maximum(jnp.maximum(sc[0], sc[1]), 1.0)
        return dict(
            bb=rows[0:2],
            fs=fs,
            feq=feq,
            beq=rows[5],
            bs=rows[6:8],
            has=fs > 0,
            bounded=(fs > 0) | (feq > 0),  # sides a polish may activate
            scale_H=scale_H,
            g_norm=sc[2],
            b_norm=sc[3],
            n_sides=jnp.maximum(sc[4], 1.0),
            reg=(1e-10 if f64 else 1e-7) * scale_H,
            rho=(1e4 if f64 else 1e2) * scale_H,
            prox=(1e-9 if f64 else 1e-6) * scale_H,
            d_eq=feq * (1e8 if f64 else 1e4) * scale_H,
            bad=flags[0],
            trivial=flags[1],
        )

    def At(w):  # A' w, w: (p,) or (p, k)
        return C.T @ w[:m] + w[m:]

    def A(v):
        return jnp.concatenate([C @ v, v])

    # ---- initial state ----------------------------------------------------------------------
    dv = derive(rows, sc, flags)
    has, bb, bounded, feq, bad = dv["has"], dv["bb"], dv["bounded"], dv["feq"], dv["bad"]
    ones = jnp.where(has, 1.0, 0.0)
    if warm is None:
        z = jnp.zeros((n,), dtype)
        s, lam, yc, act = jnp.ones((2, p), dtype), ones, jnp.zeros((p,), dtype), 0.0 * ones
        mode = START
    else:
        z, yc = warm
        z = jnp.where(bad, 0.0, z)
        s = jnp.where(has, jnp.maximum(sgn * A(z) - bb, 1e-2), 1.0)
        lam = jnp.where(has, jnp.maximum(jnp.stack([-yc, yc]), 1e-2), 0.0)
        act = (bounded & jnp.stack([yc < 0, yc > 0])) | (feq > 0)
        act = act.astype(dtype)
        mode = POLISH
    zeros_n = jnp.zeros((n,), dtype)
    state = State(
        zv=jnp.stack([z, zeros_n, z]),
        rv=jnp.concatenate([s, lam, jnp.stack([0.0 * yc, yc]), act]),
        iv=jnp.asarray([0, 0, RUNNING, mode], jnp.int32),
        fv=jnp.zeros((3,), dtype),
    )

    def body(st: State) -> State:
        rows_b, sc_b, flags_b, st = lax.optimization_barrier((rows, sc, flags, st))
        dv = derive(rows_b, sc_b, flags_b)
        bb, fs, feq, beq, bs = dv["bb"], dv["fs"], dv["feq"], dv["beq"], dv["bs"]
        has, bounded, scale_H, g_norm, b_norm = (
            dv[k] for k in ("has", "bounded", "scale_H", "g_norm", "b_norm")
        )
        n_sides, reg, rho, prox, d_eq = (dv[k] for k in ("n_sides", "reg", "rho", "prox", "d_eq"))
        bad, trivial = dv["bad"], dv["trivial"]
        ones = jnp.where(has, 1.0, 0.0)
        z, dz, zc = st.zv
        s, lam, ye, yc, act_prev = st.rv[0:2], st.rv[2:4], st.rv[4], st.rv[5], st.rv[6:8]
        it, npol, _, mode = st.iv[0], st.iv[1], st.iv[2], st.iv[3]
        start = mode == START
        # ---- residuals and status of the interior point iterate ---------------------------
        y = lam[1] - lam[0] + ye
        HCz = HC @ st.zv[:2].T  # (n + m, 2): z, dz
        Hz, Hdz = HCz[:n, 0], HCz[:n, 1]
        Az = jnp.concatenate([HCz[n:, 0], z])
        Adz = jnp.concatenate([HCz[n:, 1], dz])
        Aty = At(y)
        r_d = Hz + g + Aty
        r = fs * (sgn * Az - s - bb)  # (2, p)
        r_e = feq * (Az - beq)
        viol = jnp.maximum(jnp.max(jnp.where(has, bb - sgn * Az, 0.0), axis=0), jnp.abs(r_e))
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
        pad = jnp.zeros((m,), dtype)
        sums = jnp.sum(
            jnp.stack(
                [
                    s[0] * lam[0] + s[1] * lam[1],
                    bs[1] * jnp.maximum(y, 0.0) + bs[0] * jnp.minimum(y, 0.0),
                    jnp.concatenate([z * Hz, pad]),
                    jnp.concatenate([g * z, pad]),
                    jnp.concatenate([g * dz, pad]),
                ]
            ),
            axis=1,
        )
        gap = sums[0]
        pres = jnp.max(p_max[:3]) / (1.0 + jnp.maximum(p_max[3], b_norm))
        dres = n_max[0] / (1.0 + jnp.maximum(jnp.maximum(n_max[1], n_max[2]), g_norm))
        gap_ref = jnp.maximum(1.0, jnp.abs(0.5 * sums[2] + sums[3]))
        small = jnp.maximum(pres, dres), gap / gap_ref
        conv_full = (small[0] <= tol) & (small[1] <= tol) & ~start
        conv_loose = (small[0] <= tol_loose) & (small[1] <= tol_loose) & ~start
        y_norm, d_norm = p_max[4], n_max[4]
        pinf = (y_norm > 0) & (n_max[2] <= eps_inf * y_norm) & (sums[1] < -eps_inf * y_norm)
        ray = (
            (d_norm > 0)
            & (n_max[3] <= eps_inf * scale_H * d_norm)
            & (sums[4] < -eps_inf * d_norm)
            & (p_max[6] <= eps_inf * d_norm)
            & (p_max[7] <= eps_inf * d_norm)
        )
        finite = jnp.isfinite(jnp.sum(n_max) + jnp.sum(p_max[:6]) + gap)
        status = jnp.where(pinf, PRIMAL_INFEASIBLE, RUNNING)
        status = jnp.where(~pinf & ray, DUAL_INFEASIBLE, status)
        status = jnp.where(it >= max_iter, MAX_ITER, status)
        status = jnp.where(conv_full | start, RUNNING, status)
        status = jnp.where(finite | start, status, NUMERICAL_ERROR)
        status = jnp.where(bad, NUMERICAL_ERROR, status)
        status = jnp.where(~bad & trivial, PRIMAL_INFEASIBLE, status)
        stop = status != RUNNING

        # ---- this iteration: interior point step, polish or start -------------------------
        pol = (mode == POLISH) | conv_full | (conv_loose & (st.fv[2] == 0))
        proj = pol | start  # a weighted projection instead of an interior point step
        act_ipm = (has & (lam > s) & (sgn * y < 0)) | (feq > 0)
        act_ipm = jnp.where(feq > 0, jnp.stack([y <= 0, y > 0]), act_ipm).astype(dtype)
        act = jnp.where(mode == POLISH, act_prev, act_ipm)
        # Projection weights W and targets b: polish rho on the active set; start 1 on every
        # finite side (towards the middle of two-sided rows) and d_eq on equalities.
        a = act[0] + act[1]
        w_start = fs[0] + fs[1] + d_eq
        W = jnp.where(start, w_start, rho * a)
        Wb = jnp.where(start, fs[0] * bb[0] - fs[1] * bb[1] + d_eq * beq, W * jnp.sum(act * bs, 0))
        Ds = jnp.minimum(fs * lam / s, d_max)
        D = jnp.where(proj, W, Ds[0] + Ds[1] + d_eq)
        diag_eps = jnp.where(pol, prox, reg)
        M = H + (C.T * D[:m]) @ C + jnp.diag(D[m:] + diag_eps)
        L = lax.linalg.cholesky(M, symmetrize_input=False)
        mu = gap / n_sides
        zk0 = jnp.where(mode == POLISH, zc, z)
        yk0 = jnp.where(mode == POLISH, yc, a * y) * (W > 0) * ~start
        n_solves = jnp.where(pol, _POLISH_SOLVES, jnp.where(start, 1, 2))

        def solve_once(k, c):
            dsl, sigma_mu, zk, yk, _, _, _ = c
            ds, dlam = dsl[:2], dsl[2:]
            rc = fs * (s * lam + ds * dlam - sigma_mu)
            w = fs * (rc + lam * r) / s
            vec_n = jnp.where(proj, diag_eps * zk - g, -r_d)
            vec_p = jnp.where(proj, yk - Wb, w[0] - w[1] + d_eq * r_e)
            x = jax.scipy.linalg.cho_solve((L, True), vec_n - At(vec_p))
            Ax = A(x)
            ds = fs * (sgn * Ax + r)
            dlam = -fs * (rc + lam * ds) / s
            alpha = _max_step(jnp.stack([s, lam]), jnp.stack([ds, dlam]))
            mu_aff = jnp.sum((s + alpha[0] * ds) * (lam + alpha[1] * dlam)) / n_sides
            sigma = jnp.clip((mu_aff / jnp.maximum(mu, tiny)) ** 3, 0.0, 1.0)
            yk = (W > 0) * (yk + W * Ax - Wb)
            return jnp.concatenate([ds, dlam]), sigma * mu, x, yk, x, Ax, alpha

        zs = jnp.zeros((4, p), dtype)
        c0 = (zs, jnp.zeros((), dtype), zk0, yk0, zk0, A(zk0) * 0.0, jnp.ones((2,), dtype))
        dsl, _, _, yc, x, Ax, alpha = lax.fori_loop(0, n_solves, solve_once, c0)
        ds, dlam = dsl[:2], dsl[2:]

        # ---- polish candidate (zc, yc) = (x, yc): KKT check --------------------------------
        HCc = HC @ x
        Atyc = At(yc)
        rdc = HCc[:n] + g + Atyc
        wrong = jnp.where(act * (1.0 - feq) > 0, sgn * yc, -jnp.inf)  # y < 0 on an upper side
        c_max = jnp.max(
            jnp.stack(
                [
                    jnp.max(jnp.where(bounded, sgn * (bs - Ax), 0.0), axis=0),
                    jnp.max(wrong, axis=0),
                    jnp.abs(Ax),
                    jnp.abs(yc),
                ]
            ),
            axis=1,
        )
        nc_max = jnp.max(jnp.abs(jnp.stack([rdc, HCc[:n], Atyc])), axis=1)
        pres_c, dres_c = jnp.maximum(c_max[0], 0.0), nc_max[0]
        lim_p = tol * (1.0 + jnp.maximum(c_max[2], b_norm))
        lim_d = tol * (1.0 + jnp.maximum(jnp.maximum(nc_max[1], nc_max[2]), g_norm))
        # After full interior point convergence accept what is no worse (as before polishing).
        lim_d = jnp.where(conv_full, jnp.maximum(lim_d, n_max[0]), lim_d)
        y_slack = jnp.where(conv_full, 10.0, 1.0) * tol * (1.0 + c_max[3])
        ok = (
            pol
            & (pres_c <= lim_p)
            & (c_max[1] <= y_slack)
            & (dres_c <= lim_d)
            & jnp.isfinite(pres_c + dres_c)
        )
        # Active set correction for a retry: add violated sides, drop wrong-sign multipliers.
        violated = bounded & (sgn * (bs - Ax) > lim_p)
        keep = (act > 0) & ((sgn * yc <= 0) | (feq > 0))
        act_new = ((keep | violated) & ~violated[::-1]).astype(dtype)
        retry = ~ok & ~conv_full & (npol + 1 < _MAX_POLISH) & jnp.any(act_new != act)

        # ---- next state ---------------------------------------------------------------------
        a_p, a_d = 0.99 * alpha[0], 0.99 * alpha[1]
        s_new = jnp.where(has, jnp.maximum(s + a_p * ds, tiny), 1.0)
        lam_new = jnp.where(has, jnp.maximum(lam + a_d * dlam, tiny), 0.0)
        ye_new = ye + a_d * d_eq * (Ax + r_e)
        # Start: the projection's z with slacks and multipliers at least 1.
        s_start = jnp.where(has, jnp.maximum(sgn * Ax - bb, 1.0), 1.0)
        ipm_rv = jnp.concatenate([s_new, lam_new, ye_new[None], st.rv[5:6], act_ipm])
        start_rv = jnp.concatenate([s_start, ones, 0.0 * st.rv[4:6], act_ipm])
        pol_rv = jnp.where(
            ok,
            jnp.concatenate([s, 0.0 * lam, yc[None], yc[None], act]),
            jnp.concatenate([s, lam, ye[None], yc[None], jnp.where(conv_full, act_ipm, act_new)]),
        )
        rv = jnp.where(pol, pol_rv, jnp.where(start, start_rv, ipm_rv))
        zv_ipm = jnp.stack([z + a_p * x, x, zc])
        zv_proj = jnp.stack([jnp.where(ok | start, x, z), dz, x])
        zv = jnp.where(proj, zv_proj, zv_ipm)
        new_mode = jnp.where(retry, POLISH, IPM)
        pol_status = jnp.where(ok | conv_full, SOLVED, RUNNING)
        iv = jnp.stack(
            [
                jnp.where(proj, it, it + 1),
                jnp.where(pol, npol + 1, 0),
                jnp.where(pol, pol_status, RUNNING),
                jnp.where(pol, new_mode, IPM),
            ]
        ).astype(jnp.int32)
        fv_res = jnp.where(ok, jnp.stack([pres_c, dres_c]), jnp.stack([p_max[5], n_max[0]]))
        fv = jnp.concatenate([fv_res, jnp.maximum(st.fv[2:], conv_loose.astype(dtype))])
        new = State(zv, rv, iv, fv)
        stopped = State(
            st.zv,
            st.rv,
            st.iv.at[2].set(status),
            jnp.concatenate([jnp.stack([p_max[5], n_max[0]]), st.fv[2:]]),
        )
        # A non-finite step keeps the previous iterate and stops.
        broken = ~jnp.isfinite(jnp.sum(zv) + jnp.sum(rv))
        stopped = stopped._replace(
            iv=jnp.where(broken, st.iv.at[2].set(NUMERICAL_ERROR), stopped.iv)
        )
        return jax.tree.map(lambda u, v: jnp.where(stop | broken, u, v), stopped, new)

    return lax.while_loop(lambda st: st.iv[2] == RUNNING, body, state)
