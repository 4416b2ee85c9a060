"""The bodies of the `jaxmpc` commands (the parser and the precision switch: `jaxmpc.cli`).

Each `cmd_*` takes the parsed arguments (with `args.precision`, "float32" or "float64", already
in force), prints its results and writes its files; it returns the process exit code.
"""

import json
import sys
import time
from pathlib import Path

from ..report import markdown_table


def progress_printer(quiet: bool):
    """A `report(message)` that prints elapsed seconds and `message` to stderr (unless quiet)."""
    start = time.perf_counter()

    def report(message):
        if not quiet:
            print(f"[{time.perf_counter() - start:6.1f} s] {message}", file=sys.stderr, flush=True)

    return report


def _write_tables(out: Path, name: str, rows: list[dict], title: str):
    (out / f"{name}.json").write_text(json.dumps(rows, indent=2))
    (out / f"{name}.md").write_text(f"# {title}\n\n" + markdown_table(rows))


def cmd_demo(args):
    from ..experiments import seeds
    from ..experiments.animation import animate_task
    from ..experiments.paper import CONTROLLERS, run_task, table_one
    from ..experiments.plots import task_figure
    from ..experiments.realtime import solve_seconds

    dtype = args.precision
    report = progress_printer(args.quiet)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    loops, rows, figures, timing_rows, seed_rows = {}, [], [], [], []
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
        report(f"{task_name}: animation")
        figures.append(animate_task(runs, task, setup, out / f"{task_name}.gif"))
        for run in runs:
            rows.append(
                {
                    "task": task_name,
                    "controller": run.controller,
                    "delay": run.delay,
                    **run.metrics,
                    "solve_statuses": ", ".join(
                        f"{name} {count}"
                        for name, count in seeds.status_counts(run.trajectory.info).items()
                    ),
                    "tube": seeds.tube_basis(run.trajectory.info),
                    "per_solve_ms": 1e3 * run.timing["per_solve_s"],
                    "whole_run_s": run.timing["whole_run_s"],
                    "compile_s": run.timing["compile_s"],
                }
            )
        if task_name == "reaching":
            report("reaching: single solves, timed alone")
            ocp1 = solve_seconds("time-triggered", setup, task, probes=4, repeats=3)
            single = {"ideal": ocp1, "time-triggered": ocp1}  # the same OCP 1 solve
            single["smooth"] = solve_seconds("smooth", setup, task, probes=4, repeats=3)
            timing_rows = table_one(runs, single)
        if args.seeds > 0:
            seed_rows += seeds.seed_statistics(
                task_name,
                CONTROLLERS,
                args.seeds,
                args.steps,
                args.eta1,
                loops=loops,
                progress=report,
            )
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
    if seed_rows:
        (out / "seeds.json").write_text(json.dumps(seed_rows, indent=2))
        title = (
            f"# Closed-loop metrics over {args.seeds} disturbance seeds ({dtype}, "
            f"eta_1={args.eta1}, {args.steps} samples): mean +- std [min, max]\n\n"
        )
        (out / "seeds.md").write_text(
            title + markdown_table(seeds.statistics_table_rows(seed_rows))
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
        *([out / "seeds.md"] if seed_rows else []),
        sep="\n  ",
    )
    return 0


def cmd_run(args):
    from ..experiments.paper import run_task
    from ..experiments.plots import task_figure

    dtype = args.precision
    report = progress_printer(args.quiet)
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
    from ..experiments.realtime import measured_delay

    m, seconds = measured_delay(args.controller, args.task, args.steps)
    report(f"measured solve time {1e3 * seconds:.2f} ms -> delay {m} samples at 0.1 s")
    return m


def _is_lead() -> bool:
    """Process 0 of several (or the only one): the one that prints and writes results."""
    import jax

    return jax.process_index() == 0


def cmd_montecarlo(args):
    from ..experiments.montecarlo import constraint_monte_carlo

    dtype = args.precision
    lead = _is_lead()
    report = progress_printer(args.quiet or not lead)
    devices = args.devices
    if devices is None:
        import jax

        count = len(jax.devices())  # every process's
        devices = None if count == 1 else count  # one: the plain (unsharded) loop
    rows = []
    for tube in args.tubes:
        report(
            f"{args.task}: smooth MPC, {tube} tube, {args.samples} episodes on "
            f"{devices or 1} device(s)"
        )
        rows.append(
            constraint_monte_carlo(
                args.task,
                tube,
                args.samples,
                args.steps,
                args.eta1,
                args.disturbance,
                args.seed,
                chunk=args.chunk,
                devices=devices,
                progress=lambda done, seconds: report(f"  {done} episodes in {seconds:.1f} s"),
            )
        )
    if not lead:
        return 0
    print(f"precision: {dtype}")
    print(json.dumps(rows, indent=2))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write_tables(out, f"montecarlo-{args.task}", rows, "Monte Carlo constraint check")
    return 0


def cmd_realtime(args):
    from ..experiments.realtime import realtime_study

    dtype = args.precision
    report = progress_printer(args.quiet)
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

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "bench.py"
    if not script.exists():
        print(
            f"error: {script} not found (jaxmpc bench runs from a source checkout)", file=sys.stderr
        )
        return 2
    sys.argv = [str(script), *args.bench_args]
    runpy.run_path(str(script), run_name="__main__")
    return 0


def cmd_faults(args):
    from ..experiments.faults import fault_campaign

    counts = fault_campaign(
        args.episodes,
        args.steps,
        args.horizon,
        args.seed,
        args.batch,
        progress=lambda n, t: print(f"{n} episodes, {t['nonfinite_inputs']} nan", flush=True),
    )
    text = json.dumps(
        {"args": {k: v for k, v in vars(args).items() if k != "func"}, "counts": counts},
        indent=1,
        default=str,
    )
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


def cmd_mjx(args):
    from ..experiments.mjx import run_mjx_experiments

    run_mjx_experiments(args.out, args.steps, args.arms, args.tasks, args.etas, args.seed)
    return 0


def cmd_validate(args):
    from ..validation.report import to_markdown, verdict_table, write_outputs
    from ..validation.run import Sizes, run_validation

    sizes = Sizes.full() if args.full else Sizes.from_env()
    report = run_validation(sizes, args.eta_1, args.plan, args.seed, not args.no_closed_loop)
    if _is_lead():
        write_outputs(report, args.out)
        print(to_markdown(verdict_table(report)))
    return 0
