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
    module ``xp`` (``jax.numpy`` under jit, ``numpy`` for host-side float64 work): the one
    composition of the library's forward kinematics (jitted, host numpy, the synthetic walker,
    the renderers); ``_root.foot_points`` writes the same maths entry by entry over the feet's
    chains only, for speed (benchmarks/README.md, bench_synthesis item 1)."""
    offsets = xp.asarray(offsets, local.dtype)
    root_positions = xp.asarray(root_positions, local.dtype)
    n_frames = local.shape[0]
    parents_np = np.asarray(parents)
    levels = depth_levels(tuple(parents))
    # Scatter-free: each depth level is computed from the previous level's arrays (a parent is
    # always exactly one level up), then the levels are concatenated and put back in joint order.
    where = {}  # joint -> position inside its level
    rots, poss = [], []
    for d, level in enumerate(levels):
        for i, j in enumerate(level):
            where[int(j)] = i
        if d == 0:
            rots.append(local[:, level])
            poss.append(xp.broadcast_to(root_positions[:, None, :], (n_frames, len(level), 3)))
            continue
        idx = np.array([where[int(p)] for p in parents_np[level]])
        prot = rots[-1][:, idx]
        rots.append(xp.sum(prot[..., :, :, None] * local[:, level][..., None, :, :], axis=-2))
        poss.append(poss[-1][:, idx] + xp.sum(prot * offsets[level][None, :, None, :], axis=-1))
    order = np.argsort(np.concatenate(levels))
    rot_w = xp.concatenate(rots, axis=1)[:, order]
    pos_w = xp.concatenate(poss, axis=1)[:, order]
    return rot_w, pos_w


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
