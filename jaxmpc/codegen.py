"""How XLA turns the library's own jitted programs into CPU code: the closed loops
(`experiments.paper.closed_loop`, the batched and MJX loops), the fault campaign and tuning.

Three modes (``mode=``, else ``$JAXMPC_CODEGEN``, else ``"xla"``; the CLI's ``--codegen``),
applied as per-program compiler options (`jax.jit`'s ``compiler_options``), never as
process-wide ``XLA_FLAGS``:

* ``"xla"`` (default): XLA's own pipeline, no options.
* ``"legacy"``: XLA's legacy loop-fusion emitters (``xla_cpu_use_fusion_emitters=False``).
* ``"fast"``: those and no LLVM optimization passes (``xla_backend_optimization_level=0``, what
  the test suite compiles with): a first result in seconds, for one episode or a notebook,
  not for throughput.

The paper arm's reaching loops, 300 samples, one core of this 2-core AMD EPYC
(``taskset -c 1 python benchmarks/codegen_modes.py --repeats 10``,
``benchmarks/results/codegen_modes.md``; first call = tracing, lowering, compile and the first
run), in xla / legacy / fast mode: the smooth MPC's first call 17.1 / 11.3 / 4.8 s, its 300
steps 36.5 / 37.5 / 71.1 ms; the ideal MPC's 7.4 / 5.8 / 3.1 s, 519 / 442 / 985 ms; the
time-triggered MPC's 7.1 / 4.5 / 2.3 s, 30 / 31 / 51 ms. Over fresh processes of one mode
(the smooth loop, ``--controllers smooth --modes M --repeats 20``, alternating,
``benchmarks/results/codegen_modes_processes.md``, and the two runs of all modes), the compile
held (xla 15-20 s in 9 processes, legacy 9.1-12.2 s in 8) and the run did not: 300 steps in
36-61 ms (median 39) with xla, 37-59 ms (median 43) with legacy. Legacy's run-time cost is
within this machine's noise, fast's is not. The inputs agree to 4e-14 between modes.

Elsewhere than on a CPU every mode is XLA's defaults. An XLA that no longer knows an option
(they are debug options, not a stable API) gets a warning once and its defaults.
"""

from __future__ import annotations

import functools
import os
import warnings

import jax

MODES = ("xla", "legacy", "fast")
_OPTIONS = {
    "legacy": {"xla_cpu_use_fusion_emitters": False},
    "fast": {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 0},
    "xla": {},
}


def mode_of(mode: str | None = None) -> str:
    """``mode``, or ``$JAXMPC_CODEGEN``, or ``"xla"``; a `ValueError` names the source of any
    other value."""
    chosen = os.environ.get("JAXMPC_CODEGEN", "xla") if mode is None else mode
    if chosen not in MODES:
        where = "JAXMPC_CODEGEN" if mode is None else "mode"
        raise ValueError(f"{where}: expected one of {MODES}, got {chosen!r}")
    return chosen


@functools.cache
def _accepted(mode: str) -> dict | None:
    options = _OPTIONS[mode]
    if not options or jax.default_backend() != "cpu":
        return None
    try:  # one tiny compile per mode and process: does this XLA know the options?
        jax.jit(lambda x: x + 1, compiler_options=options).lower(0.0).compile()
    except Exception as error:  # noqa: BLE001 - any refusal: XLA's defaults
        warnings.warn(
            f"jaxmpc.codegen: XLA refused {options} ({error}); compiling with its defaults",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    return dict(options)


def options(mode: str | None = None) -> dict | None:
    """The compiler options of ``mode`` (`mode_of`) for the default backend: a dict for
    `jax.jit`'s ``compiler_options``, or ``None`` (XLA's defaults)."""
    return _accepted(mode_of(mode))


def jit(fun, *, mode: str | None = None, **kwargs):
    """``jax.jit(fun, **kwargs)`` compiled in ``mode`` (`options`; the mode is read now).

    JAX takes compiler options on top-level programs only: called inside another
    transformation (any argument a tracer: an enclosing `jit`, `grad`, `vmap`), the function
    runs as a plain `jax.jit` of ``fun``, and the outermost program's options apply. Other
    attributes (``lower``, ``trace``, ...) are the top-level jit's."""
    chosen = options(mode)
    top = jax.jit(fun, compiler_options=chosen, **kwargs)
    return top if chosen is None else _TopLevel(top, jax.jit(fun, **kwargs))


class _TopLevel:
    """A jitted function with compiler options at the top level, a plain one when traced."""

    def __init__(self, top, nested):
        functools.update_wrapper(self, top)
        self._top, self._nested = top, nested

    def __call__(self, *args, **kwargs):
        leaves = jax.tree.leaves((args, kwargs))
        traced = any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)
        return (self._nested if traced else self._top)(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._top, name)
