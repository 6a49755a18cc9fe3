"""Training over several devices: the ``mesh=`` of the average model's EM E-step (the same
convention as :func:`jaxgait.synthesize_batch`).

A ``mesh`` is a one-dimensional :class:`jax.sharding.Mesh`, e.g.
``Mesh(jax.devices(), ("data",))``. The E-step's takes are split over its devices
(:func:`map_sum`, :func:`jax.shard_map`): each device accumulates the sufficient statistics of
its takes, then one ``psum`` adds them up (the only communication). The takes are padded to a
multiple of the device count with weight-0 copies, so any number of takes works. Results equal
the one-device ones up to the order of floating-point sums. On several machines start every
process with ``jax.distributed.initialize(...)`` and build the mesh from ``jax.devices()``
(which then lists every host's devices), as for ``synthesize_batch``. On CPU, test with
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` set before JAX is imported.

Not (yet) sharded: adaptive training and ``adapt_all``. Their groups are independent, but
their optimistix fits do not run inside :func:`jax.shard_map` in jax 0.10 (lineax's operator
checks refuse the per-device shardings of their arrays), and with the groups' axis laid out
over a mesh under ``jit`` instead, XLA's partitioning of the fits' nested batched while loops
was seen to deadlock a 4-device CPU mesh.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, PartitionSpec

from .errors import ShapeError

__all__ = ["mesh_axis", "pad_rows", "map_sum"]


def mesh_axis(mesh: Mesh) -> str:
    """The name of ``mesh``'s one axis (a clear error for a mesh of more axes)."""
    if not isinstance(mesh, Mesh):
        raise ShapeError(f"mesh must be a jax.sharding.Mesh, got {type(mesh).__name__}")
    if len(mesh.axis_names) != 1:
        raise ShapeError(f"mesh must be one-dimensional (its axis splits takes or groups); got "
                         f"axes {mesh.axis_names}")
    return mesh.axis_names[0]


def pad_rows(tree, multiple: int):
    """Pad every leaf's leading axis to a multiple of ``multiple`` with copies of row 0."""
    n = jax.tree_util.tree_leaves(tree)[0].shape[0]
    extra = -n % multiple
    if not extra:
        return tree
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[:1], extra, axis=0)]), tree)


def _split(consts):
    import equinox as eqx

    return eqx.partition(consts, eqx.is_array)


def map_sum(fn: Callable, consts, rows, mesh: Mesh):
    """``sum over devices of fn(consts, local_rows)``: ``fn`` returns sums over its rows (e.g.
    sufficient statistics); the result is replicated. ``consts`` (e.g. the model) is passed
    whole to every device (arrays closed over by ``fn`` would carry the mesh's sharding into
    the per-device program). The caller pads ``rows`` so that padding adds nothing (e.g.
    weight-0 takes)."""
    import equinox as eqx

    axis = mesh_axis(mesh)
    dyn, static = _split(consts)

    def local(d, r):
        return jax.tree_util.tree_map(lambda x: jax.lax.psum(x, axis),
                                      fn(eqx.combine(d, static), r))

    return jax.shard_map(local, mesh=mesh, in_specs=(PartitionSpec(), PartitionSpec(axis)),
                         out_specs=PartitionSpec(), check_vma=False)(dyn, rows)
