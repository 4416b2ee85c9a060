"""Benchmark jaxmpc.solvers.qp.solve_qp against OSQP, Clarabel, DAQP and ProxQP on the same QPs.

Run from the repo root: ``python benchmarks/qp.py --quick``.  Writes
benchmarks/results/qp.json and qp.md.  ``benchmark_solvers(qps, repeats)`` takes any list of
``QP`` (float64 numpy/jax arrays) so other instance families can be passed in.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)  # benchmark script only: the peers are float64

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from test_qp import KEYS, clarabel_solve, ocp_qps  # noqa: E402

from jaxmpc.solvers.qp import QP, solve_qp  # noqa: E402

AGREE_TOL = 1e-5


def _stats(ts):
    ts = np.asarray(ts) * 1e3
    return dict(median_ms=float(np.median(ts)), min_ms=float(ts.min()), max_ms=float(ts.max()))


def _peers():
    peers = {}
    try:
        import clarabel  # noqa: F401

        peers["clarabel"] = lambda a: clarabel_solve(*a, tol=1e-8)
    except ImportError:
        pass
    try:
        import osqp
        import scipy.sparse as sp

        def osqp_dense(a, eps):
            H, g, C, l, u, lb, ub = a
            A = sp.csc_matrix(np.vstack([C, np.eye(len(g))]))
            s = osqp.OSQP()
            s.setup(
                sp.csc_matrix(np.triu(H)),
                g,
                A,
                np.concatenate([l, lb]),
                np.concatenate([u, ub]),
                eps_abs=eps,
                eps_rel=eps,
                verbose=False,
                polishing=True,
                max_iter=100000,
            )
            return np.asarray(s.solve().x)

        peers["osqp_condensed_eps1e-5"] = lambda a: osqp_dense(a, 1e-5)
        peers["osqp_condensed_eps1e-9"] = lambda a: osqp_dense(a, 1e-9)
    except ImportError:
        pass
    try:
        import daqp

        def daqp_args(a):
            H, g, C, l, u, lb, ub = a
            bu = np.concatenate([ub, u]).astype(float)  # box rows first (simple bounds)
            bl = np.concatenate([lb, l]).astype(float)
            sense = np.zeros(len(bu), dtype=np.int32)
            return np.ascontiguousarray(H), g, np.ascontiguousarray(C), bu, bl, sense

        def daqp_solve(a):
            x, *_ = daqp.solve(*daqp_args(a))
            return np.asarray(x)

        peers["daqp"] = daqp_solve
        if hasattr(daqp, "Model"):
            # Workspace set up once per case (as an MPC loop would); each timed call updates
            # the data in place (`Model.update`) and solves, so setup is not timed.
            models = {}

            def daqp_ws(a):
                key = id(a[0])
                args = daqp_args(a)
                if key not in models:
                    models[key] = daqp.Model()
                    models[key].setup(*args)
                else:
                    models[key].update(
                        H=args[0], f=args[1], A=args[2], bupper=args[3], blower=args[4]
                    )
                x, *_ = models[key].solve()
                return np.asarray(x)

            peers["daqp_workspace"] = daqp_ws
    except ImportError:
        pass
    # OSQP in sparse (uncondensed) form needs the OCP's dynamics and stage structure, which
    # the condensed QP (H, g, C, l, u, lb, ub) no longer holds: it is not derived here.
    try:
        import proxsuite

        def prox(a):
            H, g, C, l, u, lb, ub = a
            n, m = len(g), len(l)
            qp = proxsuite.proxqp.dense.QP(n, 0, m, box_constraints=True)
            qp.settings.eps_abs = 1e-9
            qp.settings.eps_rel = 0.0
            # The default infeasibility tolerances (1e-4) declare 2 of 3 of these feasible
            # QPs primal infeasible (and return x ~ 0, off by the box pi/16): tighten them.
            qp.settings.eps_primal_inf = qp.settings.eps_dual_inf = 1e-12
            qp.init(H, g, None, None, C, l, u, l_box=lb, u_box=ub)
            qp.solve()
            if qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
                raise RuntimeError(f"proxqp: {qp.results.info.status}")
            return np.asarray(qp.results.x)

        peers["proxqp_dense"] = prox
    except ImportError:
        pass
    return peers


def benchmark_solvers(qps: list[QP], repeats: int) -> list[dict]:
    rows = []
    jsolve = jax.jit(solve_qp)
    for ci, qp in enumerate(qps):
        a = [np.asarray(getattr(qp, k), np.float64) for k in KEYS]
        case = f"qp_{ci}_n{a[0].shape[0]}_m{a[2].shape[0]}"
        zref = clarabel_solve(*a, tol=1e-13)
        jq = QP(*map(jnp.asarray, a))
        t0 = time.perf_counter()
        jax.block_until_ready(jsolve(jq))
        compile_s = time.perf_counter() - t0
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            sol = jax.block_until_ready(jsolve(jq))
            ts.append(time.perf_counter() - t)
        err = float(np.max(np.abs(np.asarray(sol.z) - zref)))
        rows.append(
            dict(
                solver="jaxmpc",
                case=case,
                err=err,
                compile_s=compile_s,
                iterations=int(sol.iterations),
                **_stats(ts),
            )
        )
        for name, fn in _peers().items():
            try:
                z = fn(a)
                ts = []
                for _ in range(repeats):
                    t = time.perf_counter()
                    fn(a)
                    ts.append(time.perf_counter() - t)
                rows.append(
                    dict(solver=name, case=case, err=float(np.max(np.abs(z - zref))), **_stats(ts))
                )
            except Exception as e:  # a failing peer is reported, not fatal
                rows.append(dict(solver=name, case=case, note=f"failed: {e!r}"))
    for r in rows:
        best = min(
            (
                q["median_ms"]
                for q in rows
                if q["case"] == r["case"]
                and q["solver"] != "jaxmpc"
                and "median_ms" in q
                and q.get("err", 1) <= AGREE_TOL
            ),
            default=float("nan"),
        )
        if "median_ms" in r:
            r["ratio_to_best_peer"] = r["median_ms"] / best
    return rows


def benchmark_batched(batch: int, repeats: int = 5, seed: int = 12) -> dict:
    """Throughput of ``jax.vmap(solve_qp)`` on ``batch`` float32 OCP-shape QPs (GPU case).

    Accuracy is the max over the batch of ``|z32 - z64|_inf / max(1, |z64|_inf)`` against the
    float64 solve of the same QPs.  Memory per QP is a few ``n x n`` arrays (H, C, the
    normal matrix and its factor); nothing of size ``n x n x m`` is formed.
    """
    d = ocp_qps(batch, seed=seed)
    q32 = QP(*(jnp.asarray(d[k], jnp.float32) for k in KEYS))
    f = jax.jit(jax.vmap(solve_qp))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(f(q32))
    compile_s = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        sol = jax.block_until_ready(f(q32))
        ts.append(time.perf_counter() - t)
    n_ref = min(batch, 1024)
    ref = f(QP(*(jnp.asarray(d[k][:n_ref], jnp.float64) for k in KEYS)))
    z32, z64 = np.asarray(sol.z[:n_ref], np.float64), np.asarray(ref.z)
    ok = (np.asarray(sol.status[:n_ref]) == 0) & (np.asarray(ref.status) == 0)
    rel = np.max(np.abs(z32 - z64), axis=1) / np.maximum(1.0, np.max(np.abs(z64), axis=1))
    rel = rel[ok]
    return dict(
        solver="jaxmpc_vmap_f32",
        case=f"ocp_batch{batch}_n{q32.g.shape[1]}_m{q32.C.shape[1]}",
        device=str(jax.devices()[0]),
        compile_s=compile_s,
        qps_per_s=batch / float(np.median(ts)),
        solved=float(np.mean(np.asarray(sol.status) == 0)),
        status_counts=np.bincount(np.asarray(sol.status), minlength=5).tolist(),
        max_iterations=int(np.max(np.asarray(sol.iterations))),
        rel_err_max=float(rel.max()),
        rel_err_median=float(np.median(rel)),
        **_stats(ts),
    )


def machine_info():
    vers = {}
    for p in ["jax", "jaxlib", "numpy", "clarabel", "osqp", "daqp", "proxsuite", "scipy"]:
        try:
            vers[p] = md.version(p)
        except md.PackageNotFoundError:
            vers[p] = None
    return dict(
        platform=platform.platform(),
        cpu_count=os.cpu_count(),
        python=sys.version.split()[0],
        device=str(jax.devices()[0]),
        versions=vers,
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--batch", type=int, default=0, help="also time vmap over this many f32 QPs")
    args = ap.parse_args()
    n_cases, repeats = (3, 30) if args.quick else (10, 200)
    d = ocp_qps(n_cases, seed=11)
    qps = [QP(*(d[k][b] for k in KEYS)) for b in range(n_cases)]
    rows = benchmark_solvers(qps, repeats)
    if args.batch:
        rows.append(benchmark_batched(args.batch))
    for r in rows:
        print(json.dumps(r))
    info = machine_info()
    out = os.path.join(os.path.dirname(__file__), "results")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "qp.json"), "w") as f:
        json.dump(dict(machine=info, rows=rows), f, indent=1)
    with open(os.path.join(out, "qp.md"), "w") as f:
        f.write(f"# QP benchmark\n\n`{json.dumps(info)}`\n\n")
        f.write("| solver | case | median ms | min | max | err vs Clarabel 1e-13 | ratio |\n")
        f.write("|---|---|---|---|---|---|---|\n")
        for r in rows:
            f.write(
                f"| {r['solver']} | {r['case']} | {r.get('median_ms', float('nan')):.3f} | "
                f"{r.get('min_ms', float('nan')):.3f} | {r.get('max_ms', float('nan')):.3f} | "
                f"{r.get('err', float('nan')):.1e} | "
                f"{r.get('ratio_to_best_peer', float('nan')):.2f} |\n"
            )


if __name__ == "__main__":
    main()
