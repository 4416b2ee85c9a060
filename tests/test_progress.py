"""Progress output: a line per long compile (`jaxmpc.compile_progress`, from XLA's compile
event) and every `k` samples of a jitted closed loop (`simulate(..., progress=)`, through
`jax.debug.callback`); the trajectory is the same with and without it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpc
from jaxmpc.control.base import Controller


def _plant():
    return jaxmpc.Plant(
        init=lambda x0, p: x0,
        step=lambda x, u, w, p: 0.9 * x + 0.1 * u + w,
        measure=lambda x, p: x,
        params=(),
        nx=1,
        nu=1,
    )


# A controller without an OCP (u = -x): what is tested is the loop's callback, not MPC.
FEEDBACK = Controller("feedback", 0, lambda x0, p: jnp.zeros(()), lambda s, x, p: (-x, s, ()))


def _loop(progress):
    ws = jnp.full((7, 1), 0.01)
    run = lambda ws: jaxmpc.simulate(FEEDBACK, _plant(), jnp.ones(1), ws, (), progress=progress)  # noqa: E731
    return jax.jit(run)(ws)


def test_sample_callback_every_k_and_the_same_trajectory(capsys):
    seen = []
    traj = _loop(lambda t, total: seen.append((t, total)))
    jax.effects_barrier()
    assert seen == [(t, 7) for t in range(1, 8)]
    plain = _loop(None)
    np.testing.assert_array_equal(traj.xs, plain.xs)
    x = 1.0
    for _ in range(7):  # the closed form of the loop, sample by sample
        x = 0.9 * x + 0.1 * (-x) + 0.01
    np.testing.assert_allclose(traj.xs[-1, 0], x, rtol=1e-12)
    capsys.readouterr()
    _loop(3)
    jax.effects_barrier()
    assert capsys.readouterr().err.splitlines() == ["sample 3/7", "sample 6/7", "sample 7/7"]
    for bad in (0, 2.5, True, "10"):
        with pytest.raises(TypeError, match="progress"):
            _loop(bad)


def test_compile_progress_reports_each_new_compile():
    def tripled_sine(x):
        return jnp.sin(x) * 3.0

    x = jnp.ones(5)
    lines = []
    with jaxmpc.compile_progress(lines.append, min_seconds=0.0):
        jax.jit(tripled_sine)(x).block_until_ready()
        jax.jit(tripled_sine)(x).block_until_ready()  # cached: no compile, no line
    jax.jit(lambda x: jnp.cos(x) * 3.0)(x).block_until_ready()  # after the block: no line
    assert len(lines) == 1 and "compiled jit(tripled_sine) in " in lines[0]
