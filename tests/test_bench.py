"""The benchmark's correctness stage at a tiny size (no timing asserted)."""

import importlib.util
import os
import sys

import pytest
from _refs import require

require("clarabel")
require("osqp")
require("daqp")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_bench():
    path = os.path.join(ROOT, "benchmarks", "bench.py")
    spec = importlib.util.spec_from_file_location("jaxmpc_bench", path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, os.path.dirname(path))
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow  # compiles the smooth closed loop (~30-60 s on 2 cores)
def test_correctness_stage_agrees_with_clarabel_and_osqp():
    bench = _load_bench()
    corr = bench.correctness_stage(horizon=10, instances=3, bound_samples=2_000)
    rows = {r["solver"]: r for r in corr.rows}
    assert len(corr.instances) == 3 and len(corr.qps) == 3
    assert corr.qps[0]["H"].shape == (30, 30)
    jax_row = rows["jaxmpc"]
    assert jax_row["reference"].startswith("clarabel")
    assert jax_row["agree"] and jax_row["max_du"] <= bench.AGREE_TOL
    # jaxmpc's one-call OCP 2 reproduces the plans the smooth controller stored.
    assert jax_row["replay_max_du"] <= 1e-9
    for peer in ("clarabel", "osqp"):
        assert rows[peer]["agree"], rows[peer]
    assert rows["daqp"]["agree"], rows["daqp"]


def test_batch_sizes():
    _load_bench()
    import bench_scaling as scaling

    assert scaling.batch_sizes(1024, quick=True) == [1, 32, 1024]
    assert scaling.batch_sizes(64, quick=False) == [1, 4, 16, 64]
    assert scaling.batch_sizes(100, quick=False)[-1] == 100
