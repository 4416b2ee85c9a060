"""jaxmpc against its peers on the paper's reaching task: one OCP and a 300-step closed loop.

    python benchmarks/bench.py [--quick] [--float32] [--batch-max B] [--repeats R] [--cores C]

Stages, in this order, all on the same instances:

1. correctness: OCP-2 instances recorded along jaxmpc's smooth-MPC closed loop (the inputs of
   each solve, see `bench_instances.py`); jaxmpc's one-call OCP 2 must reproduce the
   controller's stored plans and agree with Clarabel at 1e-13 (`max |du| <= 1e-5`); each QP
   peer is checked the same way (a peer that disagrees is reported and left out of ratios).
   OCP 1 (SQP) is checked against CasADi + IPOPT on states of the same loop (objectives agree;
   the OCP has nearly equal local optima, so inputs may differ).
2. single solutions: OCP 2 (jaxmpc: linearize + condense + solve in one jitted call; peers: the
   QP solve alone, by `benchmarks/qp.py`'s `benchmark_solvers`, cold, on the same instances),
   OCP 1 (cold, from zero inputs).
3. whole solutions: the 300-step closed loops (smooth, ideal, time-triggered) jitted as one
   `lax.scan`; IPOPT's ideal loop; the QP peers over the loop's QP sequence, warm-started.
4. scaling: OCP-2 single-solve time against the horizon N; batched throughput (`jax.vmap`
   over random feasible initial states) against batch size, on `jax.devices()[0]`.

Compile time (ahead-of-time `lower().compile()`) is reported apart from run time; run times
are medians with min/max over repeats, after `block_until_ready`. Every case is printed as one
JSON row; results go to `benchmarks/results/bench-<platform>[-f32][-quick].{json,md,png}`.
The process runs on one CPU core unless `--cores` says otherwise (`pin_to_cores`), so jaxmpc
and its single-threaded peers solve under the same conditions; on one core JAX dispatches
synchronously (`SYNC_DISPATCH`). OCP 2's terminal weight is an input, as in the controllers
(their `TerminalMemo` solves its Riccati equation only when the reference at the horizon's end
changes); a second row times OCP 2 with the Riccati solve inside.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import NamedTuple

HERE = os.path.dirname(os.path.abspath(__file__))
for _path in (HERE, os.path.dirname(HERE)):
    if _path not in sys.path:
        sys.path.insert(0, _path)


def pin_to_cores(cores: str) -> list[int]:
    """Restrict this process to its first `cores` allowed CPU cores (`"all"`: leave it); the
    cores in use. Must run before JAX starts: XLA's CPU client sizes its thread pool from the
    affinity. On one core XLA runs each kernel on one thread, like the peers (DAQP, OSQP,
    Clarabel, IPOPT solve on one thread); compiling is slower (README: both runs compared)."""
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if cores == "all" or not allowed:
        return allowed
    use = allowed[: int(cores)]
    os.sched_setaffinity(0, use)
    # BLAS pools (numpy's, the peers') sized to match: an idle pool thread that spins on the
    # one core takes it from the solver being timed.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, str(len(use)))
    return use


if __name__ == "__main__":
    _pre = argparse.ArgumentParser(add_help=False)
    _pre.add_argument("--cores", default="1")
    CORES = pin_to_cores(_pre.parse_known_args()[0].cores)
else:
    CORES = pin_to_cores("all")  # imported (tests, xla_floor.py): the affinity, unchanged

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # benchmark script only: the peers are float64
# On one core, XLA's asynchronous CPU dispatch only adds a thread hand-off to every call (the
# caller and the executing thread share the core): 137-144 us against 148-168 us for one OCP 2
# in a measured A/B. One-core runs execute in the calling thread, as a real-time loop would.
SYNC_DISPATCH = __name__ == "__main__" and len(CORES) == 1
if SYNC_DISPATCH:
    jax.config.update("jax_cpu_enable_async_dispatch", False)

import bench_instances as bi  # noqa: E402
import bench_peers as bp  # noqa: E402
import bench_report as br  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_scaling import (  # noqa: E402
    batch_stage,
    compile_timed,
    emit,
    horizon_stage,
    measure,
    stats,
    stats_of,
    time_calls,
)

from jaxmpc.experiments import paper as experiments  # noqa: E402
from jaxmpc.experiments.metrics import stage_costs  # noqa: E402

AGREE_TOL = 1e-5  # max |du| against the Clarabel reference
OCP1_COST_RTOL = 1e-4  # OCP 1: relative objective gap to IPOPT (local optima differ by ~1e-5)
RESULTS = os.path.join(HERE, "results")


# ---------------------------------------------------------------- 1. correctness


class Correctness(NamedTuple):
    rows: list
    notes: list
    problem: bi.Problem
    instances: bi.OCP2Instances
    qps: list
    reference: list
    ocp2: object
    ocp2_compiled: object  # `ocp2` compiled without a terminal weight (it solves it inside)
    ocp2_compile_s: float
    trajectory: object


def correctness_stage(horizon=30, instances=None, problem=None, bound_samples=20_000):
    """Record OCP-2 instances along the smooth loop and check every solver on them.

    `instances`: how many solve instants (default: all of a 300-step loop). Returns a
    `Correctness` whose `rows` hold, per solver, `max_du` against Clarabel at 1e-13 and
    `agree` (`max_du <= AGREE_TOL`); jaxmpc's row also holds `replay_max_du` (its solution
    against the plans the controller stored)."""
    m = experiments.PAPER_DELAYS["smooth"]
    if problem is None:
        steps = 300 if instances is None else instances * m
        problem = bi.make_problem(steps, horizon, bound_samples=bound_samples)
    spec, params = problem.setup.spec, problem.setup.params
    inst, traj = bi.record_ocp2_instances(problem, instances)
    K, N, nu = len(inst), spec.horizon, spec.nu
    case = f"ocp2_reaching_N{N}_K{K}"
    ocp2 = bi.ocp2_function(spec)
    compiled, compile_s = compile_timed(ocp2, (params, *inst.args(0)))  # the first compile
    solved = [jax.block_until_ready(compiled(params, *inst.args(k))) for k in range(K)]
    z_jax = [np.asarray(s[0]) for s in solved]
    qps = bi.export_qps(spec, params, inst)
    notes, rows = [], []
    if bp.available("clarabel") and bp.available("scipy"):
        reference, ref_name = [bp.clarabel_reference(q) for q in qps], "clarabel(tol=1e-13)"
    else:
        reference, ref_name = z_jax, "jaxmpc (clarabel missing)"
        notes.append("no Clarabel: jaxmpc is its own reference, agreement is not checked")
    kept = ~np.asarray(inst.fallback)
    replay = max(
        (
            float(np.max(np.abs(z.reshape(N, nu) - p)))
            for z, p, k in zip(z_jax, inst.plan_us, kept, strict=True)
            if k
        ),
        default=float("nan"),
    )

    def row(solver, zs, **extra):
        du = max(float(np.max(np.abs(z - r))) for z, r in zip(zs, reference, strict=True))
        return emit(
            {
                "stage": "correctness",
                "case": case,
                "solver": solver,
                "reference": ref_name,
                "max_du": du,
                "agree": bool(du <= AGREE_TOL),
                **extra,
            }
        )

    statuses = [int(s[1]) for s in solved]
    rows.append(
        row("jaxmpc", z_jax, replay_max_du=replay, nonzero_status=sum(s != 0 for s in statuses))
    )
    sequence, seq_notes = bp.sequence_solvers()
    notes += seq_notes
    for name, fn in sequence.items():
        try:
            zs, _ = fn(qps, nu, m)
            rows.append(row(name, zs, warm_started=name != "clarabel"))
        except Exception as e:
            notes.append(f"{name} failed on the OCP-2 instances: {e!r}")
            rows.append(
                emit(
                    {
                        "stage": "correctness",
                        "case": case,
                        "solver": name,
                        "agree": False,
                        "note": repr(e),
                    }
                )
            )
    return Correctness(rows, notes, problem, inst, qps, reference, ocp2, compiled, compile_s, traj)


def ocp1_stage(problem, traj, count: int, repeats: int, casadi_cls):
    """OCP 1 from zero inputs at `count` states of the reaching loop: jaxmpc's SQP against
    IPOPT (objectives checked first, then both timed). Returns `(rows, notes)`."""
    spec, params = problem.setup.spec, problem.setup.params
    N = spec.horizon
    picks = np.linspace(0, traj.us.shape[0] - 1, count).astype(int)  # states of the loop
    xs = np.asarray(traj.xs)[picks]
    f = bi.ocp1_function(spec)
    args = []
    for x, t in zip(xs, picks, strict=True):
        g = bi.zero_guess(spec, params, jnp.asarray(x))
        args.append((params, jnp.asarray(x), g.xs, g.us, jnp.int32(t)))
    case = f"ocp1_reaching_N{N}_K{len(args)}_cold"
    notes, rows = [], []
    compiled, compile_s = compile_timed(f, args[0])
    outs = [jax.block_until_ready(compiled(*a)) for a in args]
    peer = None
    if casadi_cls is not None:
        Q, R = np.asarray(params.Q), np.asarray(params.R)
        peer = casadi_cls(horizon=N, delta=spec.delta, Q=Q, R=R)
        reference = np.asarray(problem.task.reference)
        P = peer.joint_space_terminal_weight(reference[-1])
        windows = [reference[np.minimum(t + np.arange(N + 1), len(reference) - 1)] for t in picks]
        sols = [peer.solve(x, w, P) for x, w in zip(xs, windows, strict=True)]
        gaps = [
            abs(float(o[1]) - s[1]["objective"]) / max(1.0, abs(s[1]["objective"]))
            for o, s in zip(outs, sols, strict=True)
        ]
        du = max(
            float(np.max(np.abs(np.asarray(o[0]) - s[0]))) for o, s in zip(outs, sols, strict=True)
        )
        agree = max(gaps) <= OCP1_COST_RTOL and all(s[1]["success"] for s in sols)
        rows.append(
            emit(
                {
                    "stage": "correctness",
                    "case": case,
                    "solver": "jaxmpc vs ipopt",
                    "max_objective_rgap": max(gaps),
                    "max_du": du,
                    "agree": bool(agree),
                }
            )
        )
        ts = []
        for _ in range(repeats):
            for x, w in zip(xs, windows, strict=True):
                ts.append(peer.solve(x, w, P)[1]["time_s"])
        rows.append(
            emit(
                {
                    "stage": "ocp1_single",
                    "case": case,
                    "solver": "casadi+ipopt",
                    **stats(ts),
                    "iterations": float(np.median([s[1]["iterations"] for s in sols])),
                }
            )
        )
    else:
        notes.append("CasADi + IPOPT peer unavailable: OCP 1 not checked against a peer")
    m = measure(f, args, repeats)
    rows.append(
        emit(
            {
                "stage": "ocp1_single",
                "case": case,
                "solver": "jaxmpc-sqp",
                "compile_s": compile_s,
                **stats_of(m),
                "iterations": float(np.median([int(o[3]) for o in outs])),
                "nonzero_status": sum(int(o[2]) not in (0, 5) for o in outs),
            }
        )
    )
    return rows, notes, peer


# ---------------------------------------------------------------- 2./3. OCP 2 and loops


def jaxmpc_sequence(qps, nu, m, horizon):
    """Solve `qps` in order with `solve_qp`, each warm-started from the previous solution
    shifted by `m` stages (z and y_box by `nu` per stage, y by its rows per stage), as the
    controllers do; returns `(zs, times_s, iterations, accepted)` (`accepted`: per warm solve,
    the JAX active-set round whose candidate passes the check, 0 where all
    `ActiveSetOptions.warm_rounds` are rejected: a diagnostic of the rounds; on a CPU with
    `jaxmpc.native` built, `solve_qp` runs the first round and then the native kernel).
    Compiled once before timing."""
    from jaxmpc.solvers import QP, QPSolution, QPStatus, solve_qp

    cold = jax.jit(solve_qp)
    warm = jax.jit(lambda q, w: solve_qp(q, warm_start=w))
    as_qp = [QP(*(jnp.asarray(q[k]) for k in bi.QP_KEYS)) for q in qps]
    jax.block_until_ready(warm(as_qp[0], cold(as_qp[0])))
    rows = as_qp[0].C.shape[0] // horizon

    def rounds_run(q, w):  # active-set rounds until accepted (0: rejected, IPM)
        ws = solve_qp(q, warm_start=w, method="active_set")
        return jnp.where(ws.status == QPStatus.SOLVED, ws.iterations, 0)

    step_ok = jax.jit(rounds_run)
    zs, times, iters, prev, accepted = [], [], [], None, []
    for qp in as_qp:
        if prev is None:
            t0 = time.perf_counter()
            sol = jax.block_until_ready(cold(qp))
        else:
            w = QPSolution(
                *(
                    jax.block_until_ready(jnp.asarray(bp._shift(np.asarray(v), b, m)))
                    for v, b in ((prev.z, nu), (prev.y, rows), (prev.y_box, nu))
                ),
                *prev[3:],
            )  # the shift is done on the device inside a controller: not timed here
            t0 = time.perf_counter()
            sol = jax.block_until_ready(warm(qp, w))
            t1 = time.perf_counter()
            accepted.append(int(step_ok(qp, w)))  # untimed: rounds to acceptance (0: rejected)
            t0 += time.perf_counter() - t1  # (subtract the untimed check)
        times.append(time.perf_counter() - t0)
        if int(sol.status) != 0:
            raise RuntimeError(f"solve_qp status {int(sol.status)} in the sequence")
        zs.append(np.asarray(sol.z))
        iters.append(int(sol.iterations))
        prev = sol
    return zs, times, iters, accepted


def ocp2_stage(corr: Correctness, repeats: int, single_qps: int, qp_bench):
    """Single OCP-2 solutions and the peers over the loop's QP sequence."""
    problem, inst, qps = corr.problem, corr.instances, corr.qps
    spec, params = problem.setup.spec, problem.setup.params
    N, nu, m = spec.horizon, spec.nu, experiments.PAPER_DELAYS["smooth"]
    case = f"ocp2_reaching_N{N}_K{len(inst)}"
    agree = {r["solver"]: r.get("agree", False) for r in corr.rows}
    rows, notes = [], []
    # As in the controllers, the terminal weight (a Riccati equation of the reference at the
    # horizon's end, which their TerminalMemo solves only when that reference changes) is an
    # input; the second row solves it inside every call.
    terminals = bi.terminal_weights(spec, params, inst)
    args = [(params, *inst.args(k), terminals[k]) for k in range(len(inst))]
    t = measure(corr.ocp2, args, repeats)
    args_dare = [(params, *inst.args(k)) for k in range(len(inst))]
    t_dare = {
        **time_calls(corr.ocp2_compiled, args_dare, repeats),
        "compile_s": corr.ocp2_compile_s,
    }
    for solver, scope, timing in (
        ("jaxmpc", "linearize+condense+solve (terminal weight given)", t),
        ("jaxmpc+terminal", "terminal Riccati+linearize+condense+solve", t_dare),
    ):
        row = {"stage": "ocp2_single", "case": case, "solver": solver, "scope": scope}
        timed = {"compile_s": timing["compile_s"], **stats_of(timing)}
        rows.append(emit({**row, **timed, "agree": agree.get("jaxmpc")}))
    if qp_bench is not None:
        from jaxmpc.solvers.qp import QP

        subset = [QP(*(np.array(q[k]) for k in bi.QP_KEYS)) for q in qps[:single_qps]]  # writable
        by_solver = {}
        for r in qp_bench.benchmark_solvers(subset, repeats):
            if "median_ms" in r:
                by_solver.setdefault(r["solver"], []).append(r)
        for solver, rs in by_solver.items():
            med = [r["median_ms"] / 1e3 for r in rs]
            err = max(r["err"] for r in rs)
            rows.append(
                emit(
                    {
                        "stage": "ocp2_single",
                        "case": f"ocp2_reaching_N{N}_K{len(subset)}",
                        "solver": "jaxmpc-solve_qp" if solver == "jaxmpc" else solver,
                        "scope": "QP solve alone, cold",
                        "median_s": float(np.median(med)),
                        "min_s": min(r["min_ms"] for r in rs) / 1e3,
                        "max_s": max(r["max_ms"] for r in rs) / 1e3,
                        "max_du": err,
                        "agree": bool(err <= AGREE_TOL),
                    }
                )
            )
    else:
        notes.append("benchmarks/qp.py unavailable: no cold single-QP peer rows")
    sequence, _ = bp.sequence_solvers()
    totals, per, its, acc = [], [], [], []
    for _ in range(repeats):
        zs, ts, it, acc = jaxmpc_sequence(qps, nu, m, N)
        totals.append(sum(ts))
        per += ts[1:]  # the warm-started ones
        its += it[1:]
    du = max(float(np.max(np.abs(z - zr))) for z, zr in zip(zs, corr.reference, strict=True))
    rows.append(
        emit(
            {
                "stage": "ocp2_loop",
                "case": case,
                "solver": "jaxmpc-solve_qp-warm",
                "scope": "QP solves of the loop, warm-started (shifted previous solution)",
                "solves": len(qps),
                **stats(totals),
                "per_solve_median_s": float(np.median(per)),
                "iterations_median": float(np.median(its)),
                "active_set_accepted": f"{sum(a > 0 for a in acc)}/{len(acc)}",
                "active_set_first_round": f"{sum(a == 1 for a in acc)}/{len(acc)}",
                "max_du": du,
                "agree": bool(du <= AGREE_TOL),
            }
        )
    )
    for name, fn in sequence.items():
        if name not in agree:
            continue
        totals, per = [], []
        try:
            for _ in range(repeats):
                _, ts = fn(qps, nu, m)
                totals.append(sum(ts))
                per += ts
        except Exception as e:
            notes.append(f"{name} failed in the loop sequence: {e!r}")
            continue
        rows.append(
            emit(
                {
                    "stage": "ocp2_loop",
                    "case": case,
                    "solver": name,
                    "scope": "QP solves of the loop, warm-started"
                    if name != "clarabel"
                    else "QP solves of the loop (IPM: cold)",
                    "solves": len(qps),
                    **stats(totals),
                    "per_solve_median_s": float(np.median(per)),
                    "agree": agree[name],
                }
            )
        )
    return rows, notes


