"""BVH motion files: :func:`read_bvh` and :func:`write_bvh` (host side, numpy).

The reader accepts any hierarchy (one ROOT), End Sites, 0 to 6 channels per joint in any order,
any rotation channel order, CRLF / LF / CR line ends, tabs or spaces. Rotation channels are
intrinsic Euler angles in degrees applied in the order listed (``Zrotation Xrotation Yrotation``
means ``R = R_Z @ R_X @ R_Y``); position channels *replace* the joint's OFFSET (the common
reading of the format, and what ``bvhio``, Blender and MotionBuilder do).

Position channels on non-root joints
------------------------------------
A :class:`jaxgait.Motion` carries a translation over time only for its root. So:

- constant position channels on a non-root joint (e.g. the Bandai-Namco files, where every joint
  has 6 channels and the non-root ones repeat the bone offset) become that joint's offset
  ("constant": within 1e-3 of a median bone, the round-off of exporters that compute them);
- changing position channels on a non-root joint (e.g. ``Hips`` below a dummy ``joint_Root``)
  make that joint the root: its ancestors' transforms are folded, frame by frame, into its root
  position and rotation, and the ancestors are removed from the skeleton (every remaining joint
  keeps its world position exactly). Where several joints move (a prop or an IK target beside
  the body), the one with the largest subtree is the body; the joints outside its subtree are
  left out with a warning naming them;
- a changing translation below that joint (a stretching bone) cannot be represented and raises
  :class:`BVHError` naming the joint (never silently dropped).

Length unit
-----------
Lengths are stored in metres; ``Motion.length_scale`` is the file's metres per unit and
``Motion.length_unit`` says how it was chosen (its first word is the unit name, which
:func:`write_bvh` and the database read): ``"cm"`` when given, ``"in (inferred)"`` when inferred,
``"0.0254 m/unit"`` for an explicit numeric scale. The units :func:`read_bvh` knows are
``LENGTH_UNITS``: m, cm, mm, in (alias inch), ft and cmu (the "CMU units" of the widely used CMU
BVH conversions, 1 unit = 0.056444 m).

Without ``length_unit`` the unit is inferred from the size of the *body*, not of the rig (names,
bone axes, joint counts, dummy roots and finger chains differ from rig to rig; the person does
not). The size is measured in file units, with the file's own rotations: for up to 64 evenly
spaced frames, forward kinematics gives the world positions of all joints and End Sites, the
frame's size is the largest of its three axis-aligned extents (``max_a (max_j x_ja - min_j x_ja)``),
and the body's size is the median over those frames. A file with no frame is measured in its rest
pose (every rotation zero, the OFFSETs). For an adult that size is close to the stature (toe to
head joint: 1.3 to 1.8 m on the real and synthetic walks we have), whether walking (along the
vertical), standing, or in a T-pose (arm span ~ height), whatever axis is up and whatever axis
the bones lie along. The unit chosen is the one of m, cm, mm, in, ft, cmu that puts that size
closest to ``1.5 m`` in log ratio; a size more than 3 times off in every unit raises
:class:`jaxgait.BVHError` naming the file.

Limits: the rule assumes one adult-sized figure, and neighbouring units are only 2.2 to 5.4
times apart (cm, in, cmu, ft, m) or 10 (mm, cm). A body in cm that measures under ~0.94 m (a
child, a crouch, a crawl, a sitting pose, a skeleton without legs or head) reads as inches; one
in inches under ~1.0 m reads as cmu; a very tall body (or one with long props) can read as the
next smaller unit. For such files pass ``length_unit=`` (a unit name, or metres per unit).

Up axis
-------
jaxgait works Y-up. Motion capture is also stored Z-up (3ds Max, some Blender and Unreal
exports) or, rarely, along another axis; without ``up_axis`` :func:`read_bvh` infers it from
the body: over the frames used for the size, the mean vector from the midpoint of the two
ankles (:func:`jaxgait.find_feet`, or ``feet=``) to the joint their chains meet at (the pelvis)
points up, about 0.9 m along the vertical and a few centimetres along each horizontal. The up
axis is the signed coordinate axis of that vector's largest component, accepted when that
component is at least twice each other one. A file whose up axis is not +Y is turned to Y-up by
one fixed rotation of the world (the root's rotation and position; every bone and joint frame is
kept), and ``Motion.up_axis`` records the source axis so that :func:`write_bvh` can write it
back. Without feet, or without a clear vertical, +Y is assumed (with a warning when the body's
largest extent lies along another axis); pass ``up_axis=`` then.

Parsing is linear in the file size and the MOTION block is converted by numpy in one call; the
frame count in the header is checked against the data, never used to allocate memory.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import re
import warnings
from pathlib import Path
from typing import Literal

import numpy as np

from ..errors import BVHError, ConfigurationError
from ..motion._motion import Motion, Skeleton, matrices_to_continuous_expmaps
from ..motion._rig import axis_matrices, to_source
from ._atomic import atomic_path

__all__ = ["read_bvh", "write_bvh", "LENGTH_UNITS"]

LENGTH_UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "in": 0.0254,
    "inch": 0.0254,
    "ft": 0.3048,
    "cmu": 0.056444,
}
"""Metres per unit for the length units :func:`read_bvh` and :func:`write_bvh` accept."""

_INFERRED_UNITS = ("m", "cm", "mm", "in", "ft", "cmu")
# The body size the inference aims at. Not the stature: the measure stops at the skeleton's top
# joint or End Site (often the head joint, below the crown) and at the toe joints. Measured
# (2026-06) on real adult walks: 1.28-1.33 m (Bandai-Namco dataset-2, top at Head), 1.58-1.76 m
# (CMU via iClone); the synthetic walker 1.78 m, its T-pose 1.80 m. 1.5 m is the geometric
# middle, which keeps every one of them >= 1.2x from the boundary to the next unit.
_ADULT_SIZE_M = 1.5
_IMPLAUSIBLE_FACTOR = 3.0  # a body size this far (ratio) from _ADULT_SIZE_M in every unit
_SIZE_FRAMES = 64  # frames the body size is measured on (evenly spaced)

_CHANNELS = {
    "xposition": ("p", 0),
    "yposition": ("p", 1),
    "zposition": ("p", 2),
    "xrotation": ("r", 0),
    "yrotation": ("r", 1),
    "zrotation": ("r", 2),
}
_FRAMES_RE = re.compile(r"^\s*frames\s*:?\s*(\S*)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*frame\s+time\s*:?\s*(\S*)\s*$", re.IGNORECASE)
_FRAME_TIME_RANGE = (1e-5, 10.0)  # seconds: 100000 fps .. 0.1 fps
_MAX_VALUE = 1e9  # channel values beyond: 1000 km in mm, or 3 million turns


class _Joint:
    __slots__ = ("name", "parent", "offset", "channels", "line")

    def __init__(self, name, parent, line):
        self.name = name
        self.parent = parent
        self.offset = None
        self.channels = None
        self.line = line


# ----------------------------------------------------------------------------------------------
# reading


def _parse_hierarchy(lines: list[str], end: int, path):
    """Parse lines[0:end] (the HIERARCHY part). Returns joints and end sites (parent, offset)."""
    toks: list[tuple[str, int]] = []
    for i in range(end):
        parts = lines[i].split()
        if not parts:
            continue
        lineno = i + 1
        if parts[0].upper() in ("ROOT", "JOINT"):
            rest = parts[1:]
            brace = bool(rest) and rest[-1] == "{"
            if brace:
                rest = rest[:-1]
            if not rest:
                raise BVHError(f"{parts[0]} without a joint name", path=path, line=lineno)
            toks.append((parts[0].upper(), lineno))
            toks.append((" ".join(rest), lineno))
            if brace:
                toks.append(("{", lineno))
        else:
            toks.extend((p, lineno) for p in parts)
    last_line = end if end > 0 else 1
    pos = 0

    def take(what: str) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(toks):
            raise BVHError(
                f"the file ends inside the HIERARCHY while expecting {what} (truncated file?)",
                path=path,
                line=last_line,
            )
        tok = toks[pos]
        pos += 1
        return tok

    def expect(word: str) -> int:
        tok, ln = take(repr(word))
        if tok.upper() != word.upper():
            raise BVHError(f"expected {word!r}, found {tok!r}", path=path, line=ln)
        return ln

    def numbers(n: int, what: str, ln0: int) -> list[float]:
        out = []
        for _ in range(n):
            tok, ln = take(f"{n} numbers after {what}")
            try:
                x = float(tok)
            except ValueError:
                raise BVHError(
                    f"{what} needs {n} numbers, found {tok!r}", path=path, line=ln
                ) from None
            if not math.isfinite(x):
                raise BVHError(f"{what} value {tok!r} is not finite", path=path, line=ln)
            out.append(x)
        return out

    expect("HIERARCHY")
    tok, ln = take("ROOT")
    if tok != "ROOT":
        raise BVHError(f"expected 'ROOT' after HIERARCHY, found {tok!r}", path=path, line=ln)
    name, ln = take("the root's name")
    joints: list[_Joint] = []
    end_sites: list[tuple[int, list[float], int]] = []
    stack: list[int] = []  # open joints (indices); -2 marks an open End Site

    def open_joint(name, ln):
        if any(j.name == name for j in joints):
            raise BVHError(f"joint name {name!r} is used twice", path=path, line=ln)
        parent = stack[-1] if stack else -1
        joints.append(_Joint(name, parent, ln))
        expect("{")
        stack.append(len(joints) - 1)

    open_joint(name, ln)
    while stack:
        j = joints[stack[-1]]
        tok, ln = take("'}' closing joint " + repr(j.name))
        key = tok.upper()
        if key == "OFFSET":
            if j.offset is not None:
                raise BVHError(f"joint {j.name!r} has two OFFSETs", path=path, line=ln)
            j.offset = numbers(3, "OFFSET", ln)
        elif key == "CHANNELS":
            if j.channels is not None:
                raise BVHError(f"joint {j.name!r} has two CHANNELS lines", path=path, line=ln)
            count_tok, cln = take("the channel count")
            try:
                count = int(count_tok)
            except ValueError:
                raise BVHError(
                    f"CHANNELS needs a channel count, found {count_tok!r}", path=path, line=cln
                ) from None
            if not 0 <= count <= 6:
                raise BVHError(
                    f"joint {j.name!r} declares {count} channels; a joint has 0 to 6",
                    path=path,
                    line=cln,
                )
            chans = []
            for _ in range(count):
                c, cl = take(f"{count} channel names")
                if cl == cln and c.lower() not in _CHANNELS and c[1:].lower() in (
                        "position", "rotation"):
                    raise BVHError(
                        f"joint {j.name!r}: unknown channel {c!r}; channels are Xposition, "
                        "Yposition, Zposition, Xrotation, Yrotation, Zrotation",
                        path=path, line=cln)
                if c.lower() not in _CHANNELS or cl != cln:
                    raise BVHError(
                        f"joint {j.name!r}: CHANNELS {count} is followed by "
                        f"{len(chans)} channel names then {c!r}; the count must equal the "
                        "number of names (Xposition, Yposition, Zposition, Xrotation, "
                        "Yrotation, Zrotation)",
                        path=path,
                        line=cln,
                    )
                if c.lower() in chans:
                    raise BVHError(f"joint {j.name!r} repeats channel {c}", path=path, line=cl)
                chans.append(c.lower())
            if pos < len(toks) and toks[pos][1] == cln:
                raise BVHError(
                    f"joint {j.name!r}: CHANNELS {count} is followed by more than {count} "
                    f"channel names ({toks[pos][0]!r}); fix the count",
                    path=path,
                    line=cln,
                )
            j.channels = chans
        elif key == "JOINT":
            name, nln = take("a joint name")
            _check_complete(j, path)
            open_joint(name, nln)
        elif key == "END":
            site, sln = take("'Site'")
            if site.upper() != "SITE":
                raise BVHError(f"expected 'End Site', found 'End {site}'", path=path, line=sln)
            _check_complete(j, path)
            expect("{")
            expect("OFFSET")
            off = numbers(3, "End Site OFFSET", ln)
            expect("}")
            end_sites.append((stack[-1], off, ln))
        elif key == "}":
            _check_complete(j, path)
            stack.pop()
        else:
            raise BVHError(
                f"unexpected {tok!r} inside joint {j.name!r} (expected OFFSET, CHANNELS, "
                "JOINT, End Site or '}')",
                path=path,
                line=ln,
            )
    if pos < len(toks):
        tok, ln = toks[pos]
        if tok == "ROOT":
            raise BVHError(
                "a second ROOT: files with several skeletons are not supported; split the file",
                path=path,
                line=ln,
            )
        raise BVHError(f"unexpected {tok!r} after the hierarchy's end", path=path, line=ln)
    return joints, end_sites


def _check_complete(j: _Joint, path) -> None:
    if j.offset is None:
        raise BVHError(f"joint {j.name!r} has no OFFSET", path=path, line=j.line)
    if j.channels is None:
        j.channels = []


def _parse_motion(lines: list[str], start: int, n_channels: int, path):
    """Parse 'Frames:', 'Frame Time:' and the frame lines after the MOTION line (index start)."""
    i = start + 1
    header = []
    while len(header) < 2 and i < len(lines):
        if lines[i].strip():
            header.append(i)
        i += 1
    if len(header) < 2:
        raise BVHError(
            "the MOTION section needs 'Frames: N' and 'Frame Time: dt' lines (truncated file?)",
            path=path,
            line=len(lines),
        )
    m = _FRAMES_RE.match(lines[header[0]])
    try:
        if m is None:
            raise ValueError
        n_frames = int(m.group(1))
        if n_frames < 0:
            raise ValueError
    except ValueError:
        raise BVHError(
            f"expected 'Frames: N' with N a whole number >= 0, found {lines[header[0]].strip()!r}",
            path=path,
            line=header[0] + 1,
        ) from None
    m = _FRAME_TIME_RE.match(lines[header[1]])
    try:
        if m is None:
            raise ValueError
        frame_time = float(m.group(1))
        if not (math.isfinite(frame_time) and _FRAME_TIME_RANGE[0] <= frame_time
                <= _FRAME_TIME_RANGE[1]):
            raise ValueError
    except ValueError:
        raise BVHError(
            f"expected 'Frame Time: dt' with {_FRAME_TIME_RANGE[0]:g} <= dt <= "
            f"{_FRAME_TIME_RANGE[1]:g} seconds (a frame rate of 0.1 to 100000 fps), found "
            f"{lines[header[1]].strip()!r}",
            path=path,
            line=header[1] + 1,
        ) from None
    data_idx = [k for k in range(i, len(lines)) if lines[k].strip()]
    if len(data_idx) < n_frames:
        last = data_idx[-1] + 1 if data_idx else header[1] + 1
        raise BVHError(
            f"the header says Frames: {n_frames} but only {len(data_idx)} frame lines follow "
            "(truncated file?)",
            path=path,
            line=last,
        )
    if len(data_idx) > n_frames:
        raise BVHError(
            f"frame count mismatch: the header says Frames: {n_frames} but "
            f"{len(data_idx)} frame lines follow; line {data_idx[n_frames] + 1} is frame "
            f"{n_frames + 1}. Fix the 'Frames:' line.",
            path=path,
            line=header[0] + 1,
        )
    rows = [lines[k].split() for k in data_idx]
    counts = np.fromiter(map(len, rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(counts != n_channels)
    if bad.size:
        k = int(bad[0])
        raise BVHError(
            f"frame {k + 1} has {counts[k]} values but the HIERARCHY declares "
            f"{n_channels} channels",
            path=path,
            line=data_idx[k] + 1,
        )
    flat = [tok for row in rows for tok in row]
    try:
        values = np.array(flat, dtype=np.float64).reshape(len(rows), n_channels)
    except ValueError:
        for k, row in enumerate(rows):
            for tok in row:
                try:
                    float(tok)
                except ValueError:
                    raise BVHError(
                        f"frame {k + 1}: {tok!r} is not a number", path=path, line=data_idx[k] + 1
                    ) from None
        raise  # pragma: no cover - numpy and float() disagree
    finite = np.isfinite(values)
    if not finite.all():
        k = int(np.flatnonzero(~finite.all(axis=1))[0])
        c = int(np.flatnonzero(~finite[k])[0])
        raise BVHError(
            f"frame {k + 1}, channel {c + 1}: value {rows[k][c]!r} is not finite",
            path=path,
            line=data_idx[k] + 1,
        )
    huge = np.abs(values) > _MAX_VALUE
    if huge.any():  # no unit makes these a body's positions or angles; products would overflow
        k = int(np.flatnonzero(huge.any(axis=1))[0])
        c = int(np.flatnonzero(huge[k])[0])
        raise BVHError(
            f"frame {k + 1}, channel {c + 1}: value {rows[k][c]!r} is out of range (a "
            f"position or angle of magnitude above {_MAX_VALUE:g})",
            path=path,
            line=data_idx[k] + 1,
        )
    return values, frame_time


def _body_size(parents, offsets, local, es_parents, es_offsets) -> float:
    """Median over <= 64 evenly spaced frames of the largest axis extent of all joints and End
    Sites (file units), by forward kinematics of the local rotations `local` (frames, J, 3, 3)
    with constant `offsets` (J, 3); the rest pose (identity rotations) when there is no frame."""
    n_joints = len(parents)
    if local.shape[0] == 0:
        local = np.broadcast_to(np.eye(3), (1, n_joints, 3, 3))
    idx = np.unique(np.linspace(0, local.shape[0] - 1, _SIZE_FRAMES).round().astype(int))
    rot, pos = _world_points(parents, offsets, local[idx])
    points = [pos]
    if len(es_parents):
        es_p = list(es_parents)
        points.append(pos[:, es_p] + np.einsum("tjab,jb->tja", rot[:, es_p], es_offsets))
    points = np.concatenate(points, axis=1)
    extent = np.max(points.max(axis=1) - points.min(axis=1), axis=-1)  # (frames,)
    return float(np.median(extent))


def _parse_unit(length_unit) -> tuple[float, str]:
    """``(metres per unit, label)`` of an explicit unit name or metres-per-unit number."""
    if isinstance(length_unit, (int, float, np.integer, np.floating)) and not isinstance(
        length_unit, (bool, np.bool_)
    ):
        x = float(length_unit)
        if not (math.isfinite(x) and x > 0):
            raise ConfigurationError(
                f"length_unit={length_unit!r}: a numeric length_unit is the metres per file "
                "unit and must be a positive finite number (e.g. 0.0254 for inches)"
            )
        return x, f"{x:.12g} m/unit"
    if isinstance(length_unit, str):
        unit = length_unit.strip().lower()
        if unit in LENGTH_UNITS:
            unit = "in" if unit == "inch" else unit
            return LENGTH_UNITS[unit], unit
    raise ConfigurationError(
        f"length_unit {length_unit!r} is not one of {sorted(LENGTH_UNITS)} (case-insensitive); "
        "pass one of those names, a positive number of metres per file unit (e.g. 0.0254), or "
        "None to infer it from the body's size"
    )


def _infer_unit(size: float, path) -> tuple[float, str]:
    """The unit of ``_INFERRED_UNITS`` that puts a body of `size` file units closest to an
    adult's size in log ratio (see the module documentation)."""
    if not (math.isfinite(size) and size > 0):
        raise BVHError(
            f"cannot infer the length unit: the body has no extent ({size:g} file units); pass "
            f"length_unit= (one of {sorted(LENGTH_UNITS)}, or metres per file unit)",
            path=path,
        )
    off = {u: abs(math.log(size * LENGTH_UNITS[u] / _ADULT_SIZE_M)) for u in _INFERRED_UNITS}
    unit = min(off, key=off.get)
    if off[unit] > math.log(_IMPLAUSIBLE_FACTOR):
        raise BVHError(
            f"cannot infer the length unit: the body measures {size:.4g} file units (median "
            "largest extent of its joints), more than "
            f"{_IMPLAUSIBLE_FACTOR:g} times off an adult's ~{_ADULT_SIZE_M:g} m in every unit "
            f"({', '.join(f'{u}: {size * LENGTH_UNITS[u]:.3g} m' for u in _INFERRED_UNITS)}); "
            f"pass length_unit= (one of {sorted(LENGTH_UNITS)}, or metres per file unit)",
            path=path,
        )
    return LENGTH_UNITS[unit], f"{unit} (inferred)"


