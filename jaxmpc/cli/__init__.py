"""Every command line of jaxmpc: `jaxmpc demo | run | montecarlo | realtime | bench | validate |
faults | mjx` (and `python -m jaxmpc.validation`, which is `jaxmpc validate`).

The CLI is an application, so it chooses the precision, and this is the one place that does:
float64 unless `--float32` (the validation, the fault campaign and the MJX runs always use
float64). The command bodies are in `jaxmpc.cli.commands`.

Several processes: every command first joins the processes the environment describes
(`jaxmpc.multiprocess.initialize`: JAX's variables, SLURM's or Open MPI's; nothing for one).
`montecarlo` and `validate` then split their episodes over every process's devices and
process 0 alone prints and writes the results; `--processes N [--devices-per-process K]`
starts the `N` processes on this machine itself (`multiprocess.launch`).
"""

import argparse
import contextlib
import os
import sys
import traceback

from .. import codegen

CONTROLLER_HELP = "ideal | time-triggered | smooth"
_FLOAT64_ONLY = ("validate", "faults", "mjx")


def _configure(args) -> str:
    import jax

    from .. import compile_cache, multiprocess

    layout = multiprocess.initialize()
    wanted = getattr(args, "processes", 1)
    if wanted > 1 and layout.processes != wanted:
        raise SystemExit(
            f"error: --processes {wanted}, but the environment describes {layout.processes} "
            f"process(es) ({layout.source})"
        )
    float32 = getattr(args, "float32", False) and args.command not in _FLOAT64_ONLY
    jax.config.update("jax_enable_x64", not float32)
    if not args.no_compile_cache:
        compile_cache.enable()
    if args.codegen is not None:  # the environment: processes started from here inherit it
        os.environ["JAXMPC_CODEGEN"] = args.codegen
    return "float32" if float32 else "float64"


def _common(p):
    p.add_argument("--steps", type=int, default=300, help="closed-loop samples (0.1 s each)")
    p.add_argument("--seed", type=int, default=0, help="disturbance seed")
    p.add_argument(
        "--eta1", type=float, default=0.001, help="disturbance bound ||w||_2 <= eta1 per sample"
    )
    p.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats of each loop")


def _layout_options(p):
    p.add_argument(
        "--processes",
        type=int,
        default=1,
        help="run as this many JAX processes on this machine (jaxmpc.multiprocess.launch)",
    )
    p.add_argument(
        "--devices-per-process",
        type=int,
        default=None,
        help="with --processes: CPU devices of each process",
    )


def _add_paper_commands(sub):
    demo = sub.add_parser("demo", help="both tasks, all three controllers: figures and tables")
    demo.add_argument("--out", default="out", help="output folder (default: out)")
    demo.add_argument(
        "--seeds", type=int, default=20, help="disturbance seeds for the statistics (0: none)"
    )
    _common(demo)
    demo.set_defaults(func="cmd_demo")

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
        default="robust",
        choices=("robust", "paper", "none"),
        help="constraint tightening of the smooth MPC",
    )
    run.add_argument(
        "--disturbance",
        default="uniform_ball",
        choices=("uniform_ball", "sphere", "constant", "bang_bang", "zero"),
    )
    run.add_argument("--out", default=None, help="write the figure to this folder")
    _common(run)
    run.set_defaults(func="cmd_run")


def _add_study_commands(sub):
    mc = sub.add_parser(
        "montecarlo",
        help="constraint satisfaction of the smooth MPC over many disturbed episodes (vmapped)",
    )
    mc.add_argument("task", choices=("reaching", "tracking"))
    mc.add_argument("--samples", type=int, default=1000)
    mc.add_argument(
        "--tubes", nargs="+", default=["robust", "paper"], choices=("robust", "paper", "none")
    )
    mc.add_argument(
        "--disturbance",
        default="sphere",
        choices=("uniform_ball", "sphere", "constant", "bang_bang"),
    )
    mc.add_argument("--out", default=None)
    mc.add_argument("--chunk", type=int, default=250, help="episodes per batched run")
    mc.add_argument(
        "--devices",
        type=int,
        default=None,
        help="devices to split each chunk over (default: all of every process's)",
    )
    _layout_options(mc)
    _common(mc)
    mc.set_defaults(func="cmd_montecarlo")

    rt = sub.add_parser(
        "realtime",
        help="delays measured from this machine's solve times at "
        "fast sampling rates, and their effect on the reaching task",
    )
    rt.add_argument(
        "--deltas-ms", type=float, nargs="+", default=[1.0, 2.0, 5.0, 10.0], help="sampling (ms)"
    )
    rt.add_argument("--seconds", type=float, default=3.0, help="simulated time per run")
    rt.add_argument("--out", default=None)
    _common(rt)
    rt.set_defaults(func="cmd_realtime")

    bench = sub.add_parser(
        "bench",
        help="run benchmarks/bench.py (source checkout); arguments after 'bench' are passed on",
    )
    bench.add_argument("bench_args", nargs=argparse.REMAINDER)
    bench.set_defaults(func="cmd_bench", steps=1)


