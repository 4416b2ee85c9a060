"""`jaxmpc.compile_cache`: the directory the environment names, and a fresh process that
stores its compiled programs there."""

import os
import subprocess
import sys

import pytest

from jaxmpc import compile_cache


def test_default_dir_follows_the_environment(monkeypatch, tmp_path):
    for off in ("0", "off", "", "No"):
        monkeypatch.setenv("JAXMPC_COMPILE_CACHE", off)
        assert compile_cache.default_dir() is None
    monkeypatch.setenv("JAXMPC_COMPILE_CACHE", str(tmp_path))
    assert compile_cache.default_dir() == str(tmp_path)
    monkeypatch.delenv("JAXMPC_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.default_dir() == str(tmp_path / "jaxmpc" / "jax")


def test_enable_keeps_a_directory_already_set():
    import jax

    assert compile_cache.enable("/nonexistent") == jax.config.jax_compilation_cache_dir
    with pytest.raises(ValueError, match="min_compile_s"):
        compile_cache.enable(min_compile_s=-1.0)


def test_a_fresh_process_writes_its_programs(tmp_path):
    # The default floor stores even this program (milliseconds to compile): a warm demo with
    # a 0.5 s floor still compiled its many small programs.
    code = (
        "import jax, jax.numpy as jnp; from jaxmpc import compile_cache; "
        "print(compile_cache.enable()); "
        "jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((3, 3))).block_until_ready()"
    )
    env = {**os.environ, "JAXMPC_COMPILE_CACHE": str(tmp_path / "c")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(tmp_path / "c")
    assert any((tmp_path / "c").iterdir())
    env["JAXMPC_COMPILE_CACHE"] = "off"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "None"
