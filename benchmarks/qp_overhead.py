"""`solve_qp` on the smooth loop's OCP-2 QPs, one at a time: cold, warm-started from the previous
QP's solution (its active-set round rejected on most of these: the kernel then solves). Only
names both old and new commits have. For two commits on one machine (issue 25's regression):

    python benchmarks/qp_overhead.py --out DIR                       # this checkout
    git worktree add /tmp/old REV && (cd /tmp/old && python setup.py build_ext --inplace)
    PYTHONPATH=/tmp/old python benchmarks/qp_overhead.py --label old --out DIR

Best of `--repeats` passes over the QPs, ms per solve; the QPs are cached in `--cache`.
Writes DIR/qp_overhead-<label>.json and prints one line.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import bench_instances as bi  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxmpc  # noqa: E402
from jaxmpc.solvers import QP, solve_qp  # noqa: E402


def qps(cache: str, count: int) -> list:
    if os.path.exists(cache):
        with open(cache, "rb") as f:
            return pickle.load(f)
    problem = bi.make_problem(steps=300, bound_samples=2000)
    inst, _ = bi.record_ocp2_instances(problem, count)
    out = bi.export_qps(problem.setup.spec, problem.setup.params, inst)
    with open(cache, "wb") as f:
        pickle.dump(out, f)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--label", default="new")
    p.add_argument("--count", type=int, default=40)
    p.add_argument("--repeats", type=int, default=25)
    p.add_argument("--cache", default="/tmp/jaxmpc_qp_overhead.pkl")
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = p.parse_args(argv)
    problems = [QP(*(jnp.asarray(q[k]) for k in bi.QP_KEYS)) for q in qps(args.cache, args.count)]
    cold_solve = jax.jit(lambda q: solve_qp(q))
    sols = [cold_solve(q) for q in problems]
    pairs = [(problems[i + 1], sols[i]) for i in range(len(problems) - 1)]
    cases = {
        "cold": jax.jit(lambda q, w: solve_qp(q).z),
        "warm": jax.jit(lambda q, w: solve_qp(q, warm_start=w).z),
    }
    for f in cases.values():
        jax.block_until_ready(f(*pairs[0]))
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(args.repeats):
        for name, f in cases.items():
            t0 = time.perf_counter()
            for q, w in pairs:
                out = f(q, w)
            jax.block_until_ready(out)
            best[name] = min(best[name], (time.perf_counter() - t0) / len(pairs) * 1e3)
    row = {"label": args.label, "jaxmpc": str(Path(jaxmpc.__file__).parent), "ms": best}
    row["native"] = jaxmpc.native.status().path if hasattr(jaxmpc.native, "status") else None
    row["machine"] = os.uname().machine + f", {os.cpu_count()} CPUs"
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / f"qp_overhead-{args.label}.json").write_text(json.dumps(row, indent=2))
    print(args.label, " ".join(f"{k} {v:.3f} ms" for k, v in best.items()))


if __name__ == "__main__":
    main()