def _add_validation_commands(sub):
    val = sub.add_parser("validate", help="Monte Carlo validation of the tubes (verdict table)")
    val.add_argument("--out", required=True, help="directory for verdict.json / verdict.md")
    val.add_argument("--full", action="store_true", help="the full sizes (GPU)")
    val.add_argument("--eta-1", type=float, default=1e-3)
    val.add_argument("--plan", default="reaching", choices=("reaching", "random"))
    val.add_argument("--seed", type=int, default=0)
    val.add_argument("--no-closed-loop", action="store_true")
    _layout_options(val)
    val.set_defaults(func="cmd_validate", steps=1)

    faults = sub.add_parser("faults", help="closed-loop fault campaign (smooth MPC, arm)")
    faults.add_argument("--episodes", type=int, default=10_000)
    faults.add_argument("--steps", type=int, default=20)
    faults.add_argument("--horizon", type=int, default=10)
    faults.add_argument("--seed", type=int, default=0)
    faults.add_argument("--batch", type=int, default=250)
    faults.add_argument("--out", default=None, help="also write the JSON counts here")
    faults.set_defaults(func="cmd_faults")

    mjx = sub.add_parser("mjx", help="MJX closed loops: both arms, tasks, controllers, eta scan")
    mjx.add_argument("--out", default="benchmarks/results")
    mjx.add_argument("--steps", type=int, default=300)
    mjx.add_argument("--arms", nargs="+", default=["paper", "ur5"], choices=("paper", "ur5"))
    mjx.add_argument("--tasks", nargs="+", default=["reaching", "tracking"])
    mjx.add_argument("--etas", type=float, nargs="+", default=[1e-3, 2e-3, 3e-3, 4e-3, 5e-3, 6e-3])
    mjx.add_argument("--seed", type=int, default=0)
    mjx.set_defaults(func="cmd_mjx")


class _Version(argparse.Action):
    """`jaxmpc --version`: the version and whether the native CPU kernels are in use (and
    why not), from `jaxmpc.native.status()`; computed only when asked (it imports JAX)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, **kw):
        super().__init__(option_strings, dest, nargs=0, default=default, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        import jaxmpc

        s = jaxmpc.native.status()
        native = f"loaded ({s.path})" if s.loaded else f"not in use: {s.reason}"
        print(f"jaxmpc {jaxmpc.__version__}\nnative kernels: {native}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    """The `jaxmpc` argument parser (every subcommand)."""
    parser = argparse.ArgumentParser(
        prog="jaxmpc", description="Robust tube-based delay-free MPC: the paper's experiments."
    )
    parser.add_argument(
        "--version", action=_Version, help="the version and the native kernels' status"
    )
    parser.add_argument(
        "--codegen",
        choices=codegen.MODES,
        default=None,
        help="how XLA compiles the closed loops on a CPU (default: $JAXMPC_CODEGEN or xla; "
        "fast: a first result 2-4x sooner, runs 1.7-2.3x longer; jaxmpc.codegen)",
    )
    parser.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not use JAX's persistent compilation cache (default: on, in "
        "$JAXMPC_COMPILE_CACHE or ~/.cache/jaxmpc/jax; jaxmpc.compile_cache)",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_paper_commands(sub)
    _add_study_commands(sub)
    _add_validation_commands(sub)
    return parser


def main(argv=None) -> int:
    """Parse `argv` (default `sys.argv[1:]`), set the precision, run the command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.steps < 1:
        print("error: --steps must be >= 1", file=sys.stderr)
        return 2
    if getattr(args, "processes", 1) < 1:
        print("error: --processes must be >= 1", file=sys.stderr)
        return 2
    if getattr(args, "processes", 1) > 1 and "JAX_PROCESS_ID" not in os.environ:
        return _launch(argv, args)
    args.precision = _configure(args)
    import jax

    from ..progress import compile_progress
    from . import commands

    # Every command reports its long compiles (its own messages say what it runs).
    progress = contextlib.nullcontext() if getattr(args, "quiet", False) else compile_progress()
    if jax.process_count() == 1:
        with progress:
            return getattr(commands, args.func)(args)
    try:
        with progress:
            return getattr(commands, args.func)(args)
    except Exception:
        # Exit now: at a normal exit JAX would wait for the other processes, which may be
        # waiting for this one (the launcher, or their heartbeat timeout, stops them).
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)


def _launch(argv, args) -> int:
    """`jaxmpc ... --processes N`: the same command line as `N` processes on this machine."""
    from ..multiprocess import launch

    entry = "import sys; from jaxmpc.cli import main; sys.exit(main(sys.argv[1:]))"
    return launch([sys.executable, "-c", entry, *argv], args.processes, args.devices_per_process)


if __name__ == "__main__":
    sys.exit(main())
