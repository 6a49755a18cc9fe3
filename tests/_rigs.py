"""Rig variants of the synthetic walker, for tests: the same walk as other rigs would store it.

Every variant is a function ``Motion -> Motion`` that keeps the world positions of the walker's
joints (root, spine, arms, legs, feet, toe tips) and changes only how a rig expresses them:

- :func:`bones_along_x`: other joint frames (rest bones along local +X, joints near 180 degrees,
  as in the Bandai-Namco files);
- :func:`rename`: another naming convention (``"mixamo"``, ``"cc"``, ``"bip"``, ``"bandai"``,
  ``"short"``);
- :func:`dummy_root`: an extra root joint under the hips with a constant zero rotation;
- :func:`with_fingers`: hands, 5 three-joint fingers per hand, twist bones and a prop joint;
- :func:`with_tpose`: a rest-pose frame (every rotation zero) before the walk;
- :func:`scaled`: another length unit of the file (cm, m, mm, in);
- :func:`start_mid_walk`: the take cut to start and end mid-walk.

:func:`on_treadmill` and :func:`in_place` are not rigs but capture set-ups: they move the world
positions (the walk put on a belt, or its root held in place), so they do not keep them.

They compose; apply the ones that look joints up by the walker's names (:func:`with_fingers`,
:func:`dummy_root`) and the ones that need the take's frames (:func:`start_mid_walk`) first, e.g.
``rename(with_tpose(bones_along_x(dummy_root(with_fingers(start_mid_walk(m, s))))), "cc")``.
:data:`VARIANTS` holds ready ``(motion, steps) -> Motion`` callables by name.

:func:`write_variant` writes a variant with :func:`jaxgait.write_bvh`; :func:`write_rig_bvh` is an
independent writer (numpy + scipy) for the file layouts ``write_bvh`` does not produce: other
rotation orders, 6 channels on every joint (Bandai-Namco), a static dummy root with the hips
carrying the translation (Character Creator's ``RL_BoneRoot``). :func:`variant_database_entries`
writes a small synthetic database through a variant, as ``build_database`` entries.

Everything here is independent of the library's rig code (``jaxgait.motion._rig``) and forward
kinematics: rotations go through ``scipy.spatial.transform.Rotation``, world positions through
:func:`world_positions` (our own loop over joints), so that tests can use it as an oracle.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import jax
import numpy as np
from scipy.spatial.transform import Rotation

import jaxgait
from jaxgait import Motion, Skeleton

__all__ = [
    "CONVENTIONS",
    "VARIANTS",
    "bones_along_x",
    "compose",
    "curved_walk",
    "dummy_root",
    "in_place",
    "leg_points",
    "on_treadmill",
    "rename",
    "scaled",
    "start_mid_walk",
    "variant_database_entries",
    "with_fingers",
    "with_tpose",
    "world_positions",
    "write_rig_bvh",
    "write_variant",
]

Variant = Callable[[Motion, object], Motion]
"""A variant as :func:`variant_database_entries` calls it: ``(motion, steps) -> Motion``."""

_SIDES = ("Left", "Right")
_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")
LEG_JOINTS = ("Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe",
              "RightUpLeg", "RightLeg", "RightFoot", "RightToe")
"""The walker's joints whose world positions every variant keeps (plus the toe tips)."""


# ----------------------------------------------------------------------------------------------
# rotations and forward kinematics (scipy, independent of jaxgait)


def _matrices(rotvecs: np.ndarray) -> np.ndarray:
    r = np.asarray(rotvecs, np.float64)
    return Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix().reshape(r.shape[:-1] + (3, 3))


