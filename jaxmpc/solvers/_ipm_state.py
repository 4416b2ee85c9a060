"""Data, settings and loop state of the interior point method (see :mod:`._ipm`).

Notation: ``n`` variables, ``m`` rows of ``C``, ``p = m + n`` rows of ``A = [C; I]``. Arrays of
shape ``(2, p)`` hold the lower side (row 0) and the upper side (row 1) of every row.
Everything here is a named view: the loop state and the row data are packed into a few arrays
(fewer loop-carried buffers and kernels, ~7 us each on a CPU), and read only through the named
properties below, never by position outside this module.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .settings import dtype_settings, floor_tol
from .status import QPStatus

Array = jax.Array

SOLVED, MAX_ITER = int(QPStatus.SOLVED), int(QPStatus.MAX_ITER)
PRIMAL_INFEASIBLE, DUAL_INFEASIBLE = int(QPStatus.PRIMAL_INFEASIBLE), int(QPStatus.DUAL_INFEASIBLE)
NUMERICAL_ERROR = int(QPStatus.NUMERICAL_ERROR)
IPM, POLISH, START = 0, 1, 2  # modes of the next iteration


class Problem(NamedTuple):
    """Sanitized data shared by every iteration (``setup``)."""

    H: Array  # (n, n) symmetric
    g: Array  # (n,)
    C: Array  # (m, n)
    HC: Array  # (n + m, n) = [H; C]
    rows: Array  # (8, p): bb0, bb1, fs0, fs1, feq, beq, bs0, bs1 (see `Context`)
    flags: Array  # (2,) bool: non-finite data, trivially infeasible bounds


class Settings(NamedTuple):
    """Static numbers of one solve (Python floats, fixed by the dtype and ``tol``; drawn from
    the one block, :mod:`.settings`)."""

    max_iter: int
    tol: float  # relative KKT tolerance, >= 100 eps
    tol_loose: float  # the first polish is tried here
    eps_inf: float  # infeasibility certificate tolerance
    tiny: float  # floor of slacks and multipliers
    d_max: float  # cap of lam / s
    delta_dyn: float  # dynamic regularization (relative to the largest pivot)
    d_fallback: float  # cap of D (times scale_H) where the factorization needs the fallback
    f64: bool

    @staticmethod
    def make(dtype, max_iter: int, tol: float) -> Settings:
        cfg = dtype_settings(dtype)
        tol = floor_tol(tol, dtype)
        return Settings(
            max_iter=max_iter,
            tol=tol,
            tol_loose=max(tol, cfg.ipm_tol_loose),
            eps_inf=max(tol, cfg.eps_inf),
            tiny=float(jnp.finfo(dtype).tiny) * 1e10,
            d_max=cfg.ipm_d_max,
            delta_dyn=cfg.ipm_delta_dyn,
            d_fallback=cfg.ipm_d_fallback,
            f64=jnp.dtype(dtype) == jnp.float64,
        )


class Context(NamedTuple):
    """Named views of the data, rebuilt inside the loop body (cheap, fused by XLA).

    Shapes: ``(2, p)`` for per-side fields, ``(p,)`` per row, scalars otherwise.
    """

    H: Array  # (n, n)
    g: Array  # (n,)
    C: Array  # (m, n)
    HC: Array  # (n + m, n)
    bb: Array  # (2, p) [lo; -hi] on finite inequality sides, else 0
    fs: Array  # (2, p) 1.0 on finite inequality sides
    feq: Array  # (p,) 1.0 on equality rows
    beq: Array  # (p,) right-hand side of equality rows
    bs: Array  # (2, p) [lo; hi] on every bounded side (equalities included), else 0
    has: Array  # (2, p) bool, fs > 0
    bounded: Array  # (2, p) bool: sides a polish may activate
    scale_H: Array  # max(|H|_max, 1)
    g_norm: Array  # |g|_inf
    b_norm: Array  # max |bound|
    n_sides: Array  # number of finite inequality sides (>= 1)
    a_col2: Array  # 1 + max_j sum_i C_ij^2
    reg: Array  # static regularization of the interior point matrix
    rho: Array  # polish penalty
    prox: Array  # polish proximal weight
    d_eq: Array  # (p,) proximal weight of equality rows
    bad: Array  # bool: non-finite data
    trivial: Array  # bool: lo > hi or an infinite bound on the wrong side
    sgn: Array  # (2, 1): +1 lower side, -1 upper side

    def A(self, v):
        """``A v = [C v; v]``: (p,)."""
        return jnp.concatenate([self.C @ v, v])

    def At(self, w):
        """``A' w``, ``w: (p,)``: (n,)."""
        m = self.C.shape[0]
        return self.C.T @ w[:m] + w[m:]


