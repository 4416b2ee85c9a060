"""Command line: `jaxmpc demo`, `jaxmpc run`, `jaxmpc montecarlo`.

The CLI is an application, so it chooses the precision: float64 unless `--float32`.
"""

import argparse
import json
import sys
import time
from pathlib import Path

CONTROLLER_HELP = "ideal | time-triggered | smooth"


def _progress(quiet):
    start = time.perf_counter()

    def report(message):
        if not quiet:
            print(f"[{time.perf_counter() - start:6.1f} s] {message}", file=sys.stderr, flush=True)

    return report


def _configure(args):
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    return "float32" if args.float32 else "float64"


def _write_tables(out: Path, name: str, rows: list[dict], title: str):
    (out / f"{name}.json").write_text(json.dumps(rows, indent=2))
    keys = list(rows[0])
    lines = [f"# {title}", "", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for row in rows:
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()]
        lines.append("| " + " | ".join(cells) + " |")
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")


def cmd_demo(args):
    from .experiments.paper import CONTROLLERS, run_task, table_one
    from .experiments.plots import task_figure

    dtype = _configure(args)
    report = _progress(args.quiet)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    loops, rows, figures, timing_rows = {}, [], [], []
    for task_name in ("reaching", "tracking"):
        runs, task, setup = run_task(
            task_name,
            CONTROLLERS,
            steps=args.steps,
            seed=args.seed,
            eta_1=args.eta1,
            loops=loops,
            progress=report,
            repeats=args.repeats,
        )
        figures.append(task_figure(runs, task, setup, out / f"{task_name}.png"))
        for run in runs:
            rows.append(
                {
                    "task": task_name,
                    "controller": run.controller,
                    "delay": run.delay,
                    **run.metrics,
                    "per_solve_ms": 1e3 * run.timing["per_solve_s"],
                    "whole_run_s": run.timing["whole_run_s"],
                    "compile_s": run.timing["compile_s"],
                }
            )
        if task_name == "reaching":
            timing_rows = table_one(runs)
    _write_tables(
        out,
        "metrics",
        rows,
        f"Closed-loop metrics ({dtype}, eta_1={args.eta1}, "
        f"seed={args.seed}, {args.steps} samples of 0.1 s)",
    )
    _write_tables(
        out,
        "table_one",
        timing_rows,
        "Table I: the paper (i9-9900, MATLAB) and ours (this machine, jitted JAX, reaching task)",
    )
    report("done")
    print(f"precision: {dtype}")
    for row in rows:
        print(
            f"{row['task']:9s} {row['controller']:15s} cost {row['accumulated_cost']:9.3f}  "
            f"final error {row['final_position_error']:.2e} m  "
            f"rmse {row['tracking_rmse']:.3f} m  violations {row['state_violation_samples']}"
        )
    print(
        "wrote:",
        *figures,
        out / "metrics.md",
        out / "metrics.json",
        out / "table_one.md",
        sep="\n  ",
    )
    return 0


def cmd_run(args):
    from .experiments.paper import run_task
    from .experiments.plots import task_figure

    dtype = _configure(args)
    report = _progress(args.quiet)
    delay = None if args.delay in (None, "paper") else args.delay
    if delay == "measured":
        delay = _measured_delay(args, report)
    elif delay is not None:
        delay = int(delay)
    runs, task, setup = run_task(
        args.task,
        (args.controller,),
        delays=None if delay is None else {args.controller: delay},
        tube=args.tube,
        steps=args.steps,
        seed=args.seed,
        eta_1=args.eta1,
        disturbance=args.disturbance,
        progress=report,
        repeats=args.repeats,
    )
    run = runs[0]
    print(f"precision: {dtype}; controller {args.controller} with delay {run.delay} samples")
    print(json.dumps({**run.metrics, **run.timing}, indent=2))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        print("wrote", task_figure(runs, task, setup, out / f"{args.task}-{args.controller}.png"))
    return 0


def _measured_delay(args, report):
    from .experiments.realtime import measured_delay

    m, seconds = measured_delay(args.controller, args.task, args.steps)
    report(f"measured solve time {1e3 * seconds:.2f} ms -> delay {m} samples at 0.1 s")
    return m


def cmd_montecarlo(args):
    from .experiments.montecarlo import constraint_monte_carlo

    dtype = _configure(args)
    report = _progress(args.quiet)
    rows = []
    for tube in args.tubes:
        report(f"{args.task}: smooth MPC, {tube} tube, {args.samples} episodes")
        rows.append(
            constraint_monte_carlo(
                args.task, tube, args.samples, args.steps, args.eta1, args.disturbance, args.seed
            )
        )
    print(f"precision: {dtype}")
    print(json.dumps(rows, indent=2))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write_tables(out, f"montecarlo-{args.task}", rows, "Monte Carlo constraint check")
    return 0


