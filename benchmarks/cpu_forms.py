"""Two forms of the same computation on this CPU: what made the smooth-MPC loop faster.

    python benchmarks/cpu_forms.py [--cores C] [--repeats R] [--out DIR]

1. `(I - L)^{-1} Y` of the condensing (`linalg.bidiagonal_solve`, N = 30, n = 5, 91 columns)
   as a `lax.scan` (the CPU branch) and by log-depth doubling (the other platforms' branch).
2. The arm's RK4 model with `J(theta) u` as a `(2, 3) @ (3,)` product and as sums of
   elementwise products (`arm.model.vector_field`): a 30-step rollout and its linearization.
3. The 300-step smooth-MPC loop of the reaching task in the four combinations, each traced
   with its forms and compiled in this process, timed interleaved (`--repeats` rounds).

Kernels 1-2 are timed inside a compiled `fori_loop` of 200 calls (no dispatch cost; median of
7). Every form's results are compared with the shipped one's. float64, one core unless
`--cores`. Results go to `benchmarks/results/cpu_forms.{json,md}`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
for _path in (HERE, os.path.dirname(HERE)):
    if _path not in sys.path:
        sys.path.insert(0, _path)

import bench_instances as bi  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _timing import in_loop_us  # noqa: E402
from bench import machine_info, pin_to_cores  # noqa: E402
from xla_floor import write_report  # noqa: E402

from jaxmpc import linalg, ocp, tube  # noqa: E402
from jaxmpc.arm import model as arm  # noqa: E402
from jaxmpc.arm import tasks  # noqa: E402
from jaxmpc.dynamics import rk4  # noqa: E402
from jaxmpc.experiments.paper import closed_loop, make_controller  # noqa: E402
from jaxmpc.linearize import linearize_trajectory, rollout  # noqa: E402


def product_vector_field(x, u, params):
    """The arm's vector field with `J(theta) u` as one small matrix product."""
    return jnp.concatenate([arm.position_jacobian(x[2:], params) @ u, u])


SOLVES = {"scan": linalg.scan_solve, "doubling": linalg.doubling_solve}
FIELDS = {"elementwise": arm.vector_field, "product": product_vector_field}


@contextlib.contextmanager
def forms(solve, field):
    """Trace with `solve` as the condensing's and the tube's `bidiagonal_solve` and `field` as
    the arm's vector field (restored afterwards)."""
    saved = ocp.bidiagonal_solve, tube.bidiagonal_solve, tasks.vector_field
    ocp.bidiagonal_solve = tube.bidiagonal_solve = SOLVES[solve]
    tasks.vector_field = FIELDS[field]
    try:
        yield
    finally:
        ocp.bidiagonal_solve, tube.bidiagonal_solve, tasks.vector_field = saved


def kernel_rows() -> list[dict]:
    rng = np.random.default_rng(0)
    A = jnp.asarray(np.eye(5) + 0.05 * rng.standard_normal((30, 5, 5)))
    Y = jnp.asarray(rng.standard_normal((30, 5, 91)))
    reference = linalg.bidiagonal_solve(A, Y)
    rows = []
    for name, solve in SOLVES.items():
        us = in_loop_us(lambda y, a, f=solve: f(a, y), Y, A)
        err = float(jnp.max(jnp.abs(solve(A, Y) - reference)))
        rows.append(_row("bidiagonal_solve N=30 n=5 c=91", name, us, err))
    params = arm.ArmParams(jnp.asarray(arm.PAPER_LENGTHS))
    x0 = jnp.asarray([0.3, 0.4, 2.0, 1.0, 0.5])
    us_ = 0.1 * jnp.cos(jnp.arange(90.0)).reshape(30, 3)
    xs = rollout(rk4(arm.vector_field, 0.1), x0, us_, params)
    for name, field in FIELDS.items():
        F = rk4(field, 0.1)
        diff = float(jnp.max(jnp.abs(rollout(F, x0, us_, params) - xs)))
        us = in_loop_us(lambda x, u, F=F: rollout(F, x, u, params), x0, us_)
        rows.append(_row("arm RK4 rollout, 30 steps", name, us, diff))
        us = in_loop_us(lambda x, u, F=F: linearize_trajectory(F, x, u, params), xs[:-1], us_)
        rows.append(_row("arm RK4 linearization, 30 stages", name, us))
    return rows


def loop_rows(repeats: int) -> list[dict]:
    problem = bi.make_problem(300, arm.PAPER_HORIZON, bound_samples=2_000)
    x0 = jnp.asarray(problem.task.x0)
    compiled, out = {}, {}
    for solve in SOLVES:
        for field in FIELDS:
            with forms(solve, field):
                setup = tasks.arm_setup(
                    problem.task.reference, horizon=arm.PAPER_HORIZON, bound_samples=2_000
                )
                loop = closed_loop(make_controller("smooth", setup.spec), problem.plant)
                call = (x0, problem.w, setup.params)
                compiled[solve, field] = (loop.lower(*call).compile(), call)
            out[solve, field] = jax.block_until_ready(compiled[solve, field][0](*call)).xs
    times = {key: [] for key in compiled}
    for r in range(repeats):
        for key in list(compiled)[:: 1 if r % 2 else -1]:
            fn, call = compiled[key]
            start = time.perf_counter()
            jax.block_until_ready(fn(*call))
            times[key].append(time.perf_counter() - start)
    shipped = out["scan", "elementwise"]
    return [
        _row(
            "smooth-MPC loop, 300 samples",
            f"{solve} + {field}",
            float(np.median(t) * 1e6),
            float(jnp.max(jnp.abs(out[solve, field] - shipped))),
        )
        for (solve, field), t in times.items()
    ]


def _row(kernel, form, us, max_abs_diff=None) -> dict:
    row = {"kernel": kernel, "form": form, "us": us}
    return row if max_abs_diff is None else {**row, "max_abs_diff": max_abs_diff}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cores", default="1", help="as bench.py's (set before JAX starts)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    cores = pin_to_cores(args.cores)
    jax.config.update("jax_enable_x64", True)
    rows = kernel_rows() + loop_rows(args.repeats)
    result = {"machine": machine_info(), "cores": args.cores, "cpu_affinity": cores, "rows": rows}
    table = [
        "| computation | form | median ms | max abs diff to shipped |",
        "|---|---|---|---|",
        *(
            f"| {r['kernel']} | {r['form']} | {r['us'] / 1e3:.4g} | "
            + (f"{r['max_abs_diff']:.2g} |" if "max_abs_diff" in r else "n/a |")
            for r in rows
        ),
    ]
    title = "# Two forms of the same computation on this CPU (float64)"
    note = " Shipped: scan (CPU) and elementwise."
    write_report(args.out, "cpu_forms", result, title, note, table)


if __name__ == "__main__":
    main()
