"""Building and loading `jaxmpc.native` where it cannot work: no compiler, a truncated
library, a library without the kernels, many threads at once. Each case must leave jaxmpc on
its pure-JAX path with a reason (`jaxmpc.native.status()`), never an exception."""

import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from jaxmpc.native import library

ROOT = Path(__file__).resolve().parents[1]


def _run(args, **kwargs):
    return subprocess.run(args, capture_output=True, text=True, timeout=600, **kwargs)


def _copy_tree(dest: Path) -> None:
    """The repository's files (tracked and untracked, not ignored: no built library)."""
    listed = _run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT
    ).stdout.split("\0")
    for name in filter(None, listed):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


@pytest.mark.slow
def test_build_without_a_compiler(tmp_path):
    """`setup.py build_ext` with no working compiler: exits 0, builds nothing, says why; the
    copy then imports, reports not built, and `solve_qp` still solves on the pure-JAX path."""
    _copy_tree(tmp_path)
    assert not list((tmp_path / "jaxmpc/native").glob("_kernels*"))
    env = {**os.environ, "CC": "false", "CXX": "false"}
    built = _run([sys.executable, "setup.py", "build_ext", "--inplace"], cwd=tmp_path, env=env)
    assert built.returncode == 0, built.stderr[-3000:]
    assert not list((tmp_path / "jaxmpc/native").glob("_kernels*"))
    assert "jaxmpc.native: the C++ kernels failed to build" in built.stderr
    assert "the portable build serves alone" not in built.stderr  # it failed too
    script = textwrap.dedent(
        f"""
        import jax
        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        import jaxmpc
        assert jaxmpc.__file__.startswith({str(tmp_path)!r}), jaxmpc.__file__
        s = jaxmpc.native.status()
        assert s.built is False and s.loaded is False and s.reason, s
        assert not jaxmpc.native.available()
        qp = jaxmpc.QP(H=jnp.eye(2), g=jnp.array([1.0, -1.0]), C=jnp.ones((1, 2)),
                       l=jnp.array([-1.0]), u=jnp.array([0.5]), lb=-jnp.ones(2), ub=jnp.ones(2))
        sol = jaxmpc.solve_qp(qp)
        assert int(sol.status) == int(jaxmpc.QPStatus.SOLVED), sol.status
        assert abs(float(sol.z[0]) + 1.0) < 1e-6 and abs(float(sol.z[1]) - 1.0) < 1e-6, sol.z
        print("REASON", s.reason)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "JAX_PLATFORMS": "cpu"}
    env.pop("JAXMPC_NATIVE_LIBRARY", None)
    env.pop("JAXMPC_NATIVE", None)  # the reason must be the missing build, not the switch
    done = _run([sys.executable, "-c", script], cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "REASON not built" in done.stdout


@pytest.fixture
def fresh_loader(monkeypatch):
    """A loader that loads again (and afterwards the state it had: the registered kernels
    of this process are not registered a second time)."""
    state, counts = library._state, dict(library.registrations)
    library._state = None
    monkeypatch.delenv("JAXMPC_NATIVE", raising=False)  # the cases below set their own
    yield monkeypatch
    library._state = state
    library.registrations.clear()
    library.registrations.update(counts)


def test_truncated_library_is_a_warning(tmp_path, fresh_loader):
    bad = tmp_path / "_kernels.so"
    bad.write_bytes(b"\x7fELF" + bytes(range(256)) * 4)  # an ELF magic, then garbage
    fresh_loader.setenv("JAXMPC_NATIVE_LIBRARY", str(bad))
    with pytest.warns(RuntimeWarning, match="could not load") as caught:
        assert not library.available()
        assert not library.available(np.float32)
    assert len(caught) == 1  # one warning, not one per call
    s = library.status()
    assert s.built and not s.loaded and s.enabled and s.path == str(bad)
    assert "OSError" in s.reason


def test_library_without_the_kernels_is_a_warning(fresh_loader):
    """A loadable shared library that lacks the symbols (here: Python's own _ctypes)."""
    import _ctypes

    other = _ctypes.__file__
    fresh_loader.setenv("JAXMPC_NATIVE_LIBRARY", other)
    with pytest.warns(RuntimeWarning, match="jaxmpc_condense_f32"):
        assert not library.available()
    assert "AttributeError" in library.status().reason


def test_missing_library_and_switched_off(tmp_path, fresh_loader):
    fresh_loader.setenv("JAXMPC_NATIVE_LIBRARY", str(tmp_path / "none.so"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # absent: no warning, a reason
        assert not library.available()
    s = library.status()
    assert not s.built and not s.loaded and "does not exist" in s.reason
    library._state = None
    fresh_loader.setenv("JAXMPC_NATIVE", "0")
    s = library.status()
    assert not s.loaded and not s.enabled and s.reason == "JAXMPC_NATIVE=0"


V3_LINE = "flags\t\t: fpu sse4_2 popcnt avx avx2 bmi1 bmi2 f16c fma abm movbe xsave\n"


def test_cpu_level_from_the_flags():
    assert library.cpu_supports_v3("processor\t: 0\n" + V3_LINE)
    assert not library.cpu_supports_v3(V3_LINE.replace(" fma", ""))  # no FMA: portable build
    assert not library.cpu_supports_v3(V3_LINE.replace(" movbe", ""))
    assert not library.cpu_supports_v3("processor\t: 0\n")  # no flags line (not Linux x86)


def test_the_fast_build_only_where_the_cpu_has_it(monkeypatch):
    """`_kernels_v3` (x86-64-v3) is chosen only on a CPU with its features; else `_kernels`."""
    monkeypatch.delenv("JAXMPC_NATIVE_LIBRARY", raising=False)
    fast = library._module_file("jaxmpc.native._kernels_v3")
    portable = library._module_file("jaxmpc.native._kernels")
    if portable is None:
        pytest.skip("no native build here")
    monkeypatch.setattr(library, "cpu_supports_v3", lambda: False)
    assert library._library_paths() == [portable]
    monkeypatch.setattr(library, "cpu_supports_v3", lambda: True)
    assert library._library_paths() == ([fast] if fast else []) + [portable]


def test_every_built_library_has_every_kernel():
    """Each library the build left (portable and v3) exports every symbol the loader needs:
    a build that linked without some kernels would otherwise only show as skipped tests on a
    CPU that loads the other one."""
    built = sorted((ROOT / "jaxmpc/native").glob("_kernels*.so")) + sorted(
        (ROOT / "jaxmpc/native").glob("_kernels*.pyd")
    )
    if not built:
        pytest.skip("no native build here")
    for path in built:
        symbols, *pool = library._open(str(path))
        assert len(symbols) == 2 * len(library._KERNELS) and len(pool) == 3, path


BROKEN_V3 = textwrap.dedent(
    """
    import _ctypes
    import warnings
    from jaxmpc.native import library
    portable = library._module_file("jaxmpc.native._kernels")
    real = library._module_file
    library._module_file = lambda name: _ctypes.__file__ if name.endswith("_v3") else real(name)
    library.cpu_supports_v3 = lambda: True
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = library.status()
    assert s.loaded and s.path == portable and s.reason == "", s
    assert library.threads() >= 1
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "could not load" in messages[0], messages
    assert "jaxmpc_condense_f32" in messages[0] and "loaded " + portable in messages[0], messages
    print("FALLBACK OK")
    """
)


def test_a_broken_fast_build_falls_back_to_the_portable_one():
    """A v3 library without the kernels (here: Python's own _ctypes in its place, a fresh
    process): the portable build is loaded, with one warning naming what failed."""
    if library._module_file("jaxmpc.native._kernels") is None:
        pytest.skip("no native build here")
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("JAXMPC_NATIVE_LIBRARY", None)
    env.pop("JAXMPC_NATIVE", None)
    done = _run([sys.executable, "-c", BROKEN_V3], cwd=ROOT, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "FALLBACK OK" in done.stdout


THREADS = textwrap.dedent(
    """
    import threading
    from jaxmpc import native
    from jaxmpc.native import library
    barrier = threading.Barrier(8)
    results = []

    def ask():
        barrier.wait()
        results.append(native.available())

    threads = [threading.Thread(target=ask) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [True] * 8, results
    assert native.status().loaded
    print(sorted(library.registrations.items()))
    assert len(library.registrations) == 2 * len(library._KERNELS), library.registrations
    assert set(library.registrations.values()) == {1}, library.registrations
    print("THREADS OK")
    """
)


def test_threads_register_each_kernel_once():
    """8 threads ask at once (a fresh process): each FFI target is registered once."""
    if not library.available():
        pytest.skip("jaxmpc.native is not built here")
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("JAXMPC_NATIVE_LIBRARY", None)
    env.pop("JAXMPC_NATIVE", None)  # the reason must be the missing build, not the switch
    done = _run([sys.executable, "-c", THREADS], cwd=ROOT, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "THREADS OK" in done.stdout