def _continuous_rotvecs(matrices: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(frames, joints, 3)`` of ``matrices``, each frame on the branch
    (``r`` or ``r + 2 pi k r/|r|``, ``k`` in -1, 0, 1) nearest to the previous frame's."""
    m = np.asarray(matrices, np.float64)
    rv = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec().reshape(m.shape[:-2] + (3,))
    for t in range(1, rv.shape[0]):
        angle = np.linalg.norm(rv[t], axis=-1, keepdims=True)
        axis = np.where(angle > 1e-12, rv[t] / np.maximum(angle, 1e-300), 0.0)
        cands = np.stack([rv[t] + k * 2 * np.pi * axis for k in (-1, 0, 1)])  # (3, J, 3)
        best = np.argmin(np.linalg.norm(cands - rv[t - 1], axis=-1), axis=0)  # (J,)
        rv[t] = cands[best, np.arange(rv.shape[1])]
    return rv


def world_positions(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World positions of the joints ``(frames, joints, 3)`` and End Sites ``(frames, sites, 3)``
    in metres, by a plain loop over joints: ``p_j = p_p + W_p o_j``, ``W_j = W_p R_j``."""
    skel = motion.skeleton
    local = _matrices(motion.rotations)
    n_frames = motion.n_frames
    rot = np.zeros((n_frames, skel.n_joints, 3, 3))
    pos = np.zeros((n_frames, skel.n_joints, 3))
    for j, p in enumerate(skel.parents):
        if p < 0:
            pos[:, j] = motion.root_positions
            rot[:, j] = local[:, j]
        else:
            pos[:, j] = pos[:, p] + rot[:, p] @ skel.offsets[j]
            rot[:, j] = rot[:, p] @ local[:, j]
    sites = np.zeros((n_frames, len(skel.end_site_parents), 3))
    for k, (p, off) in enumerate(zip(skel.end_site_parents, skel.end_site_offsets)):
        sites[:, k] = pos[:, p] + rot[:, p] @ off
    return pos, sites


def _synthetic_name(name: str) -> str:
    return _FROM_CONVENTION.get(name, name)


def leg_points(motion: Motion) -> dict[str, np.ndarray]:
    """World positions ``(frames, 3)`` of the walker's :data:`LEG_JOINTS` and toe tips
    (``"LeftToe.tip"``, ``"RightToe.tip"``), keyed by the walker's names whatever the variant's
    naming convention."""
    pos, sites = world_positions(motion)
    skel = motion.skeleton
    names = [_synthetic_name(n) for n in skel.names]
    out = {n: pos[:, j] for j, n in enumerate(names) if n in LEG_JOINTS}
    for k, p in enumerate(skel.end_site_parents):
        if names[p] in ("LeftToe", "RightToe"):
            out[names[p] + ".tip"] = sites[:, k]
    missing = set(LEG_JOINTS) - set(out)
    if missing:
        raise KeyError(f"joints {sorted(missing)} not found in {skel.names}")
    return out


# ----------------------------------------------------------------------------------------------
# skeleton surgery


def _dfs_order(parents: Sequence[int]) -> list[int]:
    children: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    order, todo = [], [j for j, p in enumerate(parents) if p < 0][::-1]
    while todo:
        j = todo.pop()
        order.append(j)
        todo.extend(reversed(children[j]))
    return order


def _rebuild(motion: Motion, names, parents, offsets, rotations, root_positions,
             es_parents, es_offsets) -> Motion:
    """A Motion with joints in depth-first order (the order a BVH file has them in)."""
    order = _dfs_order(parents)
    new = {old: i for i, old in enumerate(order)}
    skeleton = Skeleton(
        names=tuple(names[j] for j in order),
        parents=tuple(-1 if parents[j] < 0 else new[parents[j]] for j in order),
        offsets=np.asarray(offsets, np.float64)[order],
        end_site_parents=tuple(new[p] for p in es_parents),
        end_site_offsets=np.asarray(es_offsets, np.float64).reshape(-1, 3),
    )
    return Motion(skeleton, motion.fps, root_positions, np.asarray(rotations)[:, order],
                  motion.length_unit, motion.length_scale)


def _parts(motion: Motion):
    s = motion.skeleton
    return (list(s.names), list(s.parents), list(s.offsets), motion.rotations,
            list(s.end_site_parents), list(s.end_site_offsets))


def _smooth_rotations(rng: np.random.Generator, n_frames: int, fps: float, n: int,
                      amplitude: float = 0.25) -> np.ndarray:
    """``(frames, n, 3)`` small smooth rotation vectors (sums of random sinusoids)."""
    t = np.arange(n_frames)[:, None, None] / fps
    amp = rng.uniform(0.02, amplitude, (n, 3))
    freq = rng.uniform(0.3, 2.0, (n, 3))
    phase = rng.uniform(0, 2 * np.pi, (n, 3))
    return amp * np.sin(2 * np.pi * freq * t + phase)


# ----------------------------------------------------------------------------------------------
# variants


def _x_to(d: np.ndarray) -> np.ndarray:
    """The smallest rotation taking +X to the unit vector ``d``."""
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, d))
    if c < -1 + 1e-12:  # antiparallel: half a turn about Z
        return np.diag([-1.0, -1.0, 1.0])
    v = np.cross(x, d)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def bone_directions(skeleton: Skeleton) -> np.ndarray:
    """``(joints, 3)`` unit rest bone direction of each joint in its own frame: towards its first
    child, else its first End Site, else along its own offset (a leaf), else +X."""
    d = np.zeros((skeleton.n_joints, 3))
    for j in range(skeleton.n_joints):
        kids = skeleton.children(j)
        sites = [k for k, p in enumerate(skeleton.end_site_parents) if p == j]
        if kids:
            v = skeleton.offsets[kids[0]]
        elif sites:
            v = skeleton.end_site_offsets[sites[0]]
        else:
            v = skeleton.offsets[j]
        n = np.linalg.norm(v)
        d[j] = v / n if n > 1e-9 else (1.0, 0.0, 0.0)
    return d


def bones_along_x(motion: Motion, seed: int = 0) -> Motion:
    """Re-express every joint in a frame whose rest bone lies along local +X (Bandai-Namco).

    Joint ``j`` gets the frame ``C_j = X_j Rx(a_j)``, ``X_j`` the smallest rotation taking +X to
    its bone direction (:func:`bone_directions`) and ``a_j`` a roll about the bone: random at the
    root, the parent's roll plus ``pi`` (give or take 0.3 rad) below it, so that along a chain of
    straight bones the local rotations are near half a turn. Local rotations become
    ``R'_j = C_p^T R_j C_j``, offsets ``o'_j = C_p^T o_j``, End Sites ``o' = C_j^T o``
    (``C_p = I`` above the root): world frames become ``W_j C_j``, world positions are kept.
    ``seed`` fixes the rolls (use one seed for a whole database: one rig).
    """
    rng = np.random.default_rng(seed)
    skel = motion.skeleton
    d = bone_directions(skel)
    roll = np.zeros(skel.n_joints)
    frames = np.zeros((skel.n_joints, 3, 3))
    for j, p in enumerate(skel.parents):
        roll[j] = rng.uniform(-np.pi, np.pi) if p < 0 else roll[p] + np.pi + rng.normal(0, 0.3)
        frames[j] = _x_to(d[j]) @ Rotation.from_rotvec([roll[j], 0, 0]).as_matrix()
    parent_frames = np.stack([np.eye(3) if p < 0 else frames[p] for p in skel.parents])
    local = _matrices(motion.rotations)
    new_local = np.swapaxes(parent_frames, -1, -2) @ local @ frames
    offsets = np.einsum("jba,jb->ja", parent_frames, skel.offsets)
    es_offsets = np.array([frames[p].T @ o for p, o in
                           zip(skel.end_site_parents, skel.end_site_offsets)]).reshape(-1, 3)
    skeleton = Skeleton(skel.names, skel.parents, offsets, skel.end_site_parents, es_offsets)
    return dataclasses.replace(motion, skeleton=skeleton,
                               rotations=_continuous_rotvecs(new_local))


def _fingers(prefix_l, prefix_r, fmt):
    out = {}
    for side, pre in (("Left", prefix_l), ("Right", prefix_r)):
        for f in _FINGERS:
            for k in (1, 2, 3):
                out[f"{side}Hand{f}{k}"] = fmt(pre, f, k)
    return out


def _mixamo():
    names = {n: f"mixamorig:{n}" for n in jaxgait.SYNTHETIC_JOINTS}
    names.update(LeftToe="mixamorig:LeftToeBase", RightToe="mixamorig:RightToeBase")
    for s in _SIDES:
        names[f"{s}Hand"] = f"mixamorig:{s}Hand"
        names[f"{s}UpLegTwist"] = f"mixamorig:{s}UpLegTwist"
        names[f"{s}ForeArmTwist"] = f"mixamorig:{s}ForeArmTwist"
    names.update(_fingers("Left", "Right", lambda s, f, k: f"mixamorig:{s}Hand{f}{k}"))
    names.update(Root="mixamorig:Root", RightHandProp="mixamorig:RightHandProp")
    return names


def _sided(table: dict[str, str], left: str, right: str) -> dict[str, str]:
    """``{"Shoulder": "{s}Clavicle"}`` -> LeftShoulder / RightShoulder names."""
    out = {}
    for part, pattern in table.items():
        out["Left" + part] = pattern.format(s=left)
        out["Right" + part] = pattern.format(s=right)
    return out


def _cc():
    names = {"Root": "RL_BoneRoot", "Hips": "CC_Base_Hip", "Spine": "CC_Base_Spine01",
             "Neck": "CC_Base_NeckTwist01", "Head": "CC_Base_Head",
             "RightHandProp": "RL_R_Hand_Prop"}
    names.update(_sided({
        "Shoulder": "CC_Base_{s}_Clavicle", "Arm": "CC_Base_{s}_Upperarm",
        "ForeArm": "CC_Base_{s}_Forearm", "Hand": "CC_Base_{s}_Hand",
        "UpLeg": "CC_Base_{s}_Thigh", "Leg": "CC_Base_{s}_Calf", "Foot": "CC_Base_{s}_Foot",
        "Toe": "CC_Base_{s}_ToeBase", "UpLegTwist": "CC_Base_{s}_ThighTwist01",
        "ForeArmTwist": "CC_Base_{s}_ForearmTwist01",
    }, "L", "R"))
    cc_finger = {"Thumb": "Thumb", "Index": "Index", "Middle": "Mid", "Ring": "Ring",
                 "Pinky": "Pinky"}
    names.update(_fingers("L", "R", lambda s, f, k: f"CC_Base_{s}_{cc_finger[f]}{k}"))
    return names


def _bip():
    names = {"Root": "Bip01", "Hips": "Bip01 Pelvis", "Spine": "Bip01 Spine",
             "Neck": "Bip01 Neck", "Head": "Bip01 Head", "RightHandProp": "Bip01 R Prop1"}
    names.update(_sided({
        "Shoulder": "Bip01 {s} Clavicle", "Arm": "Bip01 {s} UpperArm",
        "ForeArm": "Bip01 {s} Forearm", "Hand": "Bip01 {s} Hand", "UpLeg": "Bip01 {s} Thigh",
        "Leg": "Bip01 {s} Calf", "Foot": "Bip01 {s} Foot", "Toe": "Bip01 {s} Toe0",
        "UpLegTwist": "Bip01 {s} ThighTwist", "ForeArmTwist": "Bip01 {s} ForeTwist",
    }, "L", "R"))
    names.update(_fingers("L", "R", lambda s, f, k: (
        f"Bip01 {s} Finger{_FINGERS.index(f)}" + ("" if k == 1 else str(k - 1)))))
    return names


def _bandai():
    names = {"Root": "joint_Root", "Hips": "Hips", "Spine": "Spine", "Neck": "Neck",
             "Head": "Head", "RightHandProp": "Prop_R"}
    names.update(_sided({
        "Shoulder": "Shoulder_{s}", "Arm": "UpperArm_{s}", "ForeArm": "LowerArm_{s}",
        "Hand": "Hand_{s}", "UpLeg": "UpperLeg_{s}", "Leg": "LowerLeg_{s}", "Foot": "Foot_{s}",
        "Toe": "Toes_{s}", "UpLegTwist": "UpperLegTwist_{s}", "ForeArmTwist": "LowerArmTwist_{s}",
    }, "L", "R"))
    names.update(_fingers("L", "R", lambda s, f, k: f"{f}{k}_{s}"))
    return names


def _short():
    names = {"Root": "Root", "Hips": "Pelvis", "Spine": "Torso", "Neck": "Neck", "Head": "Head",
             "RightHandProp": "Prop"}
    names.update(_sided({
        "Shoulder": "{s}Collar", "Arm": "{s}Shoulder", "ForeArm": "{s}Elbow", "Hand": "{s}Wrist",
        "UpLeg": "{s}Hip", "Leg": "{s}Knee", "Foot": "{s}Ankle", "Toe": "{s}Toe",
        "UpLegTwist": "{s}ThighTwist", "ForeArmTwist": "{s}ElbowTwist",
    }, "L", "R"))
    names.update(_fingers("L", "R", lambda s, f, k: f"{s}{f}{k}"))
    return names


CONVENTIONS: dict[str, dict[str, str]] = {
    "mixamo": _mixamo(), "cc": _cc(), "bip": _bip(), "bandai": _bandai(), "short": _short(),
}
"""Convention -> {walker's name -> that convention's name}, for the walker's 18 joints and the
joints the variants add (``Root``, hands, fingers, twist bones, ``RightHandProp``)."""

_FROM_CONVENTION = {v: k for table in CONVENTIONS.values() for k, v in table.items()}
for _table in CONVENTIONS.values():  # one-to-one, covering the walker, no name reused across
    assert len(set(_table.values())) == len(_table)
    assert set(jaxgait.SYNTHETIC_JOINTS) <= set(_table)
    assert all(_FROM_CONVENTION[v] == k for k, v in _table.items())
    assert all(_FROM_CONVENTION.get(k, k) == k for k in _table)


def rename(motion: Motion, convention: str) -> Motion:
    """The joints renamed to ``convention`` (a key of :data:`CONVENTIONS`); names the
    convention does not know are kept."""
    table = CONVENTIONS[convention]
    names = tuple(table.get(_synthetic_name(n), n) for n in motion.skeleton.names)
    return dataclasses.replace(motion, skeleton=dataclasses.replace(motion.skeleton, names=names))


def dummy_root(motion: Motion, name: str = "Root") -> Motion:
    """An extra root joint ``name`` under the hips, at the floor, with constant zero rotation.

    The new root carries the translation: its position is the hips' minus their first-frame
    height ``h0`` (so it starts on the floor), the hips sit at the offset ``(0, h0, 0)`` above it.
    :func:`jaxgait.write_bvh` then writes its rotation channels constant (zero) and its position
    channels moving; :func:`write_rig_bvh` with ``static_root=True`` writes it fully static with
    the hips' position channels moving (Character Creator's ``RL_BoneRoot``). ``rename`` turns
    ``"Root"`` into ``RL_BoneRoot``, ``Bip01``, ``joint_Root`` ...
    """
    names, parents, offsets, rot, es_p, es_o = _parts(motion)
    h0 = float(motion.root_positions[0, 1])
    parents = [-1] + [p + 1 if p >= 0 else 0 for p in parents]
    offsets = [np.zeros(3)] + offsets
    offsets[1 + motion.skeleton.parents.index(-1)] = np.array([0.0, h0, 0.0])
    rot = np.concatenate([np.zeros_like(rot[:, :1]), rot], axis=1)
    root = motion.root_positions - np.array([0.0, h0, 0.0])
    return _rebuild(motion, [name] + names, parents, offsets, rot, root,
                    [p + 1 for p in es_p], es_o)


def with_fingers(motion: Motion, seed: int = 0) -> Motion:
    """Hands with 5 three-joint fingers, twist bones, a prop joint, all gently moving.

    ``LeftHand`` / ``RightHand`` (children of the forearms at the wrist, 0.73 of the way to the
    forearm's End Site, which moves to the fingers' tips), ``{Side}Hand{Thumb,Index,Middle,Ring,
    Pinky}{1,2,3}`` with an End Site at each tip, leaf twist bones ``{Side}UpLegTwist`` (half way
    down the thigh) and ``{Side}ForeArmTwist``, and ``RightHandProp``. New joints get small smooth
    rotations (up to 0.25 rad); the walker's joints keep their rotations and positions. Needs
    the walker's names (apply before :func:`rename`).
    """
    rng = np.random.default_rng(seed)
    names, parents, offsets, rot, es_p, es_o = _parts(motion)
    new: list[tuple[str, int, np.ndarray]] = []  # (name, parent index, offset)
    new_sites: list[tuple[int, np.ndarray]] = []

    def add(name, parent, offset):
        new.append((name, parent, np.asarray(offset, np.float64)))
        return len(names) + len(new) - 1

    for side in _SIDES:
        fore = names.index(f"{side}ForeArm")
        k = es_p.index(fore)
        tip = np.asarray(es_o[k])
        del es_p[k], es_o[k]
        along = tip / np.linalg.norm(tip)
        across = np.cross(along, [1.0, 0.0, 0.0])
        if np.linalg.norm(across) < 1e-6:
            across = np.cross(along, [0.0, 1.0, 0.0])
        across /= np.linalg.norm(across)
        hand = add(f"{side}Hand", fore, 0.73 * tip)
        for f, finger in enumerate(_FINGERS):
            base = (0.03 if f == 0 else 0.09) * along + (0.035 - 0.0175 * f) * across
            j = add(f"{side}Hand{finger}1", hand, base)
            for seg, length in ((2, 0.03), (3, 0.025)):
                j = add(f"{side}Hand{finger}{seg}", j, length * along)
            new_sites.append((j, 0.02 * along))
        add(f"{side}ForeArmTwist", fore, 0.5 * 0.73 * tip)
        leg = names.index(f"{side}Leg")
        add(f"{side}UpLegTwist", names.index(f"{side}UpLeg"), 0.5 * offsets[leg])
        if side == "Right":
            add("RightHandProp", hand, 0.08 * along + 0.04 * across)
    extra = _smooth_rotations(rng, motion.n_frames, motion.fps, len(new))
    return _rebuild(
        motion,
        names + [n for n, _, _ in new],
        parents + [p for _, p, _ in new],
        offsets + [o for _, _, o in new],
        np.concatenate([rot, extra], axis=1),
        motion.root_positions,
        es_p + [p for p, _ in new_sites],
        es_o + [o for _, o in new_sites],
    )


def with_tpose(motion: Motion) -> Motion:
    """One frame of the rig's rest pose (every rotation zero, the root at the first frame's
    position) before the take. Apply after :func:`bones_along_x` to get that rig's rest pose."""
    return dataclasses.replace(
        motion,
        root_positions=np.concatenate([motion.root_positions[:1], motion.root_positions]),
        rotations=np.concatenate([np.zeros_like(motion.rotations[:1]), motion.rotations]),
    )