UP_AXES = ("y", "z", "x", "-y", "-z", "-x")
"""The up axes :func:`read_bvh` and :func:`write_bvh` accept (``"+z"`` is ``"z"``)."""

# The rotation Q that takes each source up axis to +Y (a proper rotation: handedness kept).
_TO_Y_UP = {
    "y": np.eye(3),
    "-y": np.diag([1.0, -1.0, -1.0]),
    "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "-z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "x": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "-x": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}


def _parse_up_axis(up_axis, what: str = "up_axis") -> str:
    if isinstance(up_axis, str):
        a = up_axis.strip().lower().lstrip("+")
        if a in _TO_Y_UP:
            return a
    raise ConfigurationError(
        f"{what}={up_axis!r}: pass one of {', '.join(UP_AXES)} (the file's up axis), or None "
        "to infer it from the body"
    )


def _world_points(parents, offsets, local):
    """World positions `(frames, joints, 3)` (root at the origin) of local rotations
    `(frames, joints, 3, 3)` with constant `offsets`: the library's one forward kinematics."""
    from ..motion._kinematics import compose_transforms

    local = np.asarray(local, np.float64)
    return compose_transforms(parents, local, offsets, np.zeros((local.shape[0], 3)), np)


def _infer_up_axis(names, parents, offsets, local, es_parents, feet, path) -> str:
    """The signed axis from the ankles' midpoint to the pelvis (module documentation)."""
    import warnings

    from ..errors import JaxgaitError
    from ..motion._feet import foot_joints

    if local.shape[0] == 0:
        return "y"
    idx = np.unique(np.linspace(0, local.shape[0] - 1, _SIZE_FRAMES).round().astype(int))
    _, pos = _world_points(parents, offsets, local[idx])
    try:
        (left, _, _), (right, _, _) = foot_joints(names, parents, es_parents, feet=feet)
    except JaxgaitError:
        extent = np.median(pos.max(axis=1) - pos.min(axis=1), axis=0)
        if not np.any(extent > 0):
            warnings.warn(f"{path}: no feet found and the body's joints all lie at one point "
                          f"({len(names)} joint{'s' if len(names) != 1 else ''}), so its up "
                          "axis cannot be told; assuming +Y: pass up_axis= if it is another",
                          stacklevel=3)
        elif int(np.argmax(extent)) != 1:
            warnings.warn(f"{path}: no feet found to tell the up axis; assuming +Y although the "
                          f"body is largest along {'XYZ'[int(np.argmax(extent))]}: pass "
                          "up_axis= (and feet= to name the feet)", stacklevel=3)
        return "y"

    def chain(j):
        out = []
        while j >= 0:
            out.append(j)
            j = parents[j]
        return out

    right_chain = set(chain(right))
    pelvis = next(j for j in chain(left) if j in right_chain)
    v = np.mean(pos[:, pelvis] - 0.5 * (pos[:, left] + pos[:, right]), axis=0)
    a = int(np.argmax(np.abs(v)))
    others = np.delete(np.abs(v), a)
    if not np.abs(v[a]) >= 2.0 * others.max() or not np.abs(v[a]) > 0:
        warnings.warn(f"{path}: cannot tell the up axis (mean pelvis - ankles vector "
                      f"{np.round(v, 4).tolist()} in file units); assuming +Y: pass up_axis=",
                      stacklevel=3)
        return "y"
    return ("" if v[a] > 0 else "-") + "xyz"[a]


