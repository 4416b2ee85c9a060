"""The native kernels' thread pool (`jaxmpc.native.threads`, ``src/thread_pool.h``): a vmapped
batch spread over threads gives the serial loop's results bit for bit, whatever the number of
threads, also with several submitters at once."""

import os
import subprocess
import sys
import textwrap
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_qp
from test_native import qp_solve_call, random_ocp

from jaxmpc import native
from jaxmpc.ocp import condense_kernel, condense_xla

pytestmark = [
    pytest.mark.xdist_group("test_native"),
    pytest.mark.skipif(not native.available(), reason="jaxmpc.native not built"),
]

REPEATS = 10
TOL, MAX_ITER = 1e-9, 50  # max_iter: 2 (m + n) + 10, as jaxmpc.solve_qp sets it


@pytest.fixture(autouse=True)
def default_threads():
    """Every test leaves the pool at its default size."""
    yield
    native.set_threads(None)


def random_qps(B, n=12, m=8, seed=0):
    """`test_qp.random_qps` (strictly convex, equality rows, one-sided rows, infinite variable
    bounds) in the kernel's layout: H (B, n, n), g (B, n), C (B, m, n), lo, hi (B, m + n)."""
    d = test_qp.random_qps(B, seed=seed, n=n, m=m)
    lo, hi = np.concatenate([d["l"], d["lb"]], 1), np.concatenate([d["u"], d["ub"]], 1)
    return tuple(jnp.asarray(x) for x in (d["H"], d["g"], d["C"], lo, hi))


def kernel_call(H, g, C, lo, hi, max_iter=MAX_ITER):
    """One raw call of the dual active-set kernel (`test_native.qp_solve_call`, stages 1)."""
    return qp_solve_call(H, g, C, lo, hi, TOL, max_iter)


solve_one = jax.jit(kernel_call)
solve_batch = jax.jit(jax.vmap(kernel_call))


def bits(x):
    """The bytes of an array (bit-identical: NaN and -0.0 included)."""
    x = np.ascontiguousarray(np.asarray(x))
    return x.dtype.str, x.shape, x.tobytes()


def assert_bit_identical(a, b, what=""):
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        assert bits(x) == bits(y), f"{what}: output {k} differs"


def test_dual_active_set_batch_is_bit_identical_across_threads():
    """64 QPs through the vmapped kernel with 1, 2 and 3 threads (uneven chunks at 3), and each
    alone: the same bits everywhere (z, y, act_lo, act_hi, residuals, status, iterations)."""
    qps = random_qps(64)
    outs = {}
    for t in (1, 2, 3):
        native.set_threads(t)
        assert native.threads() == t
        outs[t] = [np.asarray(x) for x in solve_batch(*qps)]
        for _ in range(REPEATS):  # the chunks overlap in time on some of the calls at least
            assert_bit_identical(outs[t], solve_batch(*qps), f"{t} threads, again")
    assert_bit_identical(outs[1], outs[2], "2 threads vs 1")
    assert_bit_identical(outs[1], outs[3], "3 threads vs 1")
    # The problems are solved (the comparison is not between failures) ...
    assert np.all(outs[1][5] == 0), outs[1][5]  # QPStatus.SOLVED
    assert np.all(outs[1][6] > 0)
    # ... and each one's bits are those of its unbatched solve.
    native.set_threads(3)
    for b in range(64):
        alone = solve_one(*(x[b] for x in qps))
        assert_bit_identical([o[b] for o in outs[1]], alone, f"problem {b} alone")
    # Batches smaller than a chunk a thread, and of one problem.
    for B in (1, 5):
        small = tuple(x[:B] for x in qps)
        got = solve_batch(*small)
        assert_bit_identical([o[:B] for o in outs[1]], got, f"batch of {B}")


def test_larger_problems_are_bit_identical_across_threads():
    """32 QPs of n = 48, m = 32 (long enough solves that the threads' chunks run at the same
    time), with 1 and 2 threads, a few times: the same bits."""
    qps = random_qps(32, n=48, m=32, seed=3)
    call = jax.jit(jax.vmap(lambda *a: kernel_call(*a, max_iter=2 * (32 + 48) + 10)))
    native.set_threads(1)
    serial = [np.asarray(x) for x in call(*qps)]
    assert np.all(serial[5] == 0), serial[5]
    native.set_threads(2)
    for _ in range(3):
        assert_bit_identical(serial, call(*qps), "n = 48: 2 threads vs 1")


ROWS = (0, 2, 3)
condense_batch = jax.jit(jax.vmap(lambda o: condense_kernel(o, ROWS)))


