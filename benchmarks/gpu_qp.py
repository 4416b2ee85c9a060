"""Batched OCP-2 throughput of the QP methods (issue 14): solves/s, solved fraction, max |du|.

    python benchmarks/gpu_qp.py --batches 1024 16384 65536 --out DIR          # on a GPU
    python benchmarks/gpu_qp.py --batches 8 64 --ref-batch 64 --out /tmp/x    # CPU smoke test

One OCP 2 = linearize along the zero-input guess + condense + QP, from a random feasible state
of the paper's arm (`bench_instances.random_states`), vmapped and jitted. Cases: the library
path (`MPCSpec.qp_method`) with "admm" and "ipm", and ADMM option variants (`--variants`).
Accuracy: max |du| of every case against a float64 interior point reference on the first
`--ref-batch` states, and (float32) against float64 ADMM on the whole batch. All float32
products run at `jax_default_matmul_precision = "highest"` (no TF32) unless `--tf32`.

Peers on the same machine (`--peers`, `benchmarks/peers/batch_qp.py`), on the first
`--peer-batch` states: "daqp", DAQP in a process pool over every CPU core (float64, the
condensed QPs built on the device first and not timed: its time is the solves alone), and
"qpax", qpax's interior point method vmapped on the device (float32 and float64, timed like
ours: linearize + condense + QP; `--qpax-iters` interior point iterations, 15 by default: on
32 random states of this CPU every answer passed the acceptance test from 10 (float32) and 12
(float64) on, while qpax's own test at 1e-4 / 1e-9 rarely stops it earlier). Every peer
answer is judged by the one acceptance test (`jaxmpc.solvers.accept` at the spec's tolerance),
beside the peer's own flag; each row's `vs_daqp` is its solves/s over the DAQP pool's.
Writes DIR/gpu_qp-<platform>.json and .md; prints one JSON row per case.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[1024, 16384, 65536])
    p.add_argument("--ref-batch", type=int, default=4096)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--admm-iters", type=int, default=400)
    p.add_argument("--variants", nargs="*", default=["block", "check20", "retries2", "mixed"])
    p.add_argument("--ipm-f32", action="store_true", help="also time the IPM in float32")
    p.add_argument("--ipm-batch", type=int, default=None, help="IPM rows on this many states")
    p.add_argument("--tf32", action="store_true", help="leave JAX's default matmul precision")
    p.add_argument("--peers", nargs="*", default=["daqp", "qpax"], choices=["daqp", "qpax"])
    p.add_argument("--peer-batch", type=int, default=16384, help="peers on this many states")
    p.add_argument("--daqp-workers", type=int, default=None, help="default: every core")
    p.add_argument("--qpax-iters", type=int, default=15, help="see the docstring")
    p.add_argument(
        "--two-pass",
        type=int,
        default=None,
        metavar="K",
        help="also ADMM float32 in two passes: K iterations for the whole batch, then the full "
        "limit for the members left at MAX_ITER only (gathered on the host)",
    )
    p.add_argument("--only-variants", action="store_true", help="skip the fixed cases")
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    return p.parse_args(argv)


VARIANTS = {
    "default": {},
    "block": {"inverse": "block"},
    "check25": {"check_every": 25},
    "fixed_rho": {"adaptive_rho": False},
    "block_check25": {"inverse": "block", "check_every": 25},
    "check20": {"check_every": 20},
    "retries2": {"polish_retries": 2},
    # float64 data (linearize + condense in float64), ADMM and polish in float32, then a
    # float64 refinement of the active-set solution (ADMMOptions.compute_dtype).
    "mixed": {"compute_dtype": "float32"},
    # The iterations alone (no polish, no rho update, a check every 50): their cost, not a
    # solver (its answers rarely pass the acceptance test).
    "iterations_only": {"polish": False, "adaptive_rho": False, "check_every": 50},
}


def ocp2_qp(spec, params, x0):
    """The condensed OCP-2 QP of one state (zero-input guess, no tightening, `t = 0`)."""
    import bench_instances as bi

    from jaxmpc.mpc import build_ocp
    from jaxmpc.ocp import condense

    N = spec.horizon
    guess = bi.zero_guess(spec, params, x0)
    zx = jnp.zeros((N, spec.nx), x0.dtype)
    zu = jnp.zeros((N, spec.nu), x0.dtype)
    ocp, _ = build_ocp(spec, params, x0, guess, 0, zx, zu)
    return condense(ocp, spec.state_rows)


def pipeline(spec, method, max_iter, options=None):
    """`(params, x0s: (B, 5)) -> (z, status, iterations)` jitted over the batch."""
    from jaxmpc.solvers import ADMMOptions, solve_qp

    def one(params, x0):
        qp = ocp2_qp(spec, params, x0)
        opts = None if options is None else ADMMOptions(**options)
        method_ = method if options is None else "admm"
        sol = solve_qp(qp, max_iter=max_iter, tol=spec.qp_tol, method=method_, options=opts)
        return sol.z, sol.status, sol.iterations

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


def timed(f, args, repeats):
    start = time.perf_counter()
    compiled = f.lower(*args).compile()
    compile_s = time.perf_counter() - start
    out = jax.block_until_ready(compiled(*args))
    ts = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        ts.append(time.perf_counter() - start)
    ts = ts or [float("nan")]
    return out, compile_s, float(np.median(ts)), float(np.min(ts))


def run_case(name, f, params, states, dtype, repeats, refs):
    x0s = states.astype(dtype)
    (z, status, iters), compile_s, med, best = timed(f, (params, x0s), repeats)
    z, status, iters = np.asarray(z, np.float64), np.asarray(status), np.asarray(iters)
    row = {"case": name, "dtype": jnp.dtype(dtype).name, "compile_s": compile_s}
    row.update(measures(z, status, iters, med, best, refs))
    print(json.dumps(row), flush=True)
    return row, z


def measures(z, status, iters, med, best, refs):
    """The row's figures: rate, statuses (0 = SOLVED), iterations and max |du| vs `refs`."""
    B = z.shape[0]
    row = {
        "batch": B,
        "median_s": med,
        "min_s": best,
        "solves_per_s": B / med,
        "solved_fraction": float(np.mean(status == 0)),
        "status_counts": {int(s): int(np.sum(status == s)) for s in np.unique(status)},
        "iterations_median": float(np.median(iters)),
        "iterations_max": int(np.max(iters)),
    }
    for ref_name, ref in refs.items():
        k = min(B, ref.shape[0])
        ok = status[:k] == 0
        row[f"max_du_vs_{ref_name}"] = float(np.max(np.abs(z[:k] - ref[:k])))
        row[f"max_du_solved_vs_{ref_name}"] = float(
            np.max(np.abs(z[:k][ok] - ref[:k][ok]), initial=0.0)
        )
    return row


