"""The constraint Monte Carlo (`jaxmpc montecarlo`) as several JAX processes on this machine:
episodes/s per layout (processes x CPU devices each), through `jaxmpc.multiprocess.launch`.

    python benchmarks/multiprocess.py [--task reaching] [--steps 100] [--chunk 128]
                                      [--chunks 4] [--layouts 1x1 1x2 2x1] [--out DIR]

Each layout runs one `constraint_monte_carlo` of `chunks` chunks (robust tube, sphere
disturbance, seed 0, float64, every process's devices). The first chunk traces and compiles
the loop; episodes/s is the rate over the others (`progress` times each chunk's end): their
sampling, closed loops, per-episode reductions and gathers. No persistent compilation cache:
with JAX 0.10.2 on CPU a process other than 0 never finds an entry (its topology fingerprint,
hence its cache key, differs from process 0's, which alone writes). The layouts' counts must be
equal (the same seeds give the same episodes whatever the layout). The machine's load average
is recorded beside the rows: other work on the machine slows every layout. Writes
DIR/multiprocess.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(HERE)]

COUNTS = (
    "episodes_with_state_violation",
    "max_state_violation",
    "episodes_with_input_clipped",
    "episodes_with_fallback",
    "episodes_tube_exceeded",
)


def worker(args) -> None:
    """One process of a layout: the Monte Carlo, timed per chunk; process 0 writes the row."""
    from jaxmpc import multiprocess

    layout = multiprocess.initialize()
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxmpc.experiments.montecarlo import constraint_monte_carlo

    devices = len(jax.devices())
    ends = []
    result = constraint_monte_carlo(
        args.task,
        "robust",
        samples=args.chunks * args.chunk,
        steps=args.steps,
        chunk=args.chunk,
        devices=None if devices == 1 else devices,
        progress=lambda done, seconds: ends.append(seconds),
    )
    if jax.process_index() != 0:
        return
    row = {
        "layout": f"{layout.processes}x{len(jax.local_devices())}",
        "processes": layout.processes,
        "devices": devices,
        "episodes": result["episodes"],
        "steps": args.steps,
        "chunk": args.chunk,
        "first_chunk_s": ends[0],
        "chunk_s": [b - a for a, b in zip(ends, ends[1:], strict=False)],
        "episodes_per_s": (args.chunks - 1) * args.chunk / (ends[-1] - ends[0]),
        "seconds": result["seconds"],
        **{k: result[k] for k in COUNTS},
    }
    with open(args.worker, "w") as f:
        json.dump(row, f)


def run_layout(args, layout: str, out_path: str) -> dict:
    from jaxmpc.multiprocess import launch

    processes, devices = (int(n) for n in layout.split("x"))
    command = [sys.executable, os.path.abspath(__file__), "--worker", out_path]
    command += ["--task", args.task, "--steps", str(args.steps), "--chunk", str(args.chunk)]
    command += ["--chunks", str(args.chunks)]
    code = launch(command, processes, devices)
    if code != 0:
        raise SystemExit(f"layout {layout}: the launcher exited with code {code}")
    with open(out_path) as f:
        return json.load(f)


def write_results(args, rows, meta) -> None:
    from jaxmpc.report import markdown_table

    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "multiprocess.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1)
    base = rows[0]["episodes_per_s"]
    machine = meta["machine"]
    lines = [
        f"# Constraint Monte Carlo over processes on the CPU ({args.task}, robust tube, float64)",
        "",
        f"Machine: {machine.get('processor', '?')}, {machine['cpu_count']} cores; jax "
        f"{machine['versions']['jax']}; load average {meta['load_before'][0]:.1f} before, "
        f"{meta['load_after'][0]:.1f} after (1 min); "
        f"`python benchmarks/multiprocess.py {' '.join(meta['argv'])}`.",
        "",
    ]
    columns = [
        ("processes x devices each", "layout"),
        ("episodes x steps", lambda r: f"{r['episodes']} x {r['steps']}"),
        ("chunk", "chunk"),
        ("first chunk s (compiles)", lambda r: f"{r['first_chunk_s']:.1f}"),
        ("later chunks s", lambda r: ", ".join(f"{t:.1f}" for t in r["chunk_s"])),
        ("episodes/s", lambda r: f"{r['episodes_per_s']:.2f}"),
        ("vs 1 x 1", lambda r: f"{r['episodes_per_s'] / base:.2f}"),
        ("state violations", "episodes_with_state_violation"),
        ("fallbacks", "episodes_with_fallback"), ("tube exceeded", "episodes_tube_exceeded"),
    ]  # fmt: skip
    lines.append(markdown_table(rows, columns))
    with open(os.path.join(args.out, "multiprocess.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="reaching")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--chunk", type=int, default=128)
    ap.add_argument("--chunks", type=int, default=4, help="chunks per layout (the first compiles)")
    ap.add_argument("--layouts", nargs="+", default=["1x1", "1x2", "2x1"])
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.chunks < 2:
        ap.error("--chunks must be >= 2 (the first one compiles)")
    if args.worker:
        return worker(args)
    from bench import machine_info

    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for layout in args.layouts:
            rows.append(run_layout(args, layout, os.path.join(tmp, f"{layout}.json")))
            print(json.dumps(rows[-1]), flush=True)
    for row in rows[1:]:
        same = all(math.isclose(row[k] or 0, rows[0][k] or 0, rel_tol=1e-9) for k in COUNTS)
        assert same, f"layout {row['layout']}: counts differ from {rows[0]['layout']}"
    meta = {
        "machine": machine_info(),
        "argv": sys.argv[1:] if argv is None else list(argv),
        "load_before": load_before,
        "load_after": os.getloadavg(),
    }
    write_results(args, rows, meta)


if __name__ == "__main__":
    main()