def loop_stage(problem, repeats: int, peer, slow_repeats: int):
    """The 300-step closed loops of the three controllers (jaxmpc; each QP warm-started from
    the previous period's solution, shifted) and IPOPT's ideal loop."""
    spec, params = problem.setup.spec, problem.setup.params
    x0, w = jnp.asarray(problem.task.x0), problem.w
    Q, R = np.asarray(params.Q), np.asarray(params.R)
    rows = []
    for name in ("smooth", "ideal", "time-triggered"):
        controller = experiments.make_controller(name, spec)
        loop = experiments.closed_loop(controller, problem.plant)
        reps = repeats if name == "smooth" else slow_repeats
        t = measure(loop, [(x0, w, params)], reps)
        traj = t["out"]
        solved = np.asarray(traj.info.solved)
        solves = int(np.sum(solved))
        cost = float(np.sum(stage_costs(traj, problem.task.reference, Q, R)))
        # Interior point iterations of each sample's last QP (0: the warm start's active set
        # was accepted by the polish), and SQP iterations per solve.
        qp_its = np.asarray(traj.info.qp_iterations)[solved]
        sqp_its = np.asarray(traj.info.iterations)[solved]
        rows.append(
            emit(
                {
                    "stage": "loop",
                    "case": f"loop_{name}_reaching_N{spec.horizon}_T{problem.steps}",
                    "controller": name,
                    "solver": "jaxmpc",
                    "delay": controller.delay,
                    "solves": solves,
                    "compile_s": t["compile_s"],
                    "first_call_s": t["compile_s"] + t["first_run_s"],
                    **stats_of(t),
                    "per_solve_s": t["median_s"] / max(solves, 1),
                    "qp_iterations_median": float(np.median(qp_its)),
                    "qp_iterations_max": int(np.max(qp_its)),
                    "sqp_iterations_median": float(np.median(sqp_its)),
                    "cost": cost,
                    "fallbacks": int(
                        np.sum(np.asarray(traj.info.fallback) & np.asarray(traj.info.solved))
                    ),
                }
            )
        )
    if peer is not None:
        totals, per = [], []
        for _ in range(slow_repeats):
            out = peer.closed_loop(problem.task, problem.steps, np.asarray(w))
            totals.append(out["loop_s"])
            per += list(out["solve_times"])
        rows.append(
            emit(
                {
                    "stage": "loop",
                    "case": f"loop_ideal_reaching_N{spec.horizon}_T{problem.steps}",
                    "controller": "ideal",
                    "solver": "casadi+ipopt",
                    "delay": 0,
                    "solves": problem.steps,
                    **stats(totals),
                    "per_solve_s": float(np.median(per)),
                    "cost": out["cost"],
                }
            )
        )
    return rows