def two_pass_case(name, f_first, f_full, params, states, dtype, repeats, refs):
    """ADMM in two passes: `f_first` (a few iterations) on the whole batch, then `f_full` on
    the members it left at MAX_ITER (gathered on the host, padded to a multiple of 256 so that
    the second pass compiles once), cold again; timed end to end, host round trip included."""
    x0s = states.astype(dtype)

    def run():
        z, status, iters = f_first(params, x0s)
        status_h = np.array(status)  # writable copies
        left = np.flatnonzero(status_h == 1)  # MAX_ITER
        z, iters = np.array(z), np.array(iters)
        if left.size:
            size = -(-left.size // 256) * 256
            idx = np.concatenate([left, np.full(size - left.size, left[0])])
            z2, s2, it2 = jax.block_until_ready(f_full(params, x0s[idx]))
            z[left] = np.asarray(z2)[: left.size]
            status_h[left] = np.asarray(s2)[: left.size]
            iters[left] += np.asarray(it2)[: left.size]
        return z, status_h, iters, left.size

    start = time.perf_counter()
    run()  # compiles both passes (the second's size recurs: the same states)
    compile_s = time.perf_counter() - start
    ts = []
    for _ in range(max(repeats, 1)):
        start = time.perf_counter()
        z, status, iters, second = run()
        ts.append(time.perf_counter() - start)
    row = {"case": name, "dtype": jnp.dtype(dtype).name, "compile_s": compile_s}
    row.update(
        measures(
            np.asarray(z, np.float64), status, iters, float(np.median(ts)), float(np.min(ts)), refs
        )
    )
    row["second_pass"] = int(second)
    print(json.dumps(row), flush=True)
    return row


def acceptance(spec):
    """`(params, x0s, z, y) -> status (0 accepted, 1 not)` by `jaxmpc.solvers.accept`."""
    from jaxmpc.solvers import accept, floor_tol, is_convex

    def one(params, x0, z, y):
        qp = ocp2_qp(spec, params, x0)
        tol = floor_tol(spec.qp_tol, z.dtype)
        verdict = accept(qp, z.astype(qp.g.dtype), y.astype(qp.g.dtype), tol, is_convex(qp.H))
        return jnp.where(verdict.ok, 0, 1)

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


def daqp_case(spec, params64, states, workers, refs):
    """The DAQP pool on the QPs of `states` (float64)."""
    from peers.batch_qp import QP_KEYS, daqp_pool

    qps = jax.jit(jax.vmap(lambda x0: ocp2_qp(spec, params64, x0)))(states)
    qps = {k: np.asarray(v) for k, v in zip(QP_KEYS, qps, strict=True)}
    out = daqp_pool(qps, workers)
    status = np.asarray(acceptance(spec)(params64, states, out["z"], out["y"]))
    row = {"case": f"daqp_pool_w{out['workers']}", "dtype": "float64", "compile_s": 0.0}
    row.update(measures(out["z"], status, np.zeros(1), out["wall_s"], out["wall_s"], refs))
    row["workers"] = out["workers"]
    row["worker_cpu_s"] = out["cpu_s"]
    row["daqp_flags"] = {int(f): int(np.sum(out["flag"] == f)) for f in np.unique(out["flag"])}
    print(json.dumps(row), flush=True)
    return row


def qpax_pipeline(spec, max_iter):
    """`(params, x0s) -> (z, y, converged, iterations)` by qpax, jitted over the batch."""
    from peers.batch_qp import qpax_solve

    def one(params, x0):
        tol = 1e-4 if x0.dtype == jnp.float32 else 1e-9  # qpax's own (absolute) stopping test
        return qpax_solve(ocp2_qp(spec, params, x0), tol, max_iter)

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


def qpax_case(spec, f, params, states, dtype, repeats, refs):
    x0s = states.astype(dtype)
    (z, y, conv, iters), compile_s, med, best = timed(f, (params, x0s), repeats)
    status = np.asarray(acceptance(spec)(params, x0s, z, y))
    z = np.asarray(z, np.float64)
    row = {"case": "qpax_f32" if dtype == jnp.float32 else "qpax_f64"}
    row.update({"dtype": jnp.dtype(dtype).name, "compile_s": compile_s})
    row.update(measures(z, status, np.asarray(iters), med, best, refs))
    row["qpax_converged_fraction"] = float(np.mean(np.asarray(conv) == 1))
    print(json.dumps(row), flush=True)
    return row


def main(argv=None):
    args = parse(argv)
    jax.config.update("jax_enable_x64", True)
    if not args.tf32:
        jax.config.update("jax_default_matmul_precision", "highest")
    import bench_instances as bi

    from jaxmpc.arm import tasks

    task = tasks.reaching_task(300, 30)
    setup = tasks.arm_setup(task.reference, horizon=30, bound_samples=2000)
    spec, params64 = setup.spec, setup.params
    params32 = bi.cast_params(params64, jnp.float32)
    device = jax.devices()[0]
    bmax = max(args.batches)
    states = bi.random_states(jax.random.key(1), bmax, jnp.float64)
    rows = []

    def case(name, f, params, x0s, dtype, repeats):
        """One row (or its error, e.g. out of memory), written out at once."""
        out = guarded(lambda: run_case(name, f, params, x0s, dtype, repeats, refs), name)
        return None if out is None else out[1]

    def guarded(make, name="peer"):
        try:
            out = make()
            r = out[0] if isinstance(out, tuple) else out
        except Exception as e:  # noqa: BLE001 - recorded in the results
            out, r = None, {"case": name, "error": f"{type(e).__name__}: {str(e)[:300]}"}
            print(json.dumps(r), flush=True)
        rows.append(r)
        write(args, device, rows)
        return out

    ref_ipm = pipeline(spec, "ipm", 50)
    k = min(args.ref_batch, bmax)
    ref, *_ = timed(ref_ipm, (params64, states[:k]), 0)
    refs = {"ipm_f64": np.asarray(ref[0])}
    f_admm = pipeline(spec, "admm", args.admm_iters)
    if args.two_pass:
        f_first = pipeline(spec, "admm", args.two_pass)
        name = f"admm_f32_two_pass{args.two_pass}_b{bmax}"
        guarded(
            lambda: two_pass_case(
                name,
                f_first,
                f_admm,
                params32,
                states,
                jnp.float32,
                args.repeats,
                refs,
            ),
            name,
        )

    def variant(v):
        f = pipeline(spec, "admm", args.admm_iters, VARIANTS[v])
        mixed = "compute_dtype" in VARIANTS[v]
        p, dt = (params64, jnp.float64) if mixed else (params32, jnp.float32)
        case(f"admm_{'mixed' if mixed else 'f32'}_{v}", f, p, states, dt, args.repeats)

    if args.only_variants:
        for v in args.variants:
            variant(v)
        return
    for B in sorted(args.batches, reverse=True):  # the headline size first
        case(f"admm_f32_b{B}", f_admm, params32, states[:B], jnp.float32, args.repeats)
    peer_states = states[: min(args.peer_batch, bmax)]
    if "daqp" in args.peers:
        guarded(lambda: daqp_case(spec, params64, peer_states, args.daqp_workers, refs))
    if "qpax" in args.peers:
        f_qpax = qpax_pipeline(spec, args.qpax_iters)
        for dt, p in ((jnp.float32, params32), (jnp.float64, params64)):
            guarded(lambda dt=dt, p=p: qpax_case(spec, f_qpax, p, peer_states, dt, 1, refs))
    z64 = case("admm_f64", f_admm, params64, states, jnp.float64, args.repeats)
    if z64 is not None:
        refs["admm_f64_full"] = z64
    for v in args.variants:
        variant(v)
    ipm_states = states[: args.ipm_batch or bmax]
    case("ipm_f64", ref_ipm, params64, ipm_states, jnp.float64, 1)
    if args.ipm_f32:
        case("ipm_f32", ref_ipm, params32, ipm_states, jnp.float32, 1)


def versions():
    out = {}
    for name in ("jax", "jaxlib", "numpy", "daqp", "qpax"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def write(args, device, rows):
    daqp = [r for r in rows if r.get("case", "").startswith("daqp") and "solves_per_s" in r]
    for r in rows:
        if daqp and "solves_per_s" in r:
            r["vs_daqp"] = r["solves_per_s"] / daqp[0]["solves_per_s"]
    meta = {
        "device": device.device_kind,
        "platform": device.platform,
        "matmul_precision": "default" if args.tf32 else "highest",
        "jax": jax.__version__,
        "python": sys.version.split()[0],
        "machine": platform.platform(),
        "cpu_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "versions": versions(),
        "command": "python benchmarks/gpu_qp.py " + " ".join(sys.argv[1:]),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"gpu_qp-{device.platform}"
    stem.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    keys = [
        "case",
        "dtype",
        "batch",
        "compile_s",
        "median_s",
        "solves_per_s",
        "vs_daqp",
        "solved_fraction",
        "iterations_median",
        "iterations_max",
        "max_du_vs_ipm_f64",
        "max_du_solved_vs_ipm_f64",
        "max_du_vs_admm_f64_full",
        "status_counts",
    ]
    lines = [
        f"# Batched OCP 2 on {meta['device']} (jax {meta['jax']}, matmul precision "
        f"{meta['matmul_precision']})",
        "",
        f"Command: `{meta['command']}`",
        "",
        "| " + " | ".join(keys) + " |",
        "|" + "---|" * len(keys),
    ]
    for r in rows:
        cells = []
        for key in keys:
            v = r.get(key, "")
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
