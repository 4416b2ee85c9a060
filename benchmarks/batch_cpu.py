"""Batched OCP 2 on this CPU against a plain loop over DAQP, per core count (issue 26).

    python benchmarks/batch_cpu.py [--batches 1024,16384] [--cores 1,all] [--repeats R]
                                   [--out DIR]

The QPs are `bench.py`'s batch stage: OCP 2 of the paper's reaching task (N = 30, float64)
condensed from the zero guess at random feasible states (`bench_instances.random_states`).
For each core count a child process is pinned to that many cores (`bench.pin_to_cores`,
before JAX starts; the kernel library's threads follow the affinity) and times, on the same
QPs:

* `jaxmpc`: `jax.jit(jax.vmap(solve_qp(method=...)))` over the batch, for each of
  `--methods` (``ipm``, the interior point method for every member, is what ``auto`` ran
  under ``vmap`` before the kernel took batches; batches up to `--other-max` only; median of
  `--repeats` calls after the compile), with how many members were SOLVED (the acceptance
  test) and how many the kernel left to the interior point method (``iterations > 0``);
* `daqp`: one DAQP workspace updated and solved per QP in a Python loop (serial, one core),
  over the first `--daqp-max` QPs; its rate counts the `update` and `solve` calls alone (the
  loop's array conversions are left out: `daqp_loop_per_s` has them).

Ratios are per core: `jaxmpc solves/s / cores` over DAQP's solves/s. Both answers are
compared (max |dz|). Writes DIR/batch_cpu.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def child(args) -> dict:
    sys.path[:0] = [HERE, os.path.dirname(HERE)]
    from bench import pin_to_cores

    cores = pin_to_cores(args.cores)
    import bench_instances as bi
    import bench_peers as bp
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxmpc import native
    from jaxmpc.mpc import build_ocp
    from jaxmpc.ocp import condense
    from jaxmpc.report import time_calls
    from jaxmpc.solvers import QPStatus, solve_qp

    problem = bi.make_problem(steps=30, bound_samples=2000)
    spec, params = problem.setup.spec, problem.setup.params

    def qp_of(x0):
        guess = bi.zero_guess(spec, params, x0)
        zeros_x = jnp.zeros((spec.horizon, spec.nx), x0.dtype)
        zeros_u = jnp.zeros((spec.horizon, spec.nu), x0.dtype)
        ocp, _ = build_ocp(spec, params, x0, guess, 0, zeros_x, zeros_u)
        return condense(ocp, spec.state_rows)

    rows = []
    runs = [(b, m) for b in args.batches for m in args.methods]
    for batch, method in [(b, m) for b, m in runs if m == "auto" or b <= args.other_max]:
        solve = jax.jit(jax.vmap(lambda qp, method=method: solve_qp(qp, method=method)))
        states = bi.random_states(jax.random.key(1), batch, jnp.float64)
        qps = jax.block_until_ready(jax.jit(jax.vmap(qp_of))(states))
        timed = time_calls(solve, [(qps,)], args.repeats)
        sol, median = timed["out"], timed["median_s"]
        first_s = timed["compile_s"] + timed["first_run_s"]
        status = np.asarray(sol.status)
        k = min(batch, args.daqp_max)
        host = {name: np.asarray(getattr(qps, name))[:k] for name in qps._fields}
        as_dicts = [{name: host[name][i] for name in host} for i in range(k)]
        start = time.perf_counter()
        z_daqp, solve_times = bp.daqp_sequence(as_dicts, spec.nu, 0)
        daqp_loop_s = time.perf_counter() - start
        daqp_rate = k / float(np.sum(solve_times))  # its solves alone, no loop overhead
        rate = batch / median
        rows.append(
            {
                "method": method,
                "batch": batch,
                "cores": len(cores),
                "kernel_threads": native.threads() if native.available() else 0,
                "n": int(qps.g.shape[1]),
                "m": int(qps.C.shape[1]),
                "first_call_s": first_s,
                "median_s": median,
                "jaxmpc_solves_per_s": rate,
                "jaxmpc_solves_per_s_per_core": rate / len(cores),
                "solved_fraction": float(np.mean(status == QPStatus.SOLVED)),
                "ipm_fallbacks": int(np.sum(np.asarray(sol.iterations) > 0)),
                "daqp_qps": k,
                "daqp_solves_per_s": daqp_rate,
                "daqp_loop_per_s": k / daqp_loop_s,
                "per_core_ratio_to_daqp": rate / len(cores) / daqp_rate,
                "max_dz_vs_daqp": float(np.max(np.abs(np.asarray(sol.z)[:k] - np.stack(z_daqp)))),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return {"rows": rows, "versions": bp.versions()}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", default="1024,16384")
    ap.add_argument("--cores", default="1,all")
    ap.add_argument("--methods", default="auto,ipm", help="solve_qp methods, comma-separated")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--daqp-max", type=int, default=4096)
    ap.add_argument(
        "--other-max", type=int, default=1024, help="largest batch for methods other than auto"
    )
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.batches = [int(b) for b in str(args.batches).split(",")]
    args.methods = str(args.methods).split(",")
    if args.child:
        print("RESULT " + json.dumps(child(args)), flush=True)
        return
    rows, versions = [], {}
    for cores in args.cores.split(","):
        cmd = [sys.executable, __file__, "--child", "--cores", cores]
        cmd += ["--batches", ",".join(map(str, args.batches)), "--repeats", str(args.repeats)]
        cmd += ["--daqp-max", str(args.daqp_max), "--methods", ",".join(args.methods)]
        cmd += ["--other-max", str(args.other_max)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        result = json.loads(next(s for s in out.splitlines() if s.startswith("RESULT "))[7:])
        rows += result["rows"]
        versions = result["versions"]
        for row in result["rows"]:
            print(
                f"batch {row['batch']:>6} cores {row['cores']} {row['method']}: jaxmpc "
                f"{row['jaxmpc_solves_per_s']:,.0f}/s ({row['solved_fraction']:.1%} SOLVED, "
                f"{row['ipm_fallbacks']} to the IPM), DAQP loop {row['daqp_solves_per_s']:,.0f}/s;"
                f" per core {row['per_core_ratio_to_daqp']:.2f}x DAQP",
                flush=True,
            )
    sys.path[:0] = [HERE]
    from bench import machine_info

    from jaxmpc.report import markdown_table

    meta = {"machine": machine_info(), "versions": versions, "argv": sys.argv[1:]}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "batch_cpu.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1)
    lines = [
        "# Batched OCP 2 on the CPU against a loop over DAQP (float64)",
        "",
        f"Machine: {meta['machine'].get('processor', '?')}; `python benchmarks/batch_cpu.py "
        + " ".join(sys.argv[1:])
        + "`.",
        "",
    ]
    columns = [
        ("method", "method"), ("batch", "batch"), ("cores", "cores"),
        ("jaxmpc solves/s", lambda r: f"{r['jaxmpc_solves_per_s']:,.0f}"),
        ("per core", lambda r: f"{r['jaxmpc_solves_per_s_per_core']:,.0f}"),
        ("SOLVED", lambda r: f"{r['solved_fraction']:.1%}"), ("to IPM", "ipm_fallbacks"),
        ("DAQP solves/s", lambda r: f"{r['daqp_solves_per_s']:,.0f}"),
        ("per core / DAQP", lambda r: f"{r['per_core_ratio_to_daqp']:.2f}x"),
        ("max dz", lambda r: f"{r['max_dz_vs_daqp']:.1e}"),
        ("first call s", lambda r: f"{r['first_call_s']:.1f}"),
    ]  # fmt: skip
    lines.append(markdown_table(rows, columns))
    with open(os.path.join(args.out, "batch_cpu.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