def _decode_text(raw: bytes) -> str:
    """UTF-8 text (a byte-order mark allowed); a line that is not UTF-8 is read as Latin-1, the
    usual encoding of older exporters, line by line, so that one stray byte does not change how
    the names on every other line read."""
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        pass
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    out = []
    for line in raw.splitlines(keepends=True):
        try:
            out.append(line.decode("utf-8"))
        except UnicodeDecodeError:
            out.append(line.decode("latin-1"))
    return "".join(out)


def read_bvh(
    path: str | os.PathLike,
    *,
    length_unit: str | float | None = None,
    up_axis: str | None = None,
    feet=None,
) -> Motion:
    """Read a BVH file into a :class:`jaxgait.Motion` (metres, exponential maps, continuous).

    A joint with rotation channels ``(a_1, a_2, a_3)`` about axes ``(A_1, A_2, A_3)`` (in the
    order listed) gets the local rotation ``R = R_{A_1}(a_1) R_{A_2}(a_2) R_{A_3}(a_3)``,
    stored as the exponential map ``r`` with ``exp([r]_x) = R``, chosen frame to frame closest
    to the previous frame's (Grassia 1998) so that the series is continuous. See the module
    documentation for position channels on non-root joints and the length unit.

    **Arguments:**

    - `path`: the ``.bvh`` file.
    - `length_unit`: the file's length unit: a name of ``LENGTH_UNITS`` (``"m"``, ``"cm"``,
      ``"mm"``, ``"in"``/``"inch"``, ``"ft"``, ``"cmu"``; case-insensitive), a positive number
      of metres per file unit (e.g. ``0.0254``), or ``None`` to infer it from the body's size
      (module documentation). Recorded in ``Motion.length_unit`` and ``Motion.length_scale``.
    - `up_axis`: the file's up axis, one of ``UP_AXES`` (``"y"``, ``"z"``, ``"x"``, ``"-y"``,
      ``"-z"``, ``"-x"``), or ``None`` to infer it from the body (module documentation). The
      motion returned is Y-up; ``Motion.up_axis`` records the file's axis.
    - `feet`: the foot joints, as for :func:`jaxgait.find_feet`, when their names are not
      recognised (used only to infer the up axis here).

    **Returns:** a :class:`jaxgait.Motion` with `root_positions` `(frames, 3)` and `rotations`
    `(frames, joints, 3)`; joints in the file's order (less folded static ancestors).

    **Raises:** :class:`jaxgait.BVHError` (naming the file and line) for malformed files and
    for bodies whose unit cannot be inferred; :class:`jaxgait.ConfigurationError` for a bad
    `length_unit`.

    ```python
    motion = jaxgait.read_bvh("walk.bvh")            # e.g. Motion(273 frames at 30 fps, ...)
    motion.length_unit, motion.length_scale           # ("cm (inferred)", 0.01)
    inches = jaxgait.read_bvh("walk.bvh", length_unit="in")   # or length_unit=0.0254
    motion.up_axis                                    # "y" ("z" for a Z-up file, now Y-up)
    ```
    """
    path = Path(path)
    raw = path.read_bytes()
    text = _decode_text(raw)
    if "\x00" in text:
        raise BVHError("the file contains NUL bytes: not a text BVH file", path=path,
                       line=len(text[: text.index("\x00") + 1].splitlines()))
    lines = text.splitlines()
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_at is None:
        # Parse the hierarchy anyway: a truncated hierarchy gets the more precise message.
        _parse_hierarchy(lines, len(lines), path)
        raise BVHError(
            "no MOTION section after the HIERARCHY (truncated file?)", path=path, line=len(lines)
        )
    joints, end_sites = _parse_hierarchy(lines, motion_at, path)
    n_channels = sum(len(j.channels) for j in joints)
    values, frame_time = _parse_motion(lines, motion_at, n_channels, path)
    n_frames, n_joints = values.shape[0], len(joints)

    # Local translation (file units) and rotation matrix of every joint, every frame.
    trans = np.empty((n_frames, n_joints, 3))
    local = np.empty((n_frames, n_joints, 3, 3))
    col = 0
    for k, j in enumerate(joints):
        trans[:, k] = j.offset
        m = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
        for c in j.channels:
            kind, axis = _CHANNELS[c]
            if kind == "p":
                trans[:, k, axis] = values[:, col]
            else:
                m = m @ axis_matrices(axis, np.deg2rad(values[:, col]))
            col += 1
        local[:, k] = m

    # A bone's length: the median over non-root joints of its OFFSET or, for joints whose
    # OFFSET is zero and whose position channels carry it, of its first frame's translation.
    bones = [float(np.linalg.norm(j.offset)) for j in joints[1:]]
    if n_frames:
        bones = [b or float(np.linalg.norm(trans[0, k + 1])) for k, b in enumerate(bones)]
    bone = float(np.median(bones)) if bones else 0.0

    def constant(a: np.ndarray, scale: float) -> bool:
        # Constant up to printing round-off (1e-6 relative) or to an exporter's float32 round-off
        # (local translations computed from world transforms: 1e-3 of a median bone, 0.15 mm on
        # a 15 cm bone): such channels become an offset (their first frame).
        tol = max(1e-6 * max(1.0, scale), 1e-3 * bone)
        return n_frames == 0 or float(np.max(np.ptp(a, axis=0))) <= tol

    parents = [j.parent for j in joints]
    moving = [
        k
        for k in range(1, n_joints)
        if not constant(trans[:, k], float(np.max(np.abs(trans[:, k]), initial=0.0)))
    ]
    root = 0
    if moving:
        # The moving joint that carries the body (the largest subtree; a prop or an IK target
        # beside it may move too) becomes the root; everything outside its subtree is dropped.
        size = [sum(1 for c in range(n_joints) if c == m or _below(parents, c, m))
                for m in moving]
        k = moving[int(np.argmax(size))]
        inside = [m for m in moving if m != k and _below(parents, m, k)]
        if inside:
            raise BVHError(
                f"joint {joints[inside[0]].name!r} has position channels that change over time, "
                f"below the moving joint {joints[k].name!r} (joints "
                f"{[joints[m].name for m in [k, *inside]]} all have changing positions); "
                "jaxgait's Motion stores a translation over time only for the root. Remove "
                "those channels or make that joint the ROOT.",
                path=path,
                line=joints[inside[0]].line,
            )
        chain = []
        a = parents[k]
        while a >= 0:
            chain.append(a)
            a = parents[a]
        chain.reverse()  # root ... parent of k
        dropped = [joints[c].name for c in range(n_joints)
                   if c != k and not _below(parents, c, k) and c not in chain]
        if dropped:
            warnings.warn(
                f"{path}: joint {joints[k].name!r} moves and becomes the root; the joints "
                f"beside it, {dropped}, are left out (props or targets)", stacklevel=2)
        # Fold the chain above k into k's root position and rotation, frame by frame
        # (vectorised over frames).
        rot = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
        pos = np.zeros((n_frames, 3))
        for a in chain:
            pos = pos + np.einsum("tab,tb->ta", rot, trans[:, a])
            rot = rot @ local[:, a]
        trans[:, k] = pos + np.einsum("tab,tb->ta", rot, trans[:, k])
        local[:, k] = rot @ local[:, k]
        root = k
    # Keep joint `root` and its subtree (everything, when root == 0).
    keep = [c for c in range(n_joints) if c == root or _below(parents, c, root)]
    new_index = {old: i for i, old in enumerate(keep)}
    new_parents = [-1 if c == root else new_index[parents[c]] for c in keep]
    # Offsets: the (constant) local translations, i.e. position channels where present.
    if n_frames:
        offsets = np.array(trans[0, keep], dtype=np.float64)
    else:
        offsets = np.array([joints[c].offset for c in keep], dtype=np.float64)
    es = [(new_index[p], off) for p, off, _ in end_sites if p in new_index]
    es_parents = [p for p, _ in es]
    es_offsets = np.array([off for _, off in es], dtype=np.float64).reshape(-1, 3)

    root_translation = trans[:, root]
    if root == 0 and n_frames and not any(_CHANNELS[c][0] == "p" for c in joints[0].channels):
        root_translation = np.broadcast_to(np.asarray(joints[0].offset), (n_frames, 3))
    if root != 0:
        offsets[0] = joints[root].offset
    local_kept = local[:, keep]
    if length_unit is None:
        size = _body_size(new_parents, offsets, local_kept, es_parents, es_offsets)
        metres, unit = _infer_unit(size, path)
    else:
        metres, unit = _parse_unit(length_unit)

    skeleton = Skeleton(
        names=tuple(joints[c].name for c in keep),
        parents=tuple(new_parents),
        offsets=offsets * metres,
        end_site_parents=tuple(es_parents),
        end_site_offsets=es_offsets * metres,
    )
    fps = 1.0 / frame_time
    if abs(fps - round(fps)) < 1e-4 * fps:  # "Frame Time: 0.0333333" means 30 fps
        fps = float(round(fps))
    names = tuple(joints[c].name for c in keep)
    if up_axis is None:
        up = _infer_up_axis(names, new_parents, offsets, local_kept, es_parents, feet, path)
    else:
        up = _parse_up_axis(up_axis)
    root_translation = np.array(root_translation) * metres
    if up != "y":  # one rotation of the world: the root's rotation and position
        q = _TO_Y_UP[up]
        local_kept = local_kept.copy()
        local_kept[:, 0] = q @ local_kept[:, 0]
        root_translation = root_translation @ q.T
    rotations = matrices_to_continuous_expmaps(local_kept)
    return Motion(skeleton, fps, root_translation, rotations, unit, metres, up)