# ---------------------------------------------------------------- orchestration


def machine_info() -> dict:
    dev = jax.devices()[0]
    processor = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        processor = names[0] if names else processor
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "processor": processor,
        "python": sys.version.split()[0],
        "versions": bp.versions(),
        "device": {
            "platform": dev.platform,
            "device_kind": dev.device_kind,
            "name": str(dev),
            "count": jax.device_count(),
        },
    }


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (< 5 min on 2 CPU cores)")
    ap.add_argument("--float32", action="store_true", help="scaling/batch stages in float32")
    ap.add_argument(
        "--batch-max", type=int, default=None, help="largest batch (default 65536; quick 1024)"
    )
    ap.add_argument(
        "--repeats", type=int, default=None, help="timing repeats (default 10; quick 3)"
    )
    ap.add_argument("--out", default=RESULTS, help="results folder")
    ap.add_argument("--no-peers", action="store_true", help="skip every peer (GPU boxes)")
    ap.add_argument(
        "--cores",
        default="1",
        help="CPU cores this process may use (default 1, like the single-threaded peers; "
        "'all': the machine's affinity); set before JAX starts, see pin_to_cores",
    )
    return ap.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    quick = args.quick
    repeats = args.repeats or (3 if quick else 10)
    slow_repeats = 2 if quick else 3
    batch_max = args.batch_max or (1024 if quick else 65536)
    horizons = (10, 30, 50) if quick else (10, 20, 30, 50, 100, 200)
    dtype = jnp.float32 if args.float32 else jnp.float64
    info = machine_info()
    plat = info["device"]["platform"]
    tag = plat + ("-f32" if args.float32 else "") + ("-quick" if quick else "")
    notes = []
    if args.no_peers:
        bp.available = lambda name: False  # every peer reads as not installed
        notes.append("--no-peers: every peer skipped")
    start = time.perf_counter()
    print(f"# jaxmpc bench on {info['device']['device_kind']} ({plat}), {tag}", flush=True)

    corr = correctness_stage(horizon=30)
    notes += corr.notes
    jax_row = corr.rows[0]
    if not jax_row["agree"] or not jax_row["replay_max_du"] <= AGREE_TOL:
        raise SystemExit(f"correctness failed: {jax_row}")
    casadi_cls, why = bp.load_casadi_peer()
    if why:
        notes.append(why)
    qp_bench, why = (None, "no peers") if args.no_peers else bp.load_qp_benchmark()
    if why:
        notes.append(why)
    ocp1_rows, n1, peer = ocp1_stage(
        corr.problem, corr.trajectory, 4 if quick else 10, max(1, repeats // 3), casadi_cls
    )
    notes += n1
    # The peers' cold single solves on every instance jaxmpc's OCP 2 is timed on (the first
    # few alone are the loop's hardest: many active sides while the arm starts to move).
    ocp2_rows, n2 = ocp2_stage(corr, repeats, len(corr.qps), qp_bench)
    notes += n2
    loop_rows = loop_stage(corr.problem, repeats, peer, slow_repeats)
    scaling = horizon_stage(
        corr.problem,
        horizons,
        repeats,
        dtype,
        {corr.problem.setup.spec.horizon: corr.ocp2_compile_s},
    )
    batch, n3 = batch_stage(
        corr.problem, batch_max, 1 if quick else repeats, dtype, quick, 40.0 if quick else 150.0
    )
    notes += n3
    results = {
        "machine": info,
        "options": {
            "quick": quick,
            "float32": args.float32,
            "batch_max": batch_max,
            "repeats": repeats,
            "horizons": list(horizons),
            "cores": args.cores,
            "cpu_affinity": CORES,
            "sync_dispatch": SYNC_DISPATCH,
        },
        "notes": notes,
        "correctness": corr.rows + [r for r in ocp1_rows if r["stage"] == "correctness"],
        "ocp2_single": [r for r in ocp2_rows if r["stage"] == "ocp2_single"],
        "ocp2_loop": [r for r in ocp2_rows if r["stage"] == "ocp2_loop"],
        "ocp1_single": [r for r in ocp1_rows if r["stage"] == "ocp1_single"],
        "loops": loop_rows,
        "scaling_N": scaling,
        "batch": batch,
    }
    br.finish(results, args.out, tag)
    results["wall_s"] = time.perf_counter() - start
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, f"bench-{tag}.json"), "w") as f:
        json.dump(results, f, indent=1, default=float)
    print(f"\nwrote {args.out}/bench-{tag}.{{json,md,png}} in {results['wall_s']:.0f} s")
    return results


if __name__ == "__main__":
    main()
