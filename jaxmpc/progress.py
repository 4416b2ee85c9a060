"""Progress for long work: a line per compiled program, and every `k` samples of a closed loop.

    with jaxmpc.compile_progress():          # "compiled simulate in 12.3 s" on stderr
        traj = jax.jit(loop)(params, ws)
    traj = jaxmpc.simulate(controller, plant, x0, ws, params, progress=50)  # every 50 samples

Compiles are seen through `jax.monitoring` (XLA's backend compile event, with the jitted
function's name); the loop's samples through `jax.debug.callback` inside the `scan` (under
`vmap` the callback runs once per batch member). Nothing here changes a result.
"""

import contextlib
import sys
import time
from collections.abc import Callable

import jax

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


def stderr_report(message: str) -> None:
    """The default `report`: `message` on stderr, flushed."""
    print(message, file=sys.stderr, flush=True)


@contextlib.contextmanager
def compile_progress(report: Callable[[str], None] = stderr_report, min_seconds: float = 0.5):
    """Within the block, `report` one line per XLA compile of at least `min_seconds` (its
    function's name and duration); removed on exit."""
    start = time.perf_counter()

    def listener(event, duration, **fields):
        if event == COMPILE_EVENT and duration >= min_seconds:
            name = fields.get("fun_name", "a program")
            elapsed = time.perf_counter() - start
            report(f"[{elapsed:6.1f} s] compiled {name} in {duration:.1f} s")

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def sample_callback(progress, total: int):
    """`tick(t)` for a traced sample index `t` (inside a `scan` body): calls back every
    `progress` samples (an int `k >= 1`: a line `"sample t/T"` on stderr; or a callable
    `(t, total)` called every sample); `None` for `progress=None`."""
    if progress is None:
        return None
    if callable(progress):
        every, report = 1, progress
    elif isinstance(progress, int) and not isinstance(progress, bool) and progress >= 1:
        every = progress

        def report(t, total):
            stderr_report(f"sample {t}/{total}")
    else:
        raise TypeError(
            f"progress: expected None, an int >= 1 (samples between lines) or a callable "
            f"(t, total), got {progress!r}"
        )

    def host(t):
        report(int(t) + 1, total)

    def tick(t):
        due = ((t + 1) % every == 0) | (t + 1 == total)
        jax.lax.cond(due, lambda: jax.debug.callback(host, t), lambda: None)

    return tick
