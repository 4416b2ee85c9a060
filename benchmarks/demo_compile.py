"""How much of `jaxmpc demo` is compiling, with the persistent compile cache cold and warm
(issue 26, acceptance 4).

    python benchmarks/demo_compile.py [--cache DIR] [--out DIR]

Runs `jaxmpc demo` twice, each in a fresh process, with the persistent compile cache in
`--cache` (emptied first, so the first run is cold and the second finds every program the
first stored), and sums JAX's own compile events (`jax.monitoring`) over each run: tracing,
lowering, XLA compilation (cache loads included) and the cache's load time. Writes
DIR/demo_compile.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE]

EVENTS = {
    "trace_s": "/jax/core/compile/jaxpr_trace_duration",
    "lower_s": "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "xla_compile_s": "/jax/core/compile/backend_compile_duration",
    "cache_load_s": "/jax/compilation_cache/cache_retrieval_time_sec",
}

# One demo in this child process, its compile events summed (printed as one JSON line).
CHILD = """
import collections, json, sys, time
import jax.monitoring
totals = collections.Counter()
jax.monitoring.register_event_duration_secs_listener(
    lambda name, seconds, **_: totals.update({name: seconds}))
from jaxmpc.cli import main
start = time.perf_counter()
main(["demo", "--out", sys.argv[1], "--quiet"])
print("EVENTS " + json.dumps({"wall_s": time.perf_counter() - start, **totals}))
"""


def run_demo(cache: str, out: str) -> dict:
    """One demo in a fresh process: its wall time and compile events (seconds)."""
    env = {**os.environ, "JAXMPC_COMPILE_CACHE": cache}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, out], env=env, capture_output=True, text=True, check=True
    )
    line = next(s for s in proc.stdout.splitlines() if s.startswith("EVENTS "))
    events = json.loads(line.removeprefix("EVENTS "))
    row = {"wall_s": events["wall_s"]}
    row.update({key: events.get(name, 0.0) for key, name in EVENTS.items()})
    row["xla_share"] = row["xla_compile_s"] / row["wall_s"]
    row["trace_lower_share"] = (row["trace_s"] + row["lower_s"]) / row["wall_s"]
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "jaxmpc-demo-cc"))
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    args = parser.parse_args(argv)
    from bench import machine_info

    shutil.rmtree(args.cache, ignore_errors=True)
    rows = []
    with tempfile.TemporaryDirectory() as figures:
        for run in ("cold", "warm"):
            rows.append({"run": run, **run_demo(args.cache, os.path.join(figures, run))})
            print(json.dumps(rows[-1]), flush=True)
    meta = {"machine": machine_info(), "argv": sys.argv[1:]}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "demo_compile.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=2)
    head = list(rows[0])
    lines = [
        "# `jaxmpc demo`: time spent compiling, persistent cache cold then warm",
        "",
        f"Machine: {meta['machine'].get('processor', '?')}, {os.cpu_count()} cores, CPU, "
        f"float64. Command: `python benchmarks/demo_compile.py {' '.join(sys.argv[1:])}`. "
        "Seconds summed from `jax.monitoring` over each run (`xla_compile_s` includes the "
        "cache's loads, `cache_load_s`); shares of the run's wall time.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        cells = [f"{v:.3g}" if isinstance(v, float) else str(v) for v in row.values()]
        lines.append("| " + " | ".join(cells) + " |")
    with open(os.path.join(args.out, "demo_compile.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