def cmd_realtime(args):
    from .experiments.realtime import realtime_study

    dtype = _configure(args)
    report = _progress(args.quiet)
    rows = realtime_study(
        tuple(d / 1e3 for d in args.deltas_ms), args.seconds, args.seed, args.eta1, progress=report
    )
    print(f"precision: {dtype}")
    print(json.dumps(rows, indent=2))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write_tables(
            out,
            "realtime",
            rows,
            "Real-time mode: delays from this machine's solve "
            f"times, reaching task over {args.seconds} s",
        )
    return 0


def cmd_bench(args):
    import runpy

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench.py"
    if not script.exists():
        print(
            f"error: {script} not found (jaxmpc bench runs from a source checkout)", file=sys.stderr
        )
        return 2
    sys.argv = [str(script), *args.bench_args]
    runpy.run_path(str(script), run_name="__main__")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxmpc", description="Robust tube-based delay-free MPC: the paper's experiments."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p):
        p.add_argument("--steps", type=int, default=300, help="closed-loop samples (0.1 s each)")
        p.add_argument("--seed", type=int, default=0, help="disturbance seed")
        p.add_argument(
            "--eta1", type=float, default=0.001, help="disturbance bound ||w||_2 <= eta1 per sample"
        )
        p.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
        p.add_argument("--quiet", action="store_true", help="no progress messages")
        p.add_argument("--repeats", type=int, default=3, help="timed repeats of each loop")

    demo = sub.add_parser("demo", help="both tasks, all three controllers: figures and tables")
    demo.add_argument("--out", default="out", help="output folder (default: out)")
    common(demo)
    demo.set_defaults(func=cmd_demo)

    run = sub.add_parser("run", help="one task with one controller")
    run.add_argument("task", choices=("reaching", "tracking"))
    run.add_argument(
        "--controller",
        default="smooth",
        choices=("ideal", "time-triggered", "smooth"),
        help=CONTROLLER_HELP,
    )
    run.add_argument(
        "--delay",
        default=None,
        help="delay in samples; 'paper' (28 time-triggered, 3 smooth) or 'measured' "
        "(from this machine's solve time at delta = 0.1 s)",
    )
    run.add_argument(
        "--tube",
        default="certified",
        choices=("certified", "paper", "none"),
        help="constraint tightening of the smooth MPC",
    )
    run.add_argument(
        "--disturbance",
        default="uniform_ball",
        choices=("uniform_ball", "sphere", "constant", "bang_bang", "zero"),
    )
    run.add_argument("--out", default=None, help="write the figure to this folder")
    common(run)
    run.set_defaults(func=cmd_run)

    mc = sub.add_parser(
        "montecarlo",
        help="constraint satisfaction of the smooth MPC over many disturbed episodes (vmapped)",
    )
    mc.add_argument("task", choices=("reaching", "tracking"))
    mc.add_argument("--samples", type=int, default=1000)
    mc.add_argument(
        "--tubes", nargs="+", default=["certified", "paper"], choices=("certified", "paper", "none")
    )
    mc.add_argument(
        "--disturbance",
        default="sphere",
        choices=("uniform_ball", "sphere", "constant", "bang_bang"),
    )
    mc.add_argument("--out", default=None)
    common(mc)
    mc.set_defaults(func=cmd_montecarlo)

    rt = sub.add_parser(
        "realtime",
        help="delays measured from this machine's solve times at "
        "fast sampling rates, and their effect on the reaching task",
    )
    rt.add_argument(
        "--deltas-ms",
        type=float,
        nargs="+",
        default=[1.0, 2.0, 5.0, 10.0],
        help="sampling intervals in ms",
    )
    rt.add_argument("--seconds", type=float, default=3.0, help="simulated time per run")
    rt.add_argument("--out", default=None)
    common(rt)
    rt.set_defaults(func=cmd_realtime)

    bench = sub.add_parser(
        "bench",
        help="run benchmarks/bench.py (source checkout); arguments after 'bench' are passed on",
    )
    bench.add_argument("bench_args", nargs=argparse.REMAINDER)
    bench.set_defaults(func=cmd_bench, steps=1)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command != "bench" and args.steps < 1:
        print("error: --steps must be >= 1", file=sys.stderr)
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
