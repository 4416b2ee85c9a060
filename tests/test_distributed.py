"""Sharded batches equal the single-device run (4 CPU devices in a subprocess)."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import distributed

SCRIPT = textwrap.dedent(
    """
    import json, jax, numpy as np, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    assert len(jax.devices()) == 4, jax.devices()
    from jaxmpc.arm import tasks
    from jaxmpc.control import time_triggered_mpc
    from jaxmpc.experiments.montecarlo import batched_closed_loop, disturbance_batch
    from jaxmpc.plants.analytic import analytic_arm_plant
    # The cheapest controller to compile; sharding treats every batched loop the same way.
    task = tasks.reaching_task(12, 5)
    setup = tasks.arm_setup(task.reference, horizon=5, bound_samples=500)
    controller, plant = time_triggered_mpc(setup.spec, 2), analytic_arm_plant(0.1)
    ws = disturbance_batch(jax.random.key(3), "sphere", 0.002, 8, 12)
    x0 = jnp.asarray(task.x0)
    single = batched_closed_loop(controller, plant)(x0, ws, setup.params)
    sharded = batched_closed_loop(controller, plant, devices=4)(x0, ws, setup.params)
    shards = {s.device.id for s in sharded.xs.addressable_shards}
    diff = max(float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))
               for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(sharded)))
    print(json.dumps({"devices": len(shards), "max_diff": diff,
                      "rows_per_shard": sharded.xs.addressable_shards[0].data.shape[0]}))
    """
)


@pytest.mark.slow
def test_sharded_closed_loop_equals_single_device():
    env = {
        **os.environ,
        # The suite's code-generation flags (conftest) plus four host devices.
        "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4",
        "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir,
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.2",
    }
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600
    )
    assert out.returncode == 0, out.stderr[-3000:]
    import json

    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == 4 and result["rows_per_shard"] == 2
    assert result["max_diff"] <= 1e-12


def test_shard_batched_checks_batch_size_and_mesh():
    mesh = distributed.sample_mesh(1)
    f = distributed.shard_batched(lambda a, b: a * b, mesh, (True, False))
    np.testing.assert_allclose(f(jnp.arange(3.0), 2.0), [0.0, 2.0, 4.0])
    with pytest.raises(ValueError, match="devices must be between"):
        distributed.sample_mesh(len(jax.devices()) + 1)
    padded, size = distributed.pad_to_multiple(np.arange(5.0)[:, None], 4)
    assert size == 5 and padded.shape == (8, 1) and padded[-1, 0] == 4.0
