"""Sharding the character axis over devices and hosts.

Characters are independent: every leaf of the crowd state and of a command batch has the
character axis ``N`` first (after a leading frame axis ``F`` for :meth:`Crowd.run`), and
the clip library, the parameters and the per-clip tables are shared. So the crowd shards
along ``N`` with no collective per character; the jitted step runs unchanged on sharded
inputs (XLA's SPMD partitioner splits it), and its outputs come back sharded the same
way. The results are identical to one device.

Single host, several devices::

    mesh = make_mesh()                      # every device, axis "chars"
    state = shard_state(crowd.init(), mesh)
    state, frame = crowd.step(state, shard_commands(cmds, mesh))

On one CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (set before JAX
starts) gives two devices to test with; they share the same cores as XLA's own intra-op
threads, so they are for testing, not speed (``benchmarks/sharding.py`` measures it).

Several hosts (multi-controller JAX, ``jax.distributed``): run one process per host, and in
every process, before any other JAX call::

    jax.distributed.initialize(coordinator_address="host0:1234", num_processes=P,
                               process_id=p)   # auto-detected on Slurm, Open MPI, TPU
    mesh = make_mesh()                      # jax.devices() lists every process's devices
    crowd = Crowd(library, N)               # N: the global number of characters
    state = shard_state(local_state, mesh)  # local_state: this process's N / P characters

Every process runs the same calls in the same order with its own slice of the characters
(process ``p`` holds characters ``p·N/P .. (p+1)·N/P - 1``): :func:`shard_state` and
:func:`shard_commands` then take each leaf as this process's rows and assemble the
global arrays with ``jax.make_array_from_process_local_data``. Build ``local_state`` by
slicing an ``init()`` of the global crowd (``tree_map(lambda x: x[lo:hi], state)``) or from
a local ``Crowd(library, N // P).init()``, which is the same arrays. Commands come from
a local crowd of ``N / P`` characters too: ``Crowd(library, N // P).commands(...)``. A
frame's outputs are global arrays; read this process's characters with
``x.addressable_shards``. On CPU, cross-process collectives use gloo
(``jax_cpu_collectives_implementation``); the crowd step needs none per character, only
the while loop over step boundaries reduces its "any character still crossing"
predicate across devices.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "chars"


def make_mesh(devices=None) -> Mesh:
    """A one-axis mesh ``("chars",)`` over ``devices`` (default: every device).

    The axis type is ``Auto`` (sharding propagated by XLA): with ``jax.make_mesh``'s
    default ``Explicit`` axes, the clip-table gathers with sharded indices would need an
    ``out_sharding`` on every lookup.

    Args:
      devices: a sequence of ``jax.Device`` (default ``jax.devices()``, every process's
        devices under ``jax.distributed``).

    Returns:
      A ``jax.sharding.Mesh`` of shape ``(len(devices),)``.

    Raises:
      ValueError: if ``devices`` is empty.
    """
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices: expected at least one device, got an empty sequence")
    return Mesh(np.asarray(devices), (AXIS,), axis_types=(jax.sharding.AxisType.Auto,))


def _check_mesh(mesh) -> int:
    if not isinstance(mesh, Mesh) or AXIS not in mesh.axis_names:
        raise TypeError(f"mesh: expected a jax.sharding.Mesh with an axis {AXIS!r} (see make_mesh), got {mesh!r}")
    return int(mesh.shape[AXIS])


def _put(tree, mesh: Mesh, axis: int, what: str):
    """Shards every leaf of ``tree`` along ``axis`` (the character axis)."""
    n_dev = _check_mesh(mesh)
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves:
        raise ValueError(f"{what}: has no arrays to shard")
    sizes = {np.shape(x)[axis] if np.ndim(x) > axis else None for x in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"{what}: every leaf needs the character axis {axis}; leading sizes {sorted(map(str, sizes))}")
    n = sizes.pop()
    procs = jax.process_count()
    local_devices = n_dev // procs if procs > 1 else n_dev
    if n % local_devices:
        raise ValueError(
            f"{what}: {n} characters{' on this process' if procs > 1 else ''} is not a multiple of "
            f"the mesh's {local_devices} devices{' per process' if procs > 1 else ''}; pad the crowd "
            f"(spare characters cost as much as any other but stay idle)")
    spec = P(*([None] * axis), AXIS)
    sharding = NamedSharding(mesh, spec)
    if procs > 1:
        put = lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x))  # noqa: E731
    else:
        put = lambda x: jax.device_put(x, sharding)  # noqa: E731
    return jax.tree_util.tree_map(put, tree)


def shard_state(state, mesh: Mesh):
    """Places a crowd state with its character axis split over ``mesh``.

    Args:
      state: a :class:`crowdsync.CrowdState` (from :meth:`crowdsync.Crowd.init` or a
        step), every leaf with ``N`` first. Under ``jax.distributed`` (several
        processes): this process's characters only.
      mesh: from :func:`make_mesh`.

    Returns:
      The same pytree, each leaf a global array sharded ``P("chars")``. Steps keep it so.

    Raises:
      TypeError: if ``mesh`` has no ``"chars"`` axis.
      ValueError: if ``N`` is not a multiple of the number of devices (per process).
    """
    return _put(state, mesh, 0, "state")


def shard_commands(commands, mesh: Mesh):
    """Places a command batch with its character axis split over ``mesh``.

    Args:
      commands: a :class:`crowdsync.Commands` from :meth:`crowdsync.Crowd.commands`
        (``reset`` is ``bool[N]``), or a stack of ``F`` of them for
        :meth:`crowdsync.Crowd.run` (``reset`` is ``bool[F, N]``; the frame axis is kept
        whole). Under ``jax.distributed``: this process's characters only.
      mesh: from :func:`make_mesh`.

    Returns:
      The same pytree, sharded along the character axis.

    Raises:
      TypeError, ValueError: as :func:`shard_state`.
    """
    reset = getattr(commands, "reset", None)
    if reset is None or np.ndim(reset) not in (1, 2):
        raise ValueError(f"commands: expected a crowdsync.Commands with reset bool[N] or bool[F, N], got {commands!r:.80}")
    return _put(commands, mesh, np.ndim(reset) - 1, "commands")