def scaled(motion: Motion, unit: str) -> Motion:
    """The same motion, to be written in ``unit`` (``"m"``, ``"cm"``, ``"mm"``, ``"in"``):
    :func:`write_variant` and :func:`jaxgait.write_bvh` take the unit from ``length_unit``.
    (``read_bvh`` cannot tell inches from centimetres: read those with ``length_unit="in"``.)"""
    if unit not in ("m", "cm", "mm", "in"):
        raise ValueError(f"unit must be m, cm, mm or in, got {unit!r}")
    return dataclasses.replace(motion, length_unit=unit, length_scale=None)


# The rotation that takes +Y to each axis (scipy, independent of jaxgait's own table).
UP_ROTATIONS = {
    "y": Rotation.identity(), "-y": Rotation.from_euler("x", 180, degrees=True),
    "z": Rotation.from_euler("x", 90, degrees=True),
    "-z": Rotation.from_euler("x", -90, degrees=True),
    "x": Rotation.from_euler("z", -90, degrees=True),
    "-x": Rotation.from_euler("z", 90, degrees=True),
}


def up_axis(motion: Motion, axis: str) -> Motion:
    """The same motion in a world whose up axis is ``axis`` (``"z"``, ``"-x"``, ...): every world
    position is rotated by the rotation taking +Y to ``axis`` (the root's rotation and position;
    bones and joint frames unchanged), as a Z-up exporter writes it."""
    q = UP_ROTATIONS[axis].as_matrix()
    rot = motion.rotations.copy()
    root = motion.skeleton.parents.index(-1)
    rot[:, root] = _continuous_rotvecs((q @ _matrices(rot[:, root]))[:, None])[:, 0]
    return dataclasses.replace(motion, rotations=rot, root_positions=motion.root_positions @ q.T)