def ocp_batch(B, seed):
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda *x: jnp.stack(x), *[random_ocp(rng, 10, 4, 2) for _ in range(B)])


def test_condense_batch_is_bit_identical_across_threads():
    """16 OCPs through the vmapped condense kernel with 1 and 2 threads: the same bits, and
    condense_xla's QPs to 1e-10."""
    batch = ocp_batch(16, seed=1)
    outs = {}
    for t in (1, 2):
        native.set_threads(t)
        outs[t] = [np.asarray(x) for x in condense_batch(batch)]
    assert_bit_identical(outs[1], outs[2], "condense: 2 threads vs 1")
    ref = jax.jit(jax.vmap(lambda o: condense_xla(o, ROWS)))(batch)
    for name, x, y in zip(ref._fields, outs[1], ref, strict=True):
        y = np.asarray(y)
        err = np.max(np.abs(x - y)) / max(1.0, np.max(np.abs(y)))
        assert err <= 1e-10, f"{name}: relative difference {err:.2e}"


def test_set_threads_validates_and_restores_the_default():
    default = native.threads()
    env = os.environ.get("JAXMPC_NATIVE_THREADS", "")
    expected = int(env) if env.isdigit() and int(env) >= 1 else len(os.sched_getaffinity(0))
    assert default == expected
    for bad in (0, -1):
        with pytest.raises(ValueError, match="n must be >= 1"):
            native.set_threads(bad)
    with pytest.raises(TypeError):
        native.set_threads(1.5)
    assert native.threads() == default  # a rejected value changes nothing
    native.set_threads(default + 3)
    assert native.threads() == default + 3
    native.set_threads(None)
    assert native.threads() == default


ENV_SCRIPT = textwrap.dedent(
    """
    import os, sys
    from jaxmpc import native
    mode = sys.argv[1]
    if mode == "off":
        assert native.threads() == 0
        try:
            native.set_threads(2)
        except RuntimeError as error:
            assert native.status().reason in str(error), error
        else:
            raise AssertionError("no RuntimeError")
    else:
        expected = int(mode) if mode.isdigit() else len(os.sched_getaffinity(0))
        assert native.threads() == expected, (native.threads(), expected)
        native.set_threads(1)
        assert native.threads() == 1
        native.set_threads(None)
        assert native.threads() == expected
    print("ENV OK")
    """
)


@pytest.mark.parametrize("value", ["3", "7", "zero", "off"])
def test_threads_from_the_environment(value):
    """JAXMPC_NATIVE_THREADS=n is the default (an invalid value is ignored: the affinity's
    size); with the kernels off, threads() is 0 and set_threads names the reason."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("JAXMPC_NATIVE_LIBRARY", None)
    if value == "off":
        env["JAXMPC_NATIVE"] = "0"
    else:
        env["JAXMPC_NATIVE_THREADS"] = value
    done = subprocess.run(
        [sys.executable, "-c", ENV_SCRIPT, value],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "ENV OK" in done.stdout


def test_concurrent_submitters():
    """Two Python threads run the jitted vmapped kernels on different batches at once, 20 times
    each (XLA calls the handlers from two threads; the pool takes chunks of both): every result
    is the serial one, and both finish."""
    work = [(random_qps(40, seed=10), ocp_batch(8, seed=11)), (random_qps(64, seed=12), None)]
    native.set_threads(1)  # the serial loop, on the calling thread
    serial = []
    for qps, ocps in work:
        out = [np.asarray(x) for x in solve_batch(*qps)]
        cond = None if ocps is None else [np.asarray(x) for x in condense_batch(ocps)]
        serial.append((out, cond))
    native.set_threads(3)
    barrier = threading.Barrier(2, timeout=60)
    errors = []

    def submit(k):
        qps, ocps = work[k]
        try:
            for _ in range(20):
                barrier.wait()
                out = solve_batch(*qps)
                cond = None if ocps is None else condense_batch(ocps)
                assert_bit_identical(serial[k][0], out, f"thread {k}")
                if cond is not None:
                    assert_bit_identical(serial[k][1], cond, f"thread {k} condense")
        except BaseException as error:  # noqa: BLE001 - reported by the main thread
            errors.append(error)
            barrier.abort()

    threads = [threading.Thread(target=submit, args=(k,), daemon=True) for k in range(2)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 60
    for t in threads:
        t.join(timeout=max(0.0, deadline - time.monotonic()))
    assert not any(t.is_alive() for t in threads), "a submitter did not finish (deadlock?)"
    assert not errors, errors