def scalars(pb: Problem) -> Array:
    """(6,): max |H| (as max and -min), max |g|, max |bounds|, number of finite sides, and
    ``1 + max_j sum_i C_ij^2`` (bounds ``max diag M / max D``)."""
    H, g, rows = pb.H, pb.g, pb.rows
    return jnp.concatenate(
        [
            jnp.max(jnp.abs(jnp.stack([H.max(0), H.min(0), g])), axis=1),
            jnp.max(jnp.abs(rows[6:8]), axis=(0, 1), keepdims=True)[0],
            jnp.sum(rows[2:4], axis=(0, 1), keepdims=True)[0],
            1.0 + jnp.max(jnp.sum(pb.C * pb.C, axis=0), initial=0.0, keepdims=True),
        ]
    )


def context(pb: Problem, sc: Array) -> Context:
    """Named views of ``pb`` and its ``scalars``."""
    rows, flags = pb.rows, pb.flags
    fs, feq = rows[2:4], rows[4]
    cfg = dtype_settings(pb.g.dtype)
    scale_H = jnp.maximum(jnp.maximum(sc[0], sc[1]), 1.0)
    return Context(
        H=pb.H,
        g=pb.g,
        C=pb.C,
        HC=pb.HC,
        bb=rows[0:2],
        fs=fs,
        feq=feq,
        beq=rows[5],
        bs=rows[6:8],
        has=fs > 0,
        bounded=(fs > 0) | (feq > 0),
        scale_H=scale_H,
        g_norm=sc[2],
        b_norm=sc[3],
        n_sides=jnp.maximum(sc[4], 1.0),
        a_col2=sc[5],
        reg=cfg.ipm_reg * scale_H,
        rho=cfg.ipm_rho * scale_H,
        prox=cfg.ipm_prox * scale_H,
        d_eq=feq * cfg.ipm_d_eq * scale_H,
        bad=flags[0],
        trivial=flags[1],
        sgn=jnp.asarray([[1.0], [-1.0]], pb.g.dtype),
    )


class State(NamedTuple):
    """Loop state, packed into four arrays; read it through the properties.

    ``zv: (3, n)``, ``rv: (8, p)``, ``iv: (4,) int32``, ``fv: (4,)``.
    """

    zv: Array
    rv: Array
    iv: Array
    fv: Array

    @staticmethod
    def pack(z, dz, zc, s, lam, ye, yc, act, it, npol, status, mode, res, loose, boost) -> State:
        """From named parts: ``z, dz, zc: (n,)``; ``s, lam, act: (2, p)``; ``ye, yc: (p,)``;
        ``it, npol, status, mode``: int scalars; ``res: (2,)``; ``loose, boost``: scalars."""
        return State(
            zv=jnp.stack([z, dz, zc]),
            rv=jnp.concatenate([s, lam, jnp.stack([ye, yc]), act]),
            iv=jnp.stack([it, npol, status, mode]).astype(jnp.int32),
            fv=jnp.concatenate([res, jnp.reshape(loose, (1,)), jnp.reshape(boost, (1,))]),
        )

    z = property(lambda self: self.zv[0], doc="(n,) iterate")
    dz = property(lambda self: self.zv[1], doc="(n,) last interior point direction")
    z_dz = property(lambda self: self.zv[:2], doc="(2, n) z and dz stacked")
    zc = property(lambda self: self.zv[2], doc="(n,) polish start / last candidate")
    s = property(lambda self: self.rv[0:2], doc="(2, p) slacks")
    lam = property(lambda self: self.rv[2:4], doc="(2, p) inequality multipliers")
    ye = property(lambda self: self.rv[4], doc="(p,) equality multipliers")
    yc = property(lambda self: self.rv[5], doc="(p,) candidate multipliers")
    act = property(lambda self: self.rv[6:8], doc="(2, p) active set (1.0 / 0.0)")
    iterations = property(lambda self: self.iv[0], doc="interior point steps taken")
    polishes = property(lambda self: self.iv[1], doc="polish attempts in a row")
    status = property(lambda self: self.iv[2], doc="RUNNING or a status code")
    mode = property(lambda self: self.iv[3], doc="IPM, POLISH or START")
    residuals = property(lambda self: self.fv[0:2], doc="(2,) primal, dual residual")
    loose_tried = property(lambda self: self.fv[2], doc="1.0 once the loose polish ran")
    boosted = property(lambda self: self.fv[3], doc="1.0 once a factorization needed the fallback")

    def with_boost(self) -> State:
        """This state with the fallback regularization switched on (to redo the iteration)."""
        return self._replace(fv=self.fv.at[3].set(1.0))

    def stopped(self, status, res) -> State:
        """This state with ``status`` set and the residuals ``res: (2,)`` reported."""
        return self._replace(iv=self.iv.at[2].set(status), fv=jnp.concatenate([res, self.fv[2:]]))

    @property
    def y(self):
        """(p,) row multipliers ``lam_hi - lam_lo + ye``."""
        return self.rv[3] - self.rv[2] + self.rv[4]


def setup(qp) -> Problem:
    """Sanitize ``qp`` and precompute the row data (fields: see `Context`)."""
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