def start_mid_walk(motion: Motion, steps) -> Motion:
    """The take from its second heel strike to its second last (frames
    ``boundaries[2] .. boundaries[-2]``, both included): it starts and ends walking. ``steps``
    is the take's ``StepSegmentation`` (apply before variants that add frames)."""
    b = np.asarray(steps.boundaries)
    if b.size < 5:
        raise ValueError(f"need at least 4 steps to cut both ends, got boundaries {b.tolist()}")
    return motion.slice(int(b[2]), int(b[-2]) + 1)


def on_treadmill(motion: Motion, heading_deg: float = 30.0, drift: float = 0.05) -> Motion:
    """The same walk on a treadmill: every world position moves with a belt running at the
    walk's mean speed against its direction of travel (the root stays near where it started).
    With `drift`, the belt's speed varies so that everything moves ``drift`` metres back and
    forth along it over the take (one full period, so the mean belt speed is the walk's). The
    belt runs at ``heading_deg`` from +Z about the vertical: the lab's axes need not follow the
    walk. The overground walk is the original one (turned)."""
    root = np.array(motion.root_positions, dtype=np.float64)
    n = motion.n_frames
    t = np.arange(n) / motion.fps
    travel = root[-1] - root[0]
    speed = float(np.hypot(travel[0], travel[2])) / t[-1]
    a = np.deg2rad(heading_deg)
    q = Rotation.from_euler("y", a).as_matrix()  # +Z -> the belt's direction
    # the walk turned to head along the belt's direction first (rotating its root)
    heading = np.arctan2(travel[0], travel[2])
    turn = Rotation.from_euler("y", a - heading).as_matrix()
    rot = motion.rotations.copy()
    r0 = motion.skeleton.parents.index(-1)
    rot[:, r0] = _continuous_rotvecs((turn @ _matrices(rot[:, r0]))[:, None])[:, 0]
    root = (root - root[0] * np.array([1.0, 0.0, 1.0])) @ turn.T
    along = q @ np.array([0.0, 0.0, 1.0])
    sway = drift * np.sin(2 * np.pi * t / t[-1])
    root = root - np.outer(speed * t - sway, along)
    return dataclasses.replace(motion, rotations=rot, root_positions=root)