def _below(parents, c: int, a: int) -> bool:
    p = parents[c]
    while p >= 0:
        if p == a:
            return True
        p = parents[p]
    return False


# ----------------------------------------------------------------------------------------------
# writing


def _unit_of(motion: Motion, length_unit) -> float:
    """Metres per file unit for writing: `length_unit` if given, else the motion's own."""
    if length_unit is not None:
        return _parse_unit(length_unit)[0]
    if motion.length_scale is not None:
        return float(motion.length_scale)
    words = (motion.length_unit or "").split()
    word = words[0].lower() if words else "m"
    if word in LENGTH_UNITS:
        return LENGTH_UNITS[word]
    try:  # "0.0254 m/unit" (an explicit scale, e.g. after a database round trip)
        x = float(word)
    except ValueError:
        return 1.0
    return x if math.isfinite(x) and x > 0 else 1.0


def _expmap_to_zxy(r: np.ndarray) -> np.ndarray:
    """Exponential maps ``(..., 3)`` to BVH ``Zrotation Xrotation Yrotation`` angles (radians),
    ``R = R_Z(a0) R_X(a1) R_Y(a2)``, in float64 numpy on the host.

    The same formulas as :func:`jaxgait.expmap_to_matrix` (Rodrigues, series below 1e-6 rad)
    and :func:`jaxgait.matrix_to_euler` (the middle angle in ``[-pi/2, pi/2]``, gimbal lock
    resolved with the last angle 0), written in numpy: writing a file compiles nothing (XLA:CPU
    in jax 0.10 was seen to crash, rarely, compiling the jitted conversion for a large rig).
    """
    r = np.asarray(r, np.float64)
    theta2 = np.sum(r * r, axis=-1)[..., None, None]
    small = theta2 < 1e-12
    safe = np.where(small, 1.0, theta2)
    theta = np.sqrt(safe)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / safe)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    k = np.zeros(r.shape + (3,))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -z, y, -x
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = z, -y, x
    m = np.eye(3) + a * k + b * (k @ k)
    c_mid = np.sqrt(m[..., 2, 2] ** 2 + m[..., 2, 0] ** 2)
    mid = np.arctan2(m[..., 2, 1], c_mid)
    locked = c_mid < 1e-6
    first = np.where(locked, np.arctan2(m[..., 1, 0], m[..., 0, 0]),
                     np.arctan2(-m[..., 0, 1], m[..., 1, 1]))
    last = np.where(locked, 0.0, np.arctan2(-m[..., 2, 0], m[..., 2, 2]))
    return np.stack([first, mid, last], axis=-1)


