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


def _batch_peers():
    """`benchmarks/peers/batch_qp.py` (the peers of `benchmarks/gpu_qp.py`)."""
    _load_bench()
    from peers import batch_qp

    return batch_qp


def _peer_qps(B):
    import numpy as np
    from test_qp import KEYS, clarabel_solve, ocp_qps

    d = ocp_qps(B, seed=7, N=6)
    ref = np.stack([clarabel_solve(*(d[k][b] for k in KEYS)) for b in range(B)])
    return {k: np.asarray(d[k], np.float64) for k in KEYS}, ref


def _accepted(qps, z, y):
    import jax
    import jax.numpy as jnp

    from jaxmpc.solvers import QP, accept, floor_tol, is_convex

    def one(*a):
        qp = QP(*a[:7])
        return accept(qp, a[7], a[8], floor_tol(1e-9, a[7].dtype), is_convex(qp.H)).ok

    keys = ("H", "g", "C", "l", "u", "lb", "ub")
    args = [jnp.asarray(qps[k]) for k in keys] + [jnp.asarray(z), jnp.asarray(y)]
    return jax.device_get(jax.vmap(one)(*args))


def test_daqp_pool_matches_clarabel():
    """The DAQP pool (2 workers, one workspace each, cold starts) on arm-shaped QPs: the
    answers of Clarabel at 1e-13, DAQP's multipliers in jaxmpc's order and sign (the
    acceptance test passes with them), each QP once and in place."""
    import numpy as np

    peers = _batch_peers()
    qps, ref = _peer_qps(5)
    out = peers.daqp_pool(qps, workers=2, chunk=2)
    assert out["workers"] == 2 and np.all(out["flag"] == 1)
    np.testing.assert_allclose(out["z"], ref, atol=1e-7)
    assert np.all(_accepted(qps, out["z"], out["y"]))
    with pytest.raises(ValueError, match="workers"):
        peers.daqp_pool(qps, workers=0)


def test_qpax_peer_matches_clarabel():
    """qpax's interior point method (15 iterations, float64) vmapped over the same QPs."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxmpc.solvers import QP

    require("qpax")
    peers = _batch_peers()
    qps, ref = _peer_qps(3)
    keys = ("H", "g", "C", "l", "u", "lb", "ub")
    data = QP(*(jnp.asarray(qps[k]) for k in keys))
    z, y, _, iters = jax.jit(jax.vmap(lambda q: peers.qpax_solve(q, 1e-9, 15)))(data)
    np.testing.assert_allclose(np.asarray(z), ref, atol=1e-6)
    assert np.all(_accepted(qps, z, y))


@pytest.mark.slow  # compiles the OCP-2 pipeline with ADMM, the IPM and qpax (~2 min on 2 cores)
def test_gpu_qp_script_end_to_end(tmp_path):
    """`benchmarks/gpu_qp.py` at a tiny size with both peers: every case runs and writes its
    row; the float64 answers of ADMM, the IPM, DAQP and qpax agree (DAQP is C code of its own)."""
    import json

    import jax

    require("qpax")
    _load_bench()
    import gpu_qp

    precision = jax.config.jax_default_matmul_precision
    try:
        gpu_qp.main(
            "--batches 4 --ref-batch 4 --repeats 0 --variants --peer-batch 4 "
            f"--daqp-workers 1 --out {tmp_path}".split()
        )
    finally:
        jax.config.update("jax_default_matmul_precision", precision)
    written = json.loads((tmp_path / "gpu_qp-cpu.json").read_text())
    rows = {r["case"]: r for r in written["rows"]}
    assert set(rows) == {
        "admm_f32_b4",
        "daqp_pool_w1",
        "qpax_f32",
        "qpax_f64",
        "admm_f64",
        "ipm_f64",
    }, rows
    assert written["meta"]["versions"]["daqp"] and written["meta"]["versions"]["qpax"]
    for name, row in rows.items():
        assert row["solved_fraction"] == 1.0, (name, row)
    for name in ("daqp_pool_w1", "qpax_f64", "admm_f64"):
        assert rows[name]["max_du_vs_ipm_f64"] <= 1e-6, (name, rows[name])
    for name in ("admm_f32_b4", "qpax_f32"):
        assert rows[name]["max_du_vs_ipm_f64"] <= 1e-2, (name, rows[name])
    assert "vs_daqp" in rows["admm_f64"]