def curved_walk(motion: Motion, turn_per_metre: float) -> Motion:
    """The take bent into an arc: heading ``psi = k * distance walked`` (the root's velocity and
    rotation turned by ``psi``; a capture set-up too, it moves the world positions)."""
    root = np.asarray(motion.root_positions, dtype=np.float64)
    vel = np.diff(root, axis=0)
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(vel[:, 0], vel[:, 2]))])
    turn = Rotation.from_euler("y", (turn_per_metre * dist)[:, None]).as_matrix()  # (frames, 3, 3)
    new_vel = np.einsum("tab,tb->ta", turn[:-1], vel)
    new_root = np.concatenate([root[:1], root[:1] + np.cumsum(new_vel, axis=0)])
    rot = motion.rotations.copy()
    r0 = motion.skeleton.parents.index(-1)
    rot[:, r0] = _continuous_rotvecs((turn @ _matrices(rot[:, r0]))[:, None])[:, 0]
    return dataclasses.replace(motion, root_positions=new_root, rotations=rot)


def in_place(motion: Motion) -> Motion:
    """The walk as an "in place" export has it: the root's horizontal position held at its
    first frame's (the stance foot then slides back at the body's changing speed)."""
    root = np.array(motion.root_positions, dtype=np.float64)
    root[:, [0, 2]] = root[0, [0, 2]]
    return dataclasses.replace(motion, root_positions=root)