def write_bvh(
    path: str | os.PathLike,
    motion: Motion,
    *,
    length_unit: str | float | None = None,
    frames: Literal["source", "model"] = "source",
    up_axis: str | None = None,
    precision: int = 9,
) -> None:
    """Write a :class:`jaxgait.Motion` as a standard BVH file (atomically).

    The root gets 6 channels ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``,
    every other joint 3 rotation channels ``Zrotation Xrotation Yrotation`` (degrees, the order
    most tools expect), with ``R = R_Z R_X R_Y`` recovered from each exponential map. Joints are
    written depth first (the order :func:`read_bvh` returns them in); End Sites are kept.

    By default the file is written on the source rig's joint frames: a motion re-expressed in
    other frames (``Skeleton.source_frames`` not identity, e.g. aligned for modelling) is first
    brought back with :func:`jaxgait.internal.to_source`, so the file has the rig's own offsets and
    rotations and any tool reading it sees the original rig. ``frames="model"`` writes the
    skeleton as it is (same world positions, the re-expressed joint frames).

    **Arguments:**

    - `path`: the file to write (replaced atomically: temporary file, fsync, rename).
    - `motion`: the motion (`root_positions` `(frames, 3)`, `rotations` `(frames, joints, 3)`),
      or a :class:`jaxgait.SynthesizedWalk` (its motion).
    - `length_unit`: unit of the file's lengths, as for :func:`read_bvh` (a name of
      ``LENGTH_UNITS`` or metres per unit); default: the unit the motion was read in
      (``motion.length_scale``, else the first word of ``motion.length_unit``), metres otherwise.
    - `frames`: ``"source"`` (the source rig's joint frames) or ``"model"`` (the skeleton's).
    - `up_axis`: the file's up axis (one of ``UP_AXES``); default: the axis the motion was read
      in (``motion.up_axis``: a Z-up file is written back Z-up; synthesized walks are Y-up).
    - `precision`: significant digits of every number.

    **Returns:** nothing.

    ```python
    jaxgait.write_bvh("walk_copy.bvh", jaxgait.read_bvh("walk.bvh"))
    jaxgait.write_bvh("walk_m.bvh", motion, length_unit="m")
    ```
    """
    if frames not in ("source", "model"):
        raise ConfigurationError(f"frames={frames!r}: pass 'source' or 'model'")
    if not isinstance(motion, Motion) and isinstance(getattr(motion, "motion", None), Motion):
        motion = motion.motion  # a SynthesizedWalk
    metres = _unit_of(motion, length_unit)
    if frames == "source" and not motion.skeleton.is_source:
        motion = to_source(motion)
    up = _parse_up_axis(motion.up_axis if up_axis is None else up_axis)
    if up != "y":  # back to the file's world: p = Q^T p', R_root = Q^T R'_root
        from ..motion._rotations import expmap_to_matrix_numpy

        q = _TO_Y_UP[up]
        r0 = motion.skeleton.parents.index(-1)
        rot = motion.rotations.copy()
        rot[:, r0] = matrices_to_continuous_expmaps(q.T @ expmap_to_matrix_numpy(rot[:, r0]))
        motion = dataclasses.replace(motion, root_positions=motion.root_positions @ q,
                                     rotations=rot)
    scale = 1.0 / metres
    skel = motion.skeleton
    children = [[] for _ in range(skel.n_joints)]
    for j, p in enumerate(skel.parents):
        if p >= 0:
            children[p].append(j)
    roots = [j for j, p in enumerate(skel.parents) if p < 0]
    if len(roots) != 1:
        raise ConfigurationError(f"a BVH file has one ROOT; this skeleton has {len(roots)} roots")
    sites = [[] for _ in range(skel.n_joints)]
    for p, off in zip(skel.end_site_parents, skel.end_site_offsets):
        sites[p].append(off)

    def fmt(x) -> str:
        return " ".join(f"{float(v) * scale:.{precision}g}" for v in x)

    out = io.StringIO()
    out.write("HIERARCHY\n")
    order: list[int] = []
    # Iterative depth-first walk: (joint, depth, closing?)
    todo: list[tuple[int, int, bool]] = [(roots[0], 0, False)]
    while todo:
        j, depth, closing = todo.pop()
        ind = "\t" * depth
        if closing:
            out.write(f"{ind}}}\n")
            continue
        order.append(j)
        kind = "ROOT" if depth == 0 else "JOINT"
        out.write(f"{ind}{kind} {skel.names[j]}\n{ind}{{\n")
        out.write(f"{ind}\tOFFSET {fmt(skel.offsets[j])}\n")
        if depth == 0:
            out.write(
                f"{ind}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            )
        else:
            out.write(f"{ind}\tCHANNELS 3 Zrotation Xrotation Yrotation\n")
        for off in sites[j]:
            out.write(f"{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {fmt(off)}\n{ind}\t}}\n")
        todo.append((j, depth, True))
        for c in reversed(children[j]):
            todo.append((c, depth + 1, False))

    n_frames = motion.n_frames
    euler = np.degrees(_expmap_to_zxy(motion.rotations))
    columns = [motion.root_positions * scale] + [euler[:, j] for j in order]
    values = np.concatenate(columns, axis=1) if n_frames else np.zeros((0, 3 + 3 * len(order)))
    out.write("MOTION\n")
    out.write(f"Frames: {n_frames}\n")
    out.write(f"Frame Time: {1.0 / motion.fps:.10g}\n")
    np.savetxt(out, values, fmt=f"%.{precision}g", delimiter=" ")
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="\n", encoding="utf-8") as f:
            f.write(out.getvalue())
            f.flush()
            os.fsync(f.fileno())
