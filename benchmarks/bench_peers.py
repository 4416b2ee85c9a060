"""Peers of the benchmark, each optional (a missing package is skipped with a note).

* OCP 2 (the condensed QP `min 1/2 z'Hz + g'z, l <= Cz <= u, lb <= z <= ub`, exported from
  jaxmpc as numpy): DAQP (one `daqp.Model` workspace, data updated per solve, its working set
  kept), OSQP (one solver, data updated per solve, primal and dual warm start shifted by the
  `m` stages between solves, polished), Clarabel (an interior point method: no warm start, a
  solver per problem). `sequence_solvers` returns each as a callable over a list of QPs.
* Single cold solves of the same QPs: `benchmarks/qp.py`'s `benchmark_solvers`.
* OCP 1: CasADi + IPOPT from `benchmarks/peers/casadi_mpc.py`.
* The reference: Clarabel at tolerance 1e-13.
"""

from __future__ import annotations

import contextlib
import importlib.metadata as md
import importlib.util
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
PEER_PACKAGES = ("clarabel", "osqp", "daqp", "proxsuite", "casadi", "scipy")


def versions() -> dict:
    out = {}
    for name in ("jax", "jaxlib", "numpy", *PEER_PACKAGES):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def available(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def load_qp_benchmark():
    """`benchmarks/qp.py` as a module (None, with the reason, if its imports fail)."""
    try:
        spec = importlib.util.spec_from_file_location(
            "jaxmpc_bench_qp", os.path.join(HERE, "qp.py")
        )
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module, None
    except Exception as e:  # clarabel/scipy missing on a GPU box, for instance
        return None, f"benchmarks/qp.py not importable: {e!r}"


def load_casadi_peer():
    """`CasadiMPC` from `benchmarks/peers/casadi_mpc.py` (None, with the reason)."""
    if not available("casadi"):
        return None, "casadi not installed"
    if HERE not in sys.path:
        sys.path.insert(0, HERE)
    try:
        from peers.casadi_mpc import CasadiMPC

        return CasadiMPC, None
    except Exception as e:
        return None, f"benchmarks/peers/casadi_mpc.py not importable: {e!r}"


def clarabel_reference(qp: dict, tol: float = 1e-13) -> np.ndarray:
    """The solution by Clarabel at `tol` (rows `[C; I]`, each finite side a cone row)."""
    z, status = _clarabel(qp, tol)
    if status != "Solved":
        raise RuntimeError(f"Clarabel reference: status {status}")
    return z


def _clarabel(qp, tol):
    import clarabel
    import scipy.sparse as sp

    H, g, C, l, u, lb, ub = (qp[k] for k in ("H", "g", "C", "l", "u", "lb", "ub"))
    n = g.shape[0]
    A = np.vstack([C, np.eye(n)])
    lo, hi = np.concatenate([l, lb]), np.concatenate([u, ub])
    rh, rl = np.isfinite(hi), np.isfinite(lo)
    Ab = sp.csc_matrix(np.vstack([A[rh], -A[rl]]))
    b = np.concatenate([hi[rh], -lo[rl]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = s.tol_ktratio = tol
    s.max_iter = 500
    cones = [clarabel.NonnegativeConeT(b.shape[0])]
    r = clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), g, Ab, b, cones, s).solve()
    return np.array(r.x), str(r.status)


def _shift(v, block, steps):
    """Drop the first `steps` blocks of `block` entries of `v` (repeat the last)."""
    v = v.reshape(-1, block)
    index = np.minimum(np.arange(v.shape[0]) + steps, v.shape[0] - 1)
    return v[index].ravel()


def daqp_sequence(qps, nu, m):
    """Solve `qps` in order with one DAQP workspace; returns `(zs, times_s)`."""
    import daqp

    model, zs, times = daqp.Model(), [], []
    for i, qp in enumerate(qps):
        H, g, C = (np.array(qp[k], np.float64, order="C") for k in ("H", "g", "C"))  # writable
        bu = np.concatenate([qp["ub"], qp["u"]]).astype(np.float64)
        bl = np.concatenate([qp["lb"], qp["l"]]).astype(np.float64)
        start = time.perf_counter()
        if i == 0:
            model.setup(H, g, C, bu, bl, np.zeros(bu.shape[0], np.int32))
        else:
            model.update(H=H, f=g, A=C, bupper=bu, blower=bl)
        x, _, flag, _ = model.solve()
        times.append(time.perf_counter() - start)
        if flag < 0:
            raise RuntimeError(f"DAQP exit flag {flag} at QP {i}")
        zs.append(np.asarray(x))
    return zs, times


def osqp_sequence(qps, nu, m, eps=1e-7):
    """Solve `qps` in order with one OSQP solver (data updates, shifted warm start)."""
    with _quiet_stdout():  # OSQP's C code prints "Polishing not needed" despite verbose=False
        return _osqp_sequence(qps, nu, m, eps)


@contextlib.contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def _osqp_sequence(qps, nu, m, eps):
    import osqp
    import scipy.sparse as sp

    n = qps[0]["g"].shape[0]
    # One sparsity pattern for all QPs (explicit zeros kept): the union of their nonzeros.
    P_mask = np.triu(np.any([np.abs(q["H"]) > 0 for q in qps], axis=0))
    A_all = [np.vstack([q["C"], np.eye(n)]) for q in qps]
    A_mask = np.any([np.abs(a) > 0 for a in A_all], axis=0)

    def csc(M, mask):
        rows, cols = np.nonzero(mask.T)  # column-major order, as CSC stores it
        return sp.csc_matrix((M[cols, rows], (cols, rows)), shape=M.shape)

    solver, zs, times, prev = osqp.OSQP(), [], [], None
    for i, (qp, A) in enumerate(zip(qps, A_all, strict=True)):
        P, Am = csc(np.triu(qp["H"]), P_mask), csc(A, A_mask)
        lo, hi = np.concatenate([qp["l"], qp["lb"]]), np.concatenate([qp["u"], qp["ub"]])
        start = time.perf_counter()
        if i == 0:
            solver.setup(
                P,
                qp["g"],
                Am,
                lo,
                hi,
                eps_abs=eps,
                eps_rel=eps,
                polishing=True,
                verbose=False,
                max_iter=100_000,
            )
        else:
            solver.update(q=qp["g"], l=lo, u=hi, Px=P.data, Ax=Am.data)
            x0 = _shift(prev.x, nu, m)
            y_rows, y_box = prev.y[: qp["C"].shape[0]], prev.y[qp["C"].shape[0] :]
            nrow = qp["C"].shape[0] // (n // nu)
            solver.warm_start(
                x=x0, y=np.concatenate([_shift(y_rows, nrow, m), _shift(y_box, nu, m)])
            )
        prev = solver.solve()
        times.append(time.perf_counter() - start)
        if prev.info.status_val not in (1, 2):  # solved, solved inaccurate
            raise RuntimeError(f"OSQP status {prev.info.status} at QP {i}")
        zs.append(np.asarray(prev.x).copy())
    return zs, times


def clarabel_sequence(qps, nu, m, tol=1e-12):
    """Clarabel on each QP (no warm start in an interior point method). Its tolerances bound
    the duality gap: `max |du| ~ sqrt(gap / lambda_min(H))`, and `lambda_min ~ 2 R = 0.02`
    here, so `max |du| <= 1e-5` needs a tolerance near 1e-12 (at 1e-9: ~1e-4)."""
    zs, times = [], []
    for i, qp in enumerate(qps):
        start = time.perf_counter()
        z, status = _clarabel(qp, tol)
        times.append(time.perf_counter() - start)
        if status not in ("Solved", "AlmostSolved"):
            raise RuntimeError(f"Clarabel status {status} at QP {i}")
        zs.append(z)
    return zs, times


def sequence_solvers() -> tuple[dict, list[str]]:
    """`{name: fn(qps, nu, m) -> (zs, times_s)}` of the installed QP peers, and notes."""
    solvers, notes = {}, []
    if available("daqp"):
        solvers["daqp"] = daqp_sequence
    else:
        notes.append("daqp not installed: skipped")
    if available("osqp") and available("scipy"):
        solvers["osqp"] = osqp_sequence
    else:
        notes.append("osqp/scipy not installed: skipped")
    if available("clarabel") and available("scipy"):
        solvers["clarabel"] = clarabel_sequence
    else:
        notes.append("clarabel/scipy not installed: skipped (and no Clarabel reference)")
    return solvers, notes