def compose(*variants: Variant) -> Variant:
    """``(motion, steps) -> Motion`` applying ``variants`` (each ``(motion, steps)``) in order."""
    def apply(motion, steps):
        for v in variants:
            motion = v(motion, steps)
        return motion
    return apply


VARIANTS: dict[str, Variant] = {
    "walker": lambda m, s: m,
    "bones_along_x": lambda m, s: bones_along_x(m, seed=1),
    "mixamo": lambda m, s: rename(m, "mixamo"),
    "cc": lambda m, s: rename(m, "cc"),
    "bip": lambda m, s: rename(m, "bip"),
    "bandai": lambda m, s: rename(m, "bandai"),
    "short": lambda m, s: rename(m, "short"),
    "dummy_root": lambda m, s: dummy_root(m),
    "fingers": lambda m, s: with_fingers(m, seed=2),
    "tpose": lambda m, s: with_tpose(m),
    "cm": lambda m, s: scaled(m, "cm"),
    "mm": lambda m, s: scaled(m, "mm"),
    "in": lambda m, s: scaled(m, "in"),
    "mid_walk": start_mid_walk,
    # A Bandai-Namco-like rig: frames along X, Bandai names, cm, a rest-pose frame first.
    "bandai_rig": lambda m, s: scaled(rename(with_tpose(bones_along_x(dummy_root(m), seed=3)),
                                             "bandai"), "cm"),
    # A Character Creator-like rig: fingers, twist bones, a prop, a dummy root, CC names, cm.
    "cc_rig": lambda m, s: scaled(rename(dummy_root(with_fingers(m, seed=4)), "cc"), "cm"),
    # Everything at once, starting mid-walk.
    "all": lambda m, s: scaled(rename(with_tpose(bones_along_x(dummy_root(with_fingers(
        start_mid_walk(m, s), seed=5)), seed=6)), "bip"), "mm"),
}
"""Ready variants by name, each ``(motion, steps) -> Motion`` (fixed seeds: one rig each)."""


