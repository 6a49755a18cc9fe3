"""Joint frames: re-expressing a motion in other joint frames, and the aligned rig convention.

Why: an exponential map ``theta u`` is only unambiguous away from ``theta = pi``; rigs whose
bones lie along local X (Bandai-Namco) hold joints near 180 degrees, where the map jumps
between ``2 pi`` branches from take to take and a Gaussian averages the branches. The features
jaxgait models are therefore rotations relative to a per-joint *reference* rotation of the
training data, which keeps them far from pi on any rig.

Change of joint frames. Give joint ``j`` a new frame, rotated by ``C_j`` from the current one
(``C_p = I`` above the root). Every world position stays the same when

    R'_j = C_p^T R_j C_j,      o'_j = C_p^T o_j,      (end sites: o' = C_parent^T o),

because the new world rotations are ``R'_w[j] = R_w[j] C_j`` (induction over the tree) and
``p_w[j] = p_w[p] + R_w[p] o_j = p_w[p] + R'_w[p] C_p^T o_j``. Forward kinematics itself is
unchanged: an aligned skeleton is an ordinary skeleton.

The aligned convention. With ``A_j`` the reference (mean) local rotation of joint ``j`` over
the training frames, ``C_root = A_root^T`` and ``C_j = A_j^T C_p`` give ``R'_j = I`` for every
joint at the reference pose: the aligned rest pose is the data's mean pose, every aligned world
frame is the world frame there, and the features ``log(R'_j)`` are the deviations from the
mean. The construction does not depend on the source rig's choice of joint frames (re-express
the source rig by any ``D_j`` first and the same aligned skeleton and features come out), which
is what makes the features rig-independent. ``Skeleton.source_frames`` accumulates the frame
changes so that :func:`jaxgait.internal.to_source` (and :func:`jaxgait.write_bvh`) returns to
the source rig's own frames.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError
from ._motion import Motion, Skeleton, matrices_to_continuous_expmaps, on_frames
from ._rotations import expmap_to_matrix_numpy

__all__ = [
    "local_matrices",
    "change_frames",
    "to_source",
    "mean_rotations",
    "aligned_frames",
    "principal_expmaps",
    "nearest_rotations",
    "axis_matrices",
]


def _matrix_to_expmap(m):
    from ._rotations import matrix_to_expmap

    return matrix_to_expmap(m)


def axis_matrices(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotations by ``angle`` (radians, any shape) about coordinate axis ``axis`` (0 = X,
    1 = Y, 2 = Z), float64 numpy: the host-side twin of ``_rotations.axis_angle_matrix``."""
    angle = np.asarray(angle, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    a, b = [(1, 2), (2, 0), (0, 1)][axis]
    m[..., axis, axis] = 1.0
    m[..., a, a] = c
    m[..., b, b] = c
    m[..., a, b] = -s
    m[..., b, a] = s
    return m


def nearest_rotations(m) -> np.ndarray:
    """The nearest rotation matrices (polar decomposition by SVD) of near-rotations, e.g.
    float32-rounded ``source_frames`` of a model: float64, orthonormal to 1e-15."""
    u, _, vt = np.linalg.svd(np.asarray(m, np.float64))
    return u @ vt


def local_matrices(motion: Motion) -> np.ndarray:
    """Local rotation matrices `(frames, joints, 3, 3)` of a motion (float64, numpy)."""
    return expmap_to_matrix_numpy(motion.rotations)


def principal_expmaps(matrices: np.ndarray) -> np.ndarray:
    """Rotation matrices to exponential maps with angle in ``[0, pi]`` (one branch everywhere)."""
    return on_frames(_matrix_to_expmap, np.asarray(matrices, np.float64))


def _parent_frames(parents, frames):
    eye = np.eye(3)
    return np.stack([eye if p < 0 else frames[p] for p in parents])


def change_frames(
    motion: Motion, frames: np.ndarray, *, matrices: np.ndarray | None = None,
    principal: bool = False,
) -> Motion:
    """Re-express a motion in joint frames rotated by ``frames[j] = C_j`` (world positions kept).

    **Arguments:**

    - `motion`: the motion.
    - `frames`: `(joints, 3, 3)` rotations ``C_j`` from the current frames to the new ones.
    - `matrices`: the motion's local rotation matrices, if already computed.
    - `principal`: exponential maps with angle in ``[0, pi]`` frame by frame (for rotations
      known to stay away from pi, e.g. aligned ones); otherwise made continuous over time.

    **Returns:** a :class:`jaxgait.Motion` on the re-expressed skeleton, whose
    ``source_frames`` are the old ones composed with ``frames``.
    """
    skel = motion.skeleton
    c = np.asarray(frames, np.float64)
    if c.shape != (skel.n_joints, 3, 3):
        raise ShapeError(f"frames must be ({skel.n_joints}, 3, 3), got {c.shape}")
    cp = _parent_frames(skel.parents, c)  # (J, 3, 3)
    r = local_matrices(motion) if matrices is None else np.asarray(matrices, np.float64)
    new_r = np.einsum("jba,tjbc,jcd->tjad", cp, r, c)  # C_p^T R C_j
    offsets = np.einsum("jba,jb->ja", cp, skel.offsets)
    es_c = c[list(skel.end_site_parents)] if skel.end_site_parents else np.zeros((0, 3, 3))
    es_off = np.einsum("jba,jb->ja", es_c, skel.end_site_offsets)
    skeleton = Skeleton(
        skel.names, skel.parents, offsets, skel.end_site_parents, es_off,
        source_frames=np.einsum("jab,jbc->jac", skel.source_frames, c),
    )
    rot = principal_expmaps(new_r) if principal else matrices_to_continuous_expmaps(new_r)
    return Motion(skeleton, motion.fps, motion.root_positions, rot, motion.length_unit,
                  motion.length_scale, motion.up_axis)


def to_source(motion: Motion) -> Motion:
    """The motion in the source rig's own joint frames (``source_frames`` back to identity)."""
    if motion.skeleton.is_source:
        return motion
    return change_frames(motion, np.swapaxes(motion.skeleton.source_frames, -1, -2))


def mean_rotations(matrices: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Per-joint mean rotation of `(frames, joints, 3, 3)` matrices (Markley et al. 2007).

    The quaternion average: the unit eigenvector of the largest eigenvalue of
    ``M = sum_t w_t q_t q_t^T`` (it maximises ``sum_t w_t (q . q_t)^2``, i.e. it minimises the
    weighted sum of squared chordal distances between rotation matrices, and does not depend on
    the sign of each ``q_t``).

    **Returns:** `(joints, 3, 3)`.
    """
    from ._rotations import matrix_to_quaternion, quaternion_to_matrix

    q = on_frames(matrix_to_quaternion, np.asarray(matrices, np.float64))  # (T, J, 4)
    w = np.ones(q.shape[0]) if weights is None else np.asarray(weights, np.float64)
    m = np.einsum("t,tja,tjb->jab", w, q, q)
    _, vecs = np.linalg.eigh(m)
    qm = vecs[..., -1]  # (J, 4)
    return np.asarray(on_frames(quaternion_to_matrix, qm[None])[0])


def aligned_frames(parents: tuple[int, ...], reference: np.ndarray) -> np.ndarray:
    """The frame changes ``C`` of the aligned convention.

    ``C_root = A_root^T`` and ``C_j = A_j^T C_p``, so that ``R'_j = C_p^T A_j C_j = I``.

    **Arguments:**

    - `parents`: the skeleton's parents.
    - `reference`: `(joints, 3, 3)` reference local rotations ``A_j`` (source frames).

    **Returns:** `(joints, 3, 3)`, for :func:`change_frames`.
    """
    a = np.asarray(reference, np.float64)
    c = np.empty_like(a)
    for j, p in enumerate(parents):  # static tree walk (parents come first)
        c[j] = a[j].T if p < 0 else a[j].T @ c[p]
    return c
