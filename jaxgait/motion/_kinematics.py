"""Forward kinematics over a static parent tree."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import jax.numpy as jnp
import numpy as np

from .._types import Array, ArrayLike, Float
from ._rotations import expmap_to_matrix


@runtime_checkable
class SkeletonLike(Protocol):
    """What forward kinematics reads of a skeleton (:class:`jaxgait.Skeleton` has it): the
    core FK does not depend on the motion types."""

    parents: tuple[int, ...]
    offsets: ArrayLike
    end_site_parents: tuple[int, ...]
    end_site_offsets: ArrayLike

    @property
    def n_joints(self) -> int: ...

__all__ = [
    "forward_kinematics",
    "world_transforms",
    "world_transforms_numpy",
    "end_site_positions",
    "depth_levels",
    "compose_levels",
    "compose_transforms",
]


def depth_levels(parents: tuple[int, ...]) -> list[np.ndarray]:
    """Joint indices grouped by depth in the tree (roots first); parents come before children."""
    depth = np.zeros(len(parents), dtype=int)
    for j, p in enumerate(parents):
        depth[j] = 0 if p < 0 else depth[p] + 1
    return [np.flatnonzero(depth == d) for d in range(int(depth.max(initial=-1)) + 1)]


def world_transforms(
    parents: tuple[int, ...],
    offsets: Float[ArrayLike, "joints 3"],
    root_positions: Float[ArrayLike, "frames 3"],
    rotations: Float[ArrayLike, "frames joints 3"],
) -> tuple[Float[Array, "frames joints 3 3"], Float[Array, "frames joints 3"]]:
    """World rotation matrices and positions of every joint.

    ``R_w[j] = R_w[parent] @ R(r_j)`` and ``p_w[j] = p_w[parent] + R_w[parent] @ offset_j``; the
    root joint (parent -1) sits at ``root_positions`` (its offset is not added). The loop runs
    over the tree's depth levels (static structure), every level vectorised over joints and
    frames.
    """
    local = expmap_to_matrix(jnp.asarray(rotations))  # (T, J, 3, 3)
    # The rotations' dtype wins (a float64 numpy skeleton must not promote float32 motion).
    return compose_transforms(parents, local, offsets, root_positions, jnp)


def compose_transforms(parents, local, offsets, root_positions, xp):
    """World transforms from local rotation matrices ``local`` (T, J, 3, 3), with the array
    module ``xp`` (``jax.numpy`` under jit, ``numpy`` for host-side float64 work): every joint
    of :func:`compose_levels` (the one composition of the library's forward kinematics: jitted,
    host numpy, the synthetic walker, the renderers, the feet of the root rebuild), as
    `(T, J, 3, 3)` rotations and `(T, J, 3)` positions."""
    offsets = xp.asarray(offsets, local.dtype)
    root_positions = xp.asarray(root_positions, local.dtype)

    def entries(level):
        sub = local[:, level]
        return tuple(tuple(sub[..., i, k] for k in range(3)) for i in range(3))

    levels = compose_levels(parents, entries, offsets,
                            tuple(root_positions[:, c] for c in range(3)), xp)
    rots = [xp.stack([xp.stack(row, axis=-1) for row in rot], axis=-2) for _, rot, _ in levels]
    poss = [xp.stack(pos, axis=-1) for _, _, pos in levels]
    order = np.argsort(np.concatenate([lv for lv, _, _ in levels]))
    return xp.concatenate(rots, axis=1)[:, order], xp.concatenate(poss, axis=1)[:, order]


def compose_levels(parents, local_entries, offsets, root, xp, *, joints=None, barrier=None):
    """The one composition of the library's forward kinematics, level by level over the tree.

    ``R_w[j] = R_w[parent] @ R_j`` and ``p_w[j] = p_w[parent] + R_w[parent] @ offset_j``, written
    entry by entry: a rotation is a 3 x 3 nested tuple of arrays, a position a 3-tuple, each of
    shape ``(..., n)`` with ``n`` the joints of one depth level in the last axis, so every
    operation is elementwise over frames (and walks, under vmap) and joints; no small matrix axis
    is ever minor (measured in benchmarks/README.md, bench_synthesis item 1: the matrix-shaped
    form cost more than MLPG in a vmapped batch).

    **Arguments:**

    - `parents`: the static parent tuple (parents before children).
    - `local_entries(level)`: the local rotations of the joints ``level`` (a numpy index array)
      as a 3 x 3 nested tuple of ``(..., len(level))`` arrays.
    - `offsets`: `(joints, 3)` bone offsets (an array of ``xp``).
    - `root`: 3-tuple of ``(...)`` arrays, the root position (``None``: the origin).
    - `xp`: ``jax.numpy`` or ``numpy``.
    - `joints`: compute only these joints and their ancestors (default: every joint).
    - `barrier`: a function applied to each level's stacked entries (e.g.
      ``lax.optimization_barrier``: computed once, not re-fused into every descendant).

    **Returns:** a list of ``(level, rot, pos)`` per depth level, roots first.
    """
    parents = tuple(int(p) for p in parents)
    keep = np.ones(len(parents), bool)
    if joints is not None:
        keep[:] = False
        for j in joints:
            while j >= 0 and not keep[j]:
                keep[j] = True
                j = parents[j]
    out = []
    where = {}
    for d, level in enumerate(depth_levels(parents)):
        level = level[keep[level]]
        if len(level) == 0:
            break
        local = local_entries(level)
        if d == 0:
            rot = local
            shape = local[0][0].shape
            if root is None:
                pos = tuple(xp.zeros(shape, local[0][0].dtype) for _ in range(3))
            else:
                pos = tuple(xp.broadcast_to(xp.asarray(c)[..., None], shape) for c in root)
        else:
            prev_level, prot, ppos = out[-1]
            idx = np.array([where[parents[j]] for j in level])
            if not np.array_equal(idx, np.arange(len(prev_level))):
                prot = tuple(tuple(xp.take(e, idx, axis=-1) for e in row) for row in prot)
                ppos = tuple(xp.take(e, idx, axis=-1) for e in ppos)
            off = offsets[level]
            rot = tuple(tuple(prot[i][0] * local[0][c] + prot[i][1] * local[1][c]
                              + prot[i][2] * local[2][c] for c in range(3)) for i in range(3))
            pos = tuple(ppos[i] + prot[i][0] * off[:, 0] + prot[i][1] * off[:, 1]
                        + prot[i][2] * off[:, 2] for i in range(3))
        if barrier is not None:
            # stacked (one materialised array: as a pytree of 12 the forward of 56 walks took
            # 1.3-1.5x as long) and split back, not indexed: the transpose of a split is one
            # concatenation, that of 12 index slices pads each cotangent to all 12 and adds
            flat = xp.split(barrier(xp.stack([e for row in rot for e in row] + list(pos))), 12)
            rot = tuple(tuple(flat[3 * i + k][0] for k in range(3)) for i in range(3))
            pos = tuple(flat[9 + i][0] for i in range(3))
        for i, j in enumerate(level):
            where[int(j)] = i
        out.append((level, rot, pos))
    return out

def forward_kinematics(
    skeleton: SkeletonLike,
    root_positions: Float[ArrayLike, "frames 3"],
    rotations: Float[ArrayLike, "frames joints 3"],
) -> Float[Array, "frames joints 3"]:
    """World joint positions of a skeleton posed by local exponential-map rotations.

    ``p_w[root] = root_position``; for every other joint
    ``p_w[j] = p_w[parent] + R_w[parent] @ offset_j`` with ``R_w[j] = R_w[parent] @ exp(r_j)``.
    Jit-able and differentiable in the root positions, rotations and the skeleton's offsets.

    **Arguments:**

    - `skeleton`: the :class:`jaxgait.Skeleton` (parents are static, offsets may be traced).
    - `root_positions`: `(frames, 3)` world position of the root joint, metres.
    - `rotations`: `(frames, joints, 3)` local exponential maps, radians.

    **Returns:** `(frames, joints, 3)` world joint positions, metres.

    ```python
    positions = jaxgait.forward_kinematics(motion.skeleton, motion.root_positions, motion.rotations)
    ```
    """
    return world_transforms(skeleton.parents, skeleton.offsets, root_positions, rotations)[1]


def end_site_positions(
    skeleton: SkeletonLike,
    root_positions: Float[ArrayLike, "frames 3"],
    rotations: Float[ArrayLike, "frames joints 3"],
) -> Float[Array, "frames end_sites 3"]:
    """World positions of the skeleton's End Sites (leaf markers such as toe tips)."""
    rot_w, pos_w = world_transforms(skeleton.parents, skeleton.offsets, root_positions, rotations)
    par = np.asarray(skeleton.end_site_parents, dtype=int)
    if par.size == 0:
        return jnp.zeros((pos_w.shape[0], 0, 3), pos_w.dtype)
    return pos_w[:, par] + jnp.einsum(
        "tjab,jb->tja", rot_w[:, par], jnp.asarray(skeleton.end_site_offsets, pos_w.dtype)
    )


def world_transforms_numpy(
    skeleton: SkeletonLike, root_positions: np.ndarray, rotations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Host-side float64 :func:`world_transforms` (numpy in, numpy out): the same composition
    evaluated by numpy, so that reading and writing takes of any rig and length compiles
    nothing (XLA:CPU was seen to crash, rarely, compiling the jitted version for a 60-joint
    rig in a long test session)."""
    from ._rotations import expmap_to_matrix_numpy

    root_positions = np.asarray(root_positions, np.float64)
    rotations = np.asarray(rotations, np.float64)
    if rotations.shape[0] == 0:
        j = skeleton.n_joints
        return np.zeros((0, j, 3, 3)), np.zeros((0, j, 3))
    local = expmap_to_matrix_numpy(rotations)
    return compose_transforms(skeleton.parents, local, np.asarray(skeleton.offsets, np.float64),
                    root_positions, np)
