"""Writing results down: one Markdown table writer, one timing helper, JSON-safe values.

Used by the experiments, the validation, the CLI and the benchmarks, so every table and every
timing in the repository is made the same way. It imports nothing of jaxmpc.
"""

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np

__all__ = ["format_cell", "jsonable", "markdown_table", "time_call", "time_calls", "timing_stats"]

Column = str | tuple[str, str | Callable[[dict], Any]]


def format_cell(value, digits: int = 4) -> str:
    """A table cell: floats to `digits` significant digits, bools as yes/no, None as n/a."""
    if value is None:
        return "n/a"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, float | np.floating):
        value = float(value)
        return "nan" if math.isnan(value) else f"{value:.{digits}g}"
    return str(value)


def markdown_table(rows: Sequence[dict], columns: Sequence[Column] | None = None, digits=4) -> str:
    """A Markdown table of `rows`. `columns`: keys, or `(label, key)` / `(label, fn(row))`
    pairs; default: the keys of the first row. Missing keys print as n/a."""
    if columns is None:
        columns = list(rows[0]) if rows else []
    pairs = [(c, c) if isinstance(c, str) else c for c in columns]

    def cell(row, source):
        value = source(row) if callable(source) else row.get(source)
        return format_cell(value, digits)

    lines = ["| " + " | ".join(label for label, _ in pairs) + " |", "|" + "---|" * len(pairs)]
    lines += ["| " + " | ".join(cell(r, s) for _, s in pairs) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def timing_stats(seconds) -> dict:
    """Median, min and max of a list of run times (s)."""
    ts = np.asarray(seconds, dtype=float)
    return {"median_s": float(np.median(ts)), "min_s": float(ts.min()), "max_s": float(ts.max())}


def time_calls(fn, args_list: Sequence[tuple], repeats: int = 20) -> dict:
    """Time a jitted `fn` on each argument tuple of `args_list`, `repeats` rounds.

    With a `jax.jit` function (it has `.lower`), compilation is done ahead of time and reported
    apart as `compile_s`, then `first_run_s` is the first call; otherwise `compile_s` is the
    first call (compile included). Every call is blocked on. Returns the timing statistics,
    `repeats`, `calls`, and `out`: the first call's output."""
    start = time.perf_counter()
    run = fn.lower(*args_list[0]).compile() if hasattr(fn, "lower") else fn
    compiled_s = time.perf_counter() - start
    start = time.perf_counter()
    out = jax.block_until_ready(run(*args_list[0]))
    first_s = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        for args in args_list:
            start = time.perf_counter()
            jax.block_until_ready(run(*args))
            runs.append(time.perf_counter() - start)
    ahead = hasattr(fn, "lower")
    result = {
        "compile_s": compiled_s if ahead else first_s,
        "first_run_s": first_s,
        **timing_stats(runs),
        "repeats": repeats,
        "calls": len(runs),
    }
    return {**result, "out": out}


def time_call(fn, *args, repeats: int = 20) -> dict:
    """`time_calls(fn, [args], repeats)` without the output: compile and run times (s)."""
    result = time_calls(fn, [args], repeats)
    result.pop("out")
    return result


def jsonable(value):
    """`value` with arrays and numpy scalars turned into Python lists and numbers."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray | jax.Array):
        return jsonable(np.asarray(value).tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value
