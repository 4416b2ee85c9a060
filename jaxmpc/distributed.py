"""Spreading batched work over devices, and over processes, with JAX's own sharding machinery.

Every batched computation in jaxmpc (Monte Carlo closed loops, tube validation, batched
solves) maps a function over a leading sample axis. `shard_batched` jits such a function with
that axis split over a 1-D `jax.sharding.Mesh` (`NamedSharding(mesh, P("samples"))`) and the
other arguments replicated; XLA's SPMD partitioner then runs each device's share locally, with
no communication (samples are independent). Results equal the single-device run sample by
sample: the same program runs on each shard (tested on 4 CPU devices with
`XLA_FLAGS=--xla_force_host_platform_device_count=4`).

Several processes (`jaxmpc.multiprocess`: `initialize()` first, from the environment): the
mesh holds every process's devices (`jax.devices()`); `rows_array` builds a split batch of
which each process computes only its own devices' rows; `map_shards` reduces each process's
rows where they are; `gather` hands every process the whole result. `python -m
jaxmpc.multiprocess --processes N -- CMD` (or `python -m jaxmpc.distributed ...`, the same)
runs `CMD` as `N` processes on this machine (`multiprocess.launch`). See docs/distributed.md.
"""

import itertools
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import codegen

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

    Each device runs `fn` on its own rows (`jax.shard_map`), so nothing is communicated: a
    batched rule that looks across its batch (the compacting loop of `jaxmpc.compacting`, a
    sort and a gather over the batch) sees that device's rows only (jitted with the batch
    split instead, XLA's partitioner made such a pass communicate).

    The batch size must be a multiple of the number of devices (`pad_to_multiple` helps).
    Where `mesh` spans several processes, a batched argument is either already split over it
    (`rows_array`) or the same whole batch in every process (each keeps its own rows).
    """
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    whole = NamedSharding(mesh, PartitionSpec())
    specs = tuple(PartitionSpec(AXIS) if b else PartitionSpec() for b in batched)
    local = jax.shard_map(
        fn, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(AXIS), check_vma=False
    )
    in_shardings = tuple(split if b else whole for b in batched)
    jitted = codegen.jit(local, in_shardings=in_shardings, out_shardings=split)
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
        if not split.is_fully_addressable:
            args = [_to_split(a, split) if b else a for a, b in zip(args, batched, strict=True)]
        return jitted(*args)

    return call


def _to_split(tree, split: NamedSharding):
    """`tree`'s leaves split by `split` across processes; a leaf that is not yet (the same
    whole batch in every process) gives each process its own rows."""

    def one(leaf):
        if _split_over_processes(leaf):
            return leaf
        whole = np.asarray(leaf)
        return jax.make_array_from_callback(whole.shape, split, lambda index: whole[index])

    return jax.tree.map(one, tree)


def pad_to_multiple(tree, multiple: int):
    """Repeat the last row of every leaf so the leading axis is a multiple of `multiple`;
    returns `(padded, original_size)`."""
    size = jax.tree.leaves(tree)[0].shape[0]
    extra = (-size) % multiple
    if extra == 0:
        return tree, size
    return jax.tree.map(lambda a: np.concatenate([a, np.repeat(a[-1:], extra, 0)]), tree), size


def resolve_mesh(devices=None) -> Mesh | None:
    """The mesh a batched entry point runs on: `sample_mesh(devices)`, or for `devices=None`
    none (the default device) in one process and every process's devices when several run
    (else each process would repeat the whole batch)."""
    if devices is None and jax.process_count() == 1:
        return None
    return sample_mesh(devices)


def rows_array(mesh: Mesh, shape: tuple, make_rows: Callable) -> jax.Array:
    """The `shape` array, its rows split over `mesh`, whose rows `make_rows(rows: (n,) int)
    -> (n, *shape[1:])` computes: each process calls it for its own devices' rows only, so
    the whole array is never built in one place."""
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    rows = np.arange(shape[0])
    return jax.make_array_from_callback(
        tuple(shape), split, lambda index: np.asarray(make_rows(rows[index[0]]))
    )


def _split_over_processes(leaf) -> bool:
    return isinstance(leaf, jax.Array) and not leaf.is_fully_addressable


def map_shards(fn: Callable, tree):
    """`fn(rows)` on this process's rows of `tree` (leaves split along their leading axis
    the same way, as `shard_batched` returns them): `fn` takes a tree of NumPy arrays with a
    leading `n` and returns one whose leaves have a leading `n` too. Where `tree` spans
    several processes, `fn` runs once per local device and the results are arrays split the
    same way (for `gather`); else it runs once, on the whole of `tree`."""
    leaves, treedef = jax.tree.flatten(tree)
    if not any(_split_over_processes(leaf) for leaf in leaves):
        return fn(jax.tree.map(np.asarray, tree))
    first = leaves[0]
    by_device = [{s.device: s.data for s in leaf.addressable_shards} for leaf in leaves]
    outputs = {}
    for device in first.sharding.addressable_devices:
        local = treedef.unflatten([np.asarray(shards[device]) for shards in by_device])
        outputs[device] = jax.tree.flatten(fn(local))
    out_def = next(iter(outputs.values()))[1]
    size = first.shape[0]

    def assemble(k):
        pieces = {d: leaves_[k] for d, (leaves_, _) in outputs.items()}
        shape = (size, *np.shape(next(iter(pieces.values())))[1:])
        arrays = [jax.device_put(np.asarray(p), d) for d, p in pieces.items()]
        return jax.make_array_from_single_device_arrays(shape, first.sharding, arrays)

    return out_def.unflatten([assemble(k) for k in range(out_def.num_leaves)])


_BARRIERS = itertools.count(1)


def _wait_for_every_process(timeout_s: float = 3600.0) -> None:
    """Hold here until every process arrives (the coordination service's barrier). On CPU a
    gloo collective gives the others 30 s to join it (`Gloo context initialization failed:
    DEADLINE_EXCEEDED`), less than one process's compile or chunk may run ahead."""
    from jax._src import distributed as runtime  # the client has no public face in JAX 0.10

    client = runtime.global_state.client
    if client is not None:
        client.wait_at_barrier(f"jaxmpc-gather-{next(_BARRIERS)}", int(timeout_s * 1e3))


def gather(tree):
    """Every leaf of `tree` as a NumPy array of its whole value, on every process (leaves
    split over several processes are all-gathered, `multihost_utils.process_allgather`, once
    every process has got here). Every process must call it, in the same order."""
    from jax.experimental import multihost_utils

    if not any(_split_over_processes(leaf) for leaf in jax.tree.leaves(tree)):
        return jax.tree.map(np.asarray, tree)
    _wait_for_every_process()

    def whole(leaf):
        if _split_over_processes(leaf):
            return np.asarray(multihost_utils.process_allgather(leaf, tiled=True))
        return np.asarray(leaf)

    return jax.tree.map(whole, tree)


if __name__ == "__main__":
    import sys

    from .multiprocess import main

    sys.exit(main())
