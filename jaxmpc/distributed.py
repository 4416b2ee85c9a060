"""Spreading batched work over devices with JAX's own sharding machinery.

Every batched computation in jaxmpc (Monte Carlo closed loops, tube validation, batched
solves) maps a function over a leading sample axis. `shard_batched` jits such a function with
that axis split over a 1-D `jax.sharding.Mesh` (`NamedSharding(mesh, P("samples"))`) and the
other arguments replicated; XLA's SPMD partitioner then runs each device's share locally, with
no communication (samples are independent). Results equal the single-device run sample by
sample: the same program runs on each shard (tested on 4 CPU devices with
`XLA_FLAGS=--xla_force_host_platform_device_count=4`).

Several hosts: call `jax.distributed.initialize(coordinator_address, num_processes,
process_id)` in every process before anything else, then build the mesh from `jax.devices()`
(all hosts' devices); each process passes its local rows through
`jax.make_array_from_process_local_data(sharding, local_rows)`. See docs/distributed.md.
"""

from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "samples"


def sample_mesh(devices: int | Sequence | Mesh | None = None) -> Mesh:
    """A 1-D mesh over `devices`: a count (the first `n` of `jax.devices()`), a list of
    devices, an existing mesh (returned as is) or `None` (all devices)."""
    if isinstance(devices, Mesh):
        return devices
    available = jax.devices()
    if devices is None:
        chosen = available
    elif isinstance(devices, int):
        if not 1 <= devices <= len(available):
            raise ValueError(
                f"devices must be between 1 and {len(available)} (jax.devices()), got {devices}"
            )
        chosen = available[:devices]
    else:
        chosen = list(devices)
        if not chosen:
            raise ValueError("devices must not be empty")
    return Mesh(np.asarray(chosen), (AXIS,))


def shard_batched(fn: Callable, mesh: Mesh, batched: Sequence[bool]) -> Callable:
    """Jit `fn(*args)` with the leading axis of the arguments flagged in `batched` split over
    `mesh` and the rest replicated; outputs stay split along their leading axis.

    The batch size must be a multiple of the number of devices (`pad_to_multiple` helps).
    """
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    whole = NamedSharding(mesh, PartitionSpec())
    in_shardings = tuple(split if b else whole for b in batched)
    jitted = jax.jit(fn, in_shardings=in_shardings, out_shardings=split)
    devices = mesh.devices.size

    def call(*args):
        for arg, b in zip(args, batched, strict=True):
            if b:
                size = jax.tree.leaves(arg)[0].shape[0]
                if size % devices:
                    raise ValueError(
                        f"batch size {size} is not a multiple of the {devices} devices; "
                        "pad it (distributed.pad_to_multiple)"
                    )
        return jitted(*args)

    return call


def pad_to_multiple(tree, multiple: int):
    """Repeat the last row of every leaf so the leading axis is a multiple of `multiple`;
    returns `(padded, original_size)`."""
    size = jax.tree.leaves(tree)[0].shape[0]
    extra = (-size) % multiple
    if extra == 0:
        return tree, size
    return jax.tree.map(lambda a: np.concatenate([a, np.repeat(a[-1:], extra, 0)]), tree), size
