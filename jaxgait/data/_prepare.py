"""Take conversion, in one place: a recorded take -> the features a gait model is trained on.

Every consumer of recorded takes (training the average model, adaptation, adaptive training,
estimating the interp of a recorded walk) converts them here, in this order:

1. **Common joint set.** The take is mapped onto the model's joints with
   :meth:`jaxgait.Motion.select_joints` (dummy roots, fingers, twist bones and props dropped;
   kept joints keep their world rotations). The default set is
   :func:`jaxgait.locomotion_joints` of each take, intersected over the takes
   (:func:`common_joint_set`, which reports what it dropped).
2. **Only what the labels describe.** The take is cut to ``[boundaries[0], boundaries[-1])``:
   T-pose frames, standing before or after the walk and partial steps at the ends are not
   training data.
3. **Heading per stride.** The walking direction ``psi(t)`` is the heading of the root's chord
   over the stride around each step boundary (``root[b_{i+1}] - root[b_{i-1}]``, which cancels
   the pelvis' side-to-side sway), interpolated linearly over frames; the root rotation becomes
   ``R_Y(-psi(t)) R_root(t)``, so curved takes (turns, figure-eights) give the same root
   features as straight ones.
4. **Aligned joint frames** (:mod:`jaxgait.motion._rig`): local rotations relative to the model's
   reference (mean) pose, ``R'_j = C_p^T R_j C_j``, as exponential maps of angle in
   ``[0, pi]``. The reference is the per-joint mean rotation of the average model's training
   frames, so features stay far from the branch cut at pi on any rig, on one branch across the
   whole database; at the ankles and toes it is their mean mid-stance pose instead, so that
   the reference pose stands on flat feet (which the virtual heel of the foot contacts
   assumes, :func:`fit_reference_frames`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._buckets import power_of_two
from .._types import UP_AXIS
from ..errors import TrainingDataError
from ..motion._motion import Motion, Skeleton
from ..motion._rig import (
    aligned_frames,
    axis_matrices,
    change_frames,
    local_matrices,
    mean_rotations,
    to_source,
)

__all__ = [
    "JointMapping",
    "common_joint_set",
    "heading_per_stride",
    "select_take_joints",
    "prepared_matrices",
    "fit_reference_frames",
    "convert_take",
]


@dataclass(frozen=True)
class JointMapping:
    """Which joints a set of takes is modelled with, and what each take lost.

    - `joint_names`: the common joint set, in skeleton order.
    - `dropped`: ``{take name: joints of that take that are not modelled}``.
    - `excluded`: locomotion joints that some takes have and others lack (left out of the
      common set).
    """

    joint_names: tuple[str, ...]
    dropped: dict
    excluded: tuple[str, ...]

    def __str__(self) -> str:
        lines = [f"modelled joints ({len(self.joint_names)}): {', '.join(self.joint_names)}"]
        if self.excluded:
            lines.append(f"left out (not in every take): {', '.join(self.excluded)}")
        n = {len(v) for v in self.dropped.values()}
        if self.dropped:
            lines.append(f"{len(self.dropped)} takes have joints that are not modelled "
                         f"({min(n)}-{max(n)} joints each: fingers, twist bones, props, ...)")
        return "\n".join(lines)


def _take_name(take, index: int) -> str:
    key = getattr(take, "key", None)
    if key is None:
        return f"take #{index}"
    if isinstance(key, tuple):
        return "/".join(str(k) for k in key)
    return str(key)


def common_joint_set(
    skeletons: Sequence[Skeleton],
    names: Sequence[str] | None = None,
    *,
    joints: Sequence[str] | None = None,
    feet=None,
) -> JointMapping:
    """The joints every take is modelled with: each take's locomotion joints, intersected.

    **Arguments:**

    - `skeletons`: one per take.
    - `names`: the takes' names, for the report.
    - `joints`: the user's joint list instead of :func:`jaxgait.locomotion_joints`.
    - `feet`: foot joints override (see :func:`jaxgait.find_feet`).

    **Returns:** a :class:`JointMapping`.
    """
    from ..motion._feet import locomotion_joints

    if not skeletons:
        raise TrainingDataError("no takes to find a common joint set in")
    names = [f"take #{i}" for i in range(len(skeletons))] if names is None else list(names)
    per_take = []
    for skel, name in zip(skeletons, names):
        if joints is not None:
            missing = [j for j in joints if j not in skel.names]
            if missing:
                raise TrainingDataError(
                    f"{name}: joints {missing} of the joint list are not in this take "
                    f"(it has {len(skel.names)} joints); pass a list every take has"
                )
            per_take.append(tuple(j for j in skel.names if j in set(joints)))
        else:
            try:
                per_take.append(locomotion_joints(skel, feet=feet))
            except Exception as e:  # noqa: BLE001 -- re-raised with the take named
                raise TrainingDataError(f"{name}: {e}") from None
    first = per_take[0]
    common = [j for j in first if all(j in p for p in per_take)]
    # order of the first take's skeleton, and one tree (an ancestor of every kept joint)
    union = sorted({j for p in per_take for j in p})
    excluded = tuple(j for j in union if j not in common)
    dropped = {}
    for skel, name in zip(skeletons, names):
        lost = tuple(j for j in skel.names if j not in common)
        if lost:
            dropped[name] = lost
    if not common:
        raise TrainingDataError(
            "the takes share no locomotion joint (are they of different rigs?); name the joints "
            "to model with joints= (jaxgait train --joints A,B,C)")
    return JointMapping(tuple(common), dropped, excluded)


def select_take_joints(motion: Motion, joint_names: Sequence[str], name: str = "take") -> Motion:
    """The motion on exactly ``joint_names`` (in that order), or a TrainingDataError naming it."""
    joint_names = tuple(joint_names)
    if motion.skeleton.names == joint_names:
        return motion
    missing = [j for j in joint_names if j not in motion.skeleton.names]
    if missing:
        raise TrainingDataError(
            f"{name}: has no joint(s) {missing[:5]} that the model uses ({len(joint_names)} "
            f"joints); it has {len(motion.skeleton.names)} joints"
        )
    try:
        out = motion.select_joints(joint_names, max_position_error=1e-3)
    except Exception as e:  # noqa: BLE001
        raise TrainingDataError(f"{name}: cannot map the take onto the model's joints: {e}") \
            from None
    if out.skeleton.names != joint_names:
        raise TrainingDataError(
            f"{name}: its joints come in another order than the model's; the model has "
            f"{list(joint_names)[:6]}..., the take {list(out.skeleton.names)[:6]}..."
        )
    return out


def heading_per_stride(root_positions: np.ndarray, boundaries: np.ndarray) -> np.ndarray:
    """Walking direction per frame, radians about the vertical axis (atan2(dx, dz)).

    Around every boundary ``b_i`` the heading of the stride chord ``root[b_{i+1}] -
    root[b_{i-1}]`` (one step either side, which cancels the pelvis' side-to-side sway; the
    step chord at the first and last boundary). On an arc a chord's heading is the tangent's at
    the middle of its arc, so each heading is placed at the middle of its chord in distance
    walked ``s`` (the root's horizontal path length), and ``psi`` is interpolated linearly in
    ``s`` (unwrapped; beyond the first and last chord continued at their turn rate).
    Interpolating in ``s``
    rather than in frames keeps start and stop steps, where the speed changes, on the path.
    """
    root = np.asarray(root_positions, np.float64)
    b = np.asarray(boundaries, dtype=int)
    n = root.shape[0]
    horizontal = [a for a in range(3) if a != UP_AXIS]
    xz = root[:, horizontal]
    b = np.clip(b, 0, n - 1)
    if b.size < 2:
        return np.zeros(n)
    lo = np.concatenate([b[:1], b[:-2]]) if b.size > 2 else b[:1]
    hi = np.concatenate([b[2:], b[-1:]]) if b.size > 2 else b[-1:]
    lo = np.concatenate([lo, b[-2:-1]]) if b.size > 2 else lo
    hi = np.concatenate([b[1:2], hi]) if b.size > 2 else hi
    d = xz[hi] - xz[lo]
    keep = np.hypot(d[:, 0], d[:, 1]) >= 1e-3  # standing: no heading of its own
    if not keep.any():
        return np.zeros(n)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=-1))])
    at = 0.5 * (s[lo] + s[hi])[keep]
    psi = np.unwrap(np.arctan2(d[keep, 0], d[keep, 1]))
    order = np.argsort(at, kind="stable")
    at, psi = at[order], psi[order]
    out = np.interp(s, at, psi)
    if at.size >= 2 and at[-1] - at[0] > 1e-6:  # continue the end chords' turn rate linearly
        rate0 = (psi[1] - psi[0]) / max(at[1] - at[0], 1e-6)
        rate1 = (psi[-1] - psi[-2]) / max(at[-1] - at[-2], 1e-6)
        out = np.where(s < at[0], psi[0] + rate0 * (s - at[0]), out)
        out = np.where(s > at[-1], psi[-1] + rate1 * (s - at[-1]), out)
    return out


def prepared_matrices(
    motion: Motion, boundaries: np.ndarray, *, heading: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotation matrices of the labelled frames, with the root's heading removed.

    **Returns:** ``(matrices (frames', joints, 3, 3), boundaries - boundaries[0])`` for the frames
    ``[boundaries[0], boundaries[-1])``.
    """
    b = np.asarray(boundaries, dtype=np.int64)
    lo, hi = int(b[0]), int(b[-1])
    m = local_matrices(motion.slice(lo, hi))
    if heading:
        psi = heading_per_stride(motion.root_positions, b)[lo:hi]
        roots = [j for j, p in enumerate(motion.skeleton.parents) if p < 0]
        yaw_t = np.swapaxes(axis_matrices(UP_AXIS, psi), -1, -2)  # R_Y(-psi)
        m[:, roots] = np.einsum("tab,tjbc->tjac", yaw_t, m[:, roots])
    return m, b - lo


def fit_reference_frames(
    skeleton: Skeleton,
    matrices: Sequence[np.ndarray],
    *,
    feet=None,
    steps: Sequence[tuple[np.ndarray, Sequence[str]]] | None = None,
) -> np.ndarray:
    """The aligned convention's frame changes ``C`` from the takes' prepared local rotations.

    ``A_j`` = the mean rotation of joint ``j`` over every frame of every take
    (:func:`jaxgait.motion._rig.mean_rotations`), ``C = aligned_frames(parents, A)``; the
    reference pose is the takes' mean pose, except at the feet.

    **Feet flat in the reference pose.** With `feet` (:func:`jaxgait.foot_joints` of
    `skeleton`) and `steps` (each take's ``(boundaries - boundaries[0], labels)``), the ankle's
    and the toe's reference rotations are chosen so that, in the reference pose, each foot has
    its mean *world* orientation of mid-stance (the middle third of the steps it stands on):
    the foot flat on the floor. The foot's contact points (:func:`jaxgait.internal.foot_points`:
    the virtual heel under the ankle at the level of the foot's lowest rest point) assume that
    the rest pose stands on flat feet; a mean pose pitches the foot (its swing phase averaged
    in) and put the virtual heel 1.5 cm (Bandai-Namco) to 4 cm (the CMU walks) below the floor
    at mid-stance, so that the landing foot looked lower than the stance foot at the end of
    every recorded step. The ankle and toe features stay within tens of degrees of zero.
    """
    stacked = np.concatenate([np.asarray(m) for m in matrices], axis=0)
    reference = mean_rotations(stacked)
    if feet is not None and steps is not None:
        reference = _flat_feet_reference(skeleton.parents, reference, matrices, feet, steps)
    return aligned_frames(skeleton.parents, reference)


def _world_rotations(parents, local: np.ndarray, joint: int) -> np.ndarray:
    """World rotations `(..., 3, 3)` of `joint` from local ones `(..., joints, 3, 3)`."""
    chain = []
    j = joint
    while j >= 0:
        chain.append(j)
        j = parents[j]
    out = local[..., chain[-1], :, :]
    for k in reversed(chain[:-1]):
        out = out @ local[..., k, :, :]
    return out


def _flat_feet_reference(parents, reference, matrices, feet, steps) -> np.ndarray:
    """`reference` with each foot's ankle (and toe) rotation set to its mid-stance pose."""
    parents = tuple(int(p) for p in parents)
    reference = np.array(reference, np.float64)
    for side, (ankle, toe, _) in enumerate(feet):  # side 0: left
        joints = [ankle] + ([toe] if toe is not None else [])
        flat = {j: [] for j in joints}
        for m, (b, labels) in zip(matrices, steps):
            b = np.asarray(b, np.int64)
            mask = np.zeros(m.shape[0], bool)
            for i, lab in enumerate(labels):
                if str(lab).endswith("left") == (side == 0):
                    continue  # this foot swings in step i
                n = int(b[i + 1] - b[i])
                mask[b[i] + n // 3 : b[i] + max(2 * n // 3, n // 3 + 1)] = True
            if mask.any():
                for j in joints:
                    flat[j].append(_world_rotations(parents, m[mask], j))
        if not flat[ankle]:
            continue  # this foot never stands in the takes: keep its mean rotation
        parent_rest = _world_rotations(parents, reference, parents[ankle])
        world = {j: mean_rotations(np.concatenate(flat[j])[:, None])[0] for j in joints}
        reference[ankle] = parent_rest.T @ world[ankle]
        if toe is not None and parents[toe] == ankle:
            reference[toe] = world[ankle].T @ world[toe]
        elif toe is not None:  # joints between the ankle and the toe keep their mean
            reference[toe] = _world_rotations(parents, reference, parents[toe]).T @ world[toe]
    return reference


def convert_take(
    motion: Motion,
    boundaries: np.ndarray,
    frames: np.ndarray,
    joint_names: Sequence[str],
    *,
    name: str = "take",
    heading: bool = True,
) -> tuple[np.ndarray, np.ndarray, Skeleton]:
    """One take in a model's convention: joints mapped, cut to its steps, heading removed, aligned.

    **Arguments:**

    - `motion`: the take (any joint frames: a source rig, or an already aligned motion).
    - `boundaries`: its step boundaries `(steps + 1,)`.
    - `frames`: `(joints, 3, 3)` the model's ``source_frames`` (its aligned frames relative to
      the source rig).
    - `joint_names`: the model's joints.

    **Returns:** ``(static (frames', 3 * joints), boundaries', aligned skeleton)``.
    """
    motion = select_take_joints(motion, joint_names, name)
    if not motion.skeleton.is_source:
        motion = to_source(motion)
    m, b = prepared_matrices(motion, boundaries, heading=heading)
    sliced = motion.slice(int(boundaries[0]), int(boundaries[-1]))
    aligned = change_frames(sliced, frames, matrices=m, principal=True)
    static = aligned.rotations.reshape(aligned.n_frames, -1)
    return static, b, aligned.skeleton


MAX_BONE_ANGLE = 45.0
"""degrees: the most a bone's rest direction (its OFFSET, in its parent's frame) may differ
between takes of one database; people's proportions differ by far less, a re-export with other
axes (Z-up, bones along X) by about 90."""


def check_bone_directions(skeletons: Sequence[Skeleton], names: Sequence[str]) -> None:
    """Refuse takes whose rest bones point different ways (:data:`MAX_BONE_ANGLE`) in their
    parents' frames: their joint frames differ, so equal rotations would mean different
    poses and the pooled model would average unrelated numbers."""
    ref = skeletons[0]
    for skel, name in zip(skeletons[1:], names[1:]):
        a = np.asarray(ref.offsets, np.float64)[1:]
        b = np.asarray(skel.offsets, np.float64)[1:]
        na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
        ok = (na > 1e-3) & (nb > 1e-3)  # bones of at least a millimetre
        cos = np.einsum("ja,ja->j", a, b) / np.where(ok, na * nb, 1.0)
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        bad = np.nonzero(ok & (angle > MAX_BONE_ANGLE))[0]
        if bad.size:
            j = int(bad[np.argmax(angle[bad])]) + 1
            first = names[0] if names[0] == "the model" else f"take {names[0]}"
            raise TrainingDataError(
                f"take {name}: bone {skel.names[j]!r} points {angle[j - 1]:.0f} degrees away "
                f"from that of {first} in its parent's frame ({bad.size} bones differ by "
                f"more than {MAX_BONE_ANGLE:.0f}): the takes' joint frames differ (exported "
                "with other axes or another rest pose), so their rotations do not mean the same "
                "poses; export every take of one database with the same rig settings"
            )


def warn_mapping(mapping: JointMapping, *, quiet_if_identical: bool = True) -> None:
    """Tell the user once which joints are modelled when takes lost joints."""
    if mapping.dropped or mapping.excluded:
        warnings.warn(str(mapping), stacklevel=3)


def _contact_path(parents, es_parents, feet, offsets, es_offsets, rotations, ends, swing_left):
    from ..motion._root import foot_points, root_trajectory, stance_from_boundaries

    pts = foot_points(parents, offsets, es_parents, es_offsets, rotations, feet)
    stance = stance_from_boundaries(ends, swing_left, rotations.shape[0])
    return root_trajectory(pts, stance)


_contact_path_jit = None


def contact_path_ratio(
    static: np.ndarray, skeleton: Skeleton, boundaries: np.ndarray, labels: Sequence[str],
    root_positions: np.ndarray, *, feet=None,
) -> tuple[float, float]:
    """How far a take's root travels against how far its stance feet carry it.

    The root rebuilt from the take's own rotations and step boundaries (the synthesis rule,
    :func:`jaxgait.root_trajectory`: the stance foot does not slide) is compared with the
    recorded root over the steady steps (every step but the first and the last), both measured
    along the path between step boundaries. Motion capture whose stance feet slide (retargeted
    to other proportions, as Bandai-Namco's; 3-9 % of a step there) travels further than its
    feet explain: ``recorded / rebuilt > 1``.

    **Returns:** ``(recorded path, rebuilt path)`` in metres (0, 0 for takes under 3 steps).
    """
    import jax
    import jax.numpy as jnp

    from ..motion._feet import foot_joints

    global _contact_path_jit
    if _contact_path_jit is None:
        _contact_path_jit = jax.jit(_contact_path, static_argnums=(0, 1, 2))
    b = np.asarray(boundaries, dtype=np.int64)
    if b.size < 4:
        return 0.0, 0.0
    n = static.shape[0]  # frames b[0] .. b[-1] of the take
    padded = power_of_two(n, 32)
    rot = np.concatenate([static, np.repeat(static[-1:], padded - n, axis=0)])
    rot = rot.reshape(padded, -1, 3)
    fj = foot_joints(skeleton.names, skeleton.parents, skeleton.end_site_parents, feet=feet)
    swing_left = np.array([str(lab).endswith("left") for lab in labels])
    ends = b[1:] - b[0]
    # steps padded to a power of two (one compilation for many takes): empty steps ending at
    # the last frame, which only the padding frames after the take fall into
    extra = power_of_two(len(ends), 8) - len(ends)
    ends = np.concatenate([ends, np.full(extra, ends[-1])])
    swing_left = np.concatenate([swing_left, np.full(extra, not swing_left[-1])])
    root = np.asarray(_contact_path_jit(
        skeleton.parents, skeleton.end_site_parents, fj, jnp.asarray(skeleton.offsets),
        jnp.asarray(skeleton.end_site_offsets), jnp.asarray(rot),
        jnp.asarray(ends, jnp.float32), jnp.asarray(swing_left),
    ), np.float64)[:n]

    def path(r, idx):
        d = np.diff(r[np.minimum(idx, len(r) - 1)], axis=0)
        return float(np.sum(np.hypot(d[:, 0], d[:, 2])))

    inner = b[1:-1] - b[0]
    return path(np.asarray(root_positions, np.float64)[b[0]:b[-1]], inner), path(root, inner)