# ----------------------------------------------------------------------------------------------
# writing


_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}


def _unit(motion: Motion, length_unit: str | None) -> str:
    unit = length_unit or (motion.length_unit or "m").split()[0]
    if unit not in _METRES:
        raise ValueError(f"length unit {unit!r} is not one of {sorted(_METRES)}")
    return unit


def write_variant(path: str | os.PathLike, motion: Motion,
                  length_unit: str | None = None) -> Path:
    """Write ``motion`` with :func:`jaxgait.write_bvh` (6 root channels, ``ZXY`` rotations) in
    ``length_unit`` (default: the unit :func:`scaled` set, else metres). Returns the path."""
    path = Path(path)
    jaxgait.write_bvh(path, motion, length_unit=_unit(motion, length_unit))
    return path


def write_rig_bvh(path: str | os.PathLike, motion: Motion, length_unit: str | None = None, *,
                  rotation_order: str = "ZXY", translations: str = "root",
                  static_root: bool = False, newline: str = "\n") -> Path:
    """Write a BVH file as other exporters do, independently of :func:`jaxgait.write_bvh`.

    - `rotation_order`: the intrinsic Euler order of every joint's rotation channels
      (``"XYZ"`` means ``R = R_X R_Y R_Z``, channels ``Xrotation Yrotation Zrotation``).
    - `translations`: ``"root"`` (position channels on the root only) or ``"all"`` (every joint
      6 channels, the non-root ones repeating the bone offset, as the Bandai-Namco files).
    - `static_root`: the root (which must have a constant rotation and one child, e.g. from
      :func:`dummy_root`) is written with constant channels at its first-frame position and its
      child gets position channels carrying the motion (Character Creator's ``RL_BoneRoot``).
    """
    path = Path(path)
    unit = _unit(motion, length_unit)
    scale = 1.0 / _METRES[unit]
    skel = motion.skeleton
    if _dfs_order(skel.parents) != list(range(skel.n_joints)):
        raise ValueError("write_rig_bvh needs joints in depth-first order (as the variants give)")
    n_frames = motion.n_frames
    local = _matrices(motion.rotations)
    trans = np.broadcast_to(skel.offsets, (n_frames,) + skel.offsets.shape).copy()
    trans[:, 0] = motion.root_positions
    moving = {0}
    if static_root:
        kids = skel.children(0)
        if len(kids) != 1 or np.ptp(motion.rotations[:, 0], axis=0).max() > 1e-12:
            raise ValueError("static_root needs a root with one child and a constant rotation")
        child = kids[0]
        root0 = motion.root_positions[0]
        trans[:, child] = (motion.root_positions - root0) @ local[0, 0] + skel.offsets[child]
        trans[:, 0] = root0
        moving = {0, child}
    axes = [{"X": 0, "Y": 1, "Z": 2}[a] for a in rotation_order]
    with warnings.catch_warnings():  # gimbal lock: angles stay exact for the product
        warnings.simplefilter("ignore")
        euler = np.degrees(Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler(
            rotation_order.upper())).reshape(n_frames, skel.n_joints, 3)
    rot_channels = " ".join(f"{'XYZ'[a]}rotation" for a in axes)
    es = {j: [o for p, o in zip(skel.end_site_parents, skel.end_site_offsets) if p == j]
          for j in range(skel.n_joints)}

    def nums(v):
        return " ".join(f"{x * scale:.10g}" for x in v)

    lines, columns, depth_of = ["HIERARCHY"], [], {}
    open_stack: list[int] = []
    for j, p in enumerate(skel.parents):
        while open_stack and open_stack[-1] != p:
            lines.append("\t" * depth_of[open_stack.pop()] + "}")
        depth_of[j] = d = len(open_stack)
        ind = "\t" * d
        lines += [f"{ind}{'ROOT' if p < 0 else 'JOINT'} {skel.names[j]}", f"{ind}{{",
                  f"{ind}\tOFFSET {nums(trans[0, j] if j in moving else skel.offsets[j])}"]
        if j in moving or translations == "all":
            lines.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot_channels}")
            columns.append(trans[:, j] * scale)
        else:
            lines.append(f"{ind}\tCHANNELS 3 {rot_channels}")
        columns.append(euler[:, j])
        for o in es[j]:
            lines += [f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {nums(o)}", f"{ind}\t}}"]
        open_stack.append(j)
    while open_stack:
        lines.append("\t" * depth_of[open_stack.pop()] + "}")
    values = np.concatenate(columns, axis=1)
    lines += ["MOTION", f"Frames: {n_frames}", f"Frame Time: {1.0 / motion.fps:.10g}"]
    lines += [" ".join(f"{x:.10g}" for x in row) for row in values]
    path.write_text(newline.join(lines) + newline, encoding="utf-8", newline="")
    return path


def variant_database_entries(
    tmp_dir: str | os.PathLike,
    variant_fn: Variant | str = "walker",
    subjects: int | Iterable[int] = 2,
    styles: Sequence[str] = ("slow", "normal", "fast"),
    takes: int = 1,
    fps: float = 30.0,
    *,
    key: jax.Array | None = None,
    writer: Callable[[Path, Motion], object] = write_variant,
) -> list[tuple[Path, str, str]]:
    """Write a small synthetic database through a variant; entries for ``build_database``.

    Subject ``i`` (``jaxgait.synthetic_subject(i, key=key)``, named ``f"s{i:02d}"``) walks
    ``takes`` takes of each style (``jaxgait.synthetic_take(subject, style, take=k, key=key,
    fps=fps)``); each take goes through ``variant_fn(motion, steps)`` (a callable or a key of
    :data:`VARIANTS`) and is written by ``writer(path, motion)`` to
    ``tmp_dir / f"{subject}_{style}_{k}.bvh"``. ``key`` defaults to ``jax.random.key(0)``.

    **Returns:** ``[(path, subject, style), ...]``, ready for
    ``jaxgait.build_database(db_path, entries)`` (pass ``length_unit="in"`` for inches).

    ```python
    entries = variant_database_entries(tmp_path, "bandai_rig", subjects=3, styles=("slow",))
    report = jaxgait.build_database(tmp_path / "db.h5", entries, progress=False)
    ```
    """
    fn = VARIANTS[variant_fn] if isinstance(variant_fn, str) else variant_fn
    key = jax.random.key(0) if key is None else key
    indices = range(subjects) if isinstance(subjects, int) else list(subjects)
    tmp_dir = Path(tmp_dir)
    tmp_dir.mkdir(parents=True, exist_ok=True)
    entries = []
    for i in indices:
        subject = jaxgait.synthetic_subject(i, key=key)
        name = f"s{i:02d}"
        for style in styles:
            for k in range(takes):
                motion, steps = jaxgait.synthetic_take(subject, style, take=k, key=key, fps=fps)
                path = tmp_dir / f"{name}_{style}_{k}.bvh"
                writer(path, fn(motion, steps))
                entries.append((path, name, style))
    return entries
