"""Foot contacts, step segmentation and step labels (host side, numpy).

Definitions used everywhere in jaxgait
--------------------------------------
- A foot is *in contact* in frame ``t`` when one of its points (ankle / foot joint, toe joint,
  toe End Site) is near the floor (within ``height_tolerance`` of that point's standing
  height, the 5th percentile of its height over the take) and stationary (forward-difference
  speed ``|p[t+1] - p[t]| * fps`` below ``speed_tolerance``). Contact runs and gaps shorter
  than ``min_duration`` are removed (gaps first).
- The *heel strike* (initial contact) of a foot is the first frame of one of its contact runs,
  i.e. the frame in which the swinging foot becomes stationary on the ground. A run that
  starts at frame 0 is not a strike.
- A step is named after its swinging foot and ends at that foot's heel strike. For strikes
  ``hs_1 < ... < hs_n`` of a take that starts and ends standing (both feet in contact, root
  slower than ``standing_speed``): ``boundaries = [0, hs_1, ..., hs_{n-1}, T]``, step 1 is
  ``start_<foot striking at hs_1>``, the last step is ``stop_<foot striking at hs_n>`` (it
  runs on to the end: the final landing and the standing are part of it), and the steps in
  between are ``left`` / ``right`` by the foot that strikes at their end.
- A take that *starts already walking* has no start step: the segmentation begins at the
  first heel strike (``boundaries[0] = hs_1 > 0``) and its first step is a cyclic one.
  A take that *ends still walking* has no stop step: it ends at the last heel strike
  (``boundaries[-1] = hs_n < T``). Frames outside ``[boundaries[0], boundaries[-1])`` belong
  to no step; a trainer uses ``motion.slice(boundaries[0], boundaries[-1])``.

Step ``i`` covers frames ``[boundaries[i], boundaries[i + 1])``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._types import UP_AXIS
from ..errors import ConfigurationError, JaxgaitError, ShapeError, TrainingDataError
from ..motion._feet import FeetOverride, find_feet
from ..motion._kinematics import world_transforms_numpy

__all__ = [
    "STEP_MODELS",
    "StepSegmentation",
    "find_feet",
    "foot_contacts",
    "heel_strikes",
    "detect_steps",
]

STEP_MODELS: tuple[str, ...] = (
    "start_left",
    "start_right",
    "left",
    "right",
    "stop_left",
    "stop_right",
)
"""The step grammar (paper section 4): six step models, 5 states each (30 states).

A step is named after its swinging foot: in a ``left`` step the left foot swings forward while
the right foot is in stance. ``start_*`` is the first step from standing, ``stop_*`` the last
step back to standing. A take reads e.g. ``start_left, right, left, ..., stop_right``.
"""

_SIDES = ("left", "right")


@dataclass(frozen=True, eq=False)
class StepSegmentation:
    """A walk cut into labelled steps: step ``i`` is frames ``[boundaries[i], boundaries[i+1])``.

    - `boundaries`: `(steps + 1,)` int frame indices, strictly increasing.
    - `labels`: `steps` names from :data:`STEP_MODELS`.
    - `contacts`: `(frames, 2)` bool foot contacts ``[left, right]`` of the whole take.

    See the module documentation of ``jaxgait.data._steps`` for where boundaries are.
    """

    boundaries: np.ndarray
    labels: tuple[str, ...]
    contacts: np.ndarray

    def __post_init__(self):
        b = np.asarray(self.boundaries)
        if b.ndim != 1 or b.size < 2 or not np.issubdtype(b.dtype, np.integer):
            raise ShapeError(f"boundaries must be a 1-d int array of >= 2 frames, got {b!r}")
        b = b.astype(np.int64)
        labels = tuple(str(x) for x in self.labels)
        c = np.asarray(self.contacts, dtype=bool)
        object.__setattr__(self, "boundaries", b)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "contacts", c)
        if len(labels) != b.size - 1:
            raise ShapeError(f"{b.size} boundaries need {b.size - 1} labels, got {len(labels)}")
        if np.any(np.diff(b) <= 0) or b[0] < 0:
            raise ShapeError(f"boundaries must be strictly increasing and >= 0, got {b.tolist()}")
        bad = [x for x in labels if x not in STEP_MODELS]
        if bad:
            raise ConfigurationError(f"step labels {bad} are not in STEP_MODELS {STEP_MODELS}")
        if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < b[-1]:
            raise ShapeError(
                f"contacts must be (frames, 2) with frames >= boundaries[-1] = {b[-1]}, "
                f"got {c.shape}"
            )

    @property
    def n_steps(self) -> int:
        return len(self.labels)

    @property
    def label_indices(self) -> np.ndarray:
        """Indices of the labels into :data:`STEP_MODELS`, `(steps,)` int."""
        return np.array([STEP_MODELS.index(x) for x in self.labels], dtype=np.int64)

    @property
    def durations(self) -> np.ndarray:
        """Frames per step, `(steps,)` int."""
        return np.diff(self.boundaries)

    def __repr__(self) -> str:
        return (
            f"StepSegmentation({self.n_steps} steps {list(self.labels)}, "
            f"boundaries {self.boundaries.tolist()})"
        )


# ----------------------------------------------------------------------------------------------
# feet


def _foot_points(motion, feet) -> list[np.ndarray]:
    """World positions `(frames, points, 3)` of each foot's points (joints + their End Sites)."""
    skel = motion.skeleton
    feet = find_feet(skel, feet=feet)
    rot_w, pos_w = world_transforms_numpy(skel, motion.root_positions, motion.rotations)
    out = []
    for names in feet:
        idx = [skel.index(n) for n in names]
        pts = [pos_w[:, idx]]
        for p, off in zip(skel.end_site_parents, skel.end_site_offsets):
            if p in idx and np.linalg.norm(off) > 0:
                pts.append((pos_w[:, p] + rot_w[:, p] @ off)[:, None])
        out.append(np.concatenate(pts, axis=1))
    return out


def _runs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encoding of a 1-d bool array: (starts, lengths, values)."""
    if x.size == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0, bool)
    change = np.flatnonzero(x[1:] != x[:-1]) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [x.size]]))
    return starts, lengths, x[starts]


def _remove_short(x: np.ndarray, value: bool, min_len: int) -> np.ndarray:
    """Flip runs of `value` shorter than min_len (not touching the take's ends)."""
    x = x.copy()
    starts, lengths, values = _runs(x)
    for s, n, v in zip(starts, lengths, values):  # loop over runs (a few dozen), not frames
        if v == value and n < min_len and s > 0 and s + n < x.size:
            x[s : s + n] = not value
    return x


def foot_contacts(
    motion,
    *,
    feet: FeetOverride | None = None,
    height_tolerance: float = 0.05,
    speed_tolerance: float = 0.3,
    min_duration: float = 0.1,
) -> np.ndarray:
    """Foot contacts ``[left, right]`` per frame from foot heights and speeds.

    For every point ``k`` of a foot (its joints and their End Sites), with height ``h_k(t)``
    (Y) and forward-difference speed ``v_k(t) = |p_k(t+1) - p_k(t)| fps``:
    ``contact_k(t) = h_k(t) < q5(h_k) + height_tolerance  and  v_k(t) < speed_tolerance``,
    where ``q5`` is the 5th percentile over the take (the point's height when standing). A
    foot is in contact if any of its points is. Gaps, then contacts, shorter than
    ``min_duration`` seconds are removed.

    **Arguments:**

    - `motion`: a :class:`jaxgait.Motion` (metres, Y up).
    - `feet`: which joints are the feet: ``("LeftAnkle", "RightAnkle")``,
      ``(("LeftAnkle", "LeftToe"), ("RightAnkle", "RightToe"))`` or ``{"left": ..., "right":
      ...}``; default: found by name (:func:`find_feet`).
    - `height_tolerance`: metres above a point's standing height that still count as ground.
    - `speed_tolerance`: metres per second below which a point is stationary.
    - `min_duration`: seconds; shorter contact runs and gaps are noise.

    **Returns:** `(frames, 2)` bool, column 0 the left foot, column 1 the right foot.

    ```python
    contacts = jaxgait.foot_contacts(motion)          # (frames, 2) bool
    ```
    """
    n_frames = motion.n_frames
    min_len = max(1, int(round(min_duration * motion.fps)))
    cols = []
    for pts in _foot_points(motion, feet):
        if n_frames < 2:
            cols.append(np.ones(n_frames, bool))
            continue
        h = pts[..., UP_AXIS]
        floor = np.percentile(h, 5, axis=0)
        v = np.linalg.norm(np.diff(pts, axis=0), axis=-1) * motion.fps
        v = np.concatenate([v, v[-1:]], axis=0)
        c = np.any((h < floor + height_tolerance) & (v < speed_tolerance), axis=1)
        c = _remove_short(c, False, min_len)
        c = _remove_short(c, True, min_len)
        cols.append(c)
    return np.stack(cols, axis=1) if cols else np.zeros((n_frames, 2), bool)


def heel_strikes(contacts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heel strikes from contacts: `(frames_of_strikes, feet)` sorted by frame (0 left, 1 right).

    A strike is the first frame of a contact run that does not start at frame 0. Feet striking
    in the same frame are ordered left first.
    """
    c = np.asarray(contacts, bool)
    onset = c[1:] & ~c[:-1]
    t, foot = np.nonzero(onset)
    order = np.lexsort((foot, t))
    return t[order] + 1, foot[order]


def walk_span(motion, *, max_pose_frames: int = 10) -> tuple[int, int]:
    """The frames ``[lo, hi)`` of a take without pose frames glued to its ends.

    Converters often prepend a T-pose (or append a reference pose) to a walk. Such a frame is
    the rig's rest pose exactly (every joint below the root unrotated, which no recorded frame
    is), or the skeleton jumps between it and the walk: a frame-to-frame displacement of some
    joint larger than both 0.2 m and 20 times the take's median largest displacement. Frames
    before one of these among the first ``max_pose_frames`` (after one among the last) are not
    part of the walk.
    """
    n = motion.n_frames
    if n < 4:
        return 0, n
    # the rig's rest pose exactly (every joint below the root unrotated): a converter's frame
    rot = np.asarray(motion.rotations)[:, 1:]
    rest = np.all(np.linalg.norm(rot, axis=-1) < 1e-6, axis=1) if rot.shape[1] else \
        np.zeros(n, bool)
    k = min(max_pose_frames, n // 4)
    lead = int(np.argmin(rest)) if not rest.all() else 0
    trail = int(np.argmin(rest[::-1])) if not rest.all() else 0
    if 0 < lead <= k or 0 < trail <= k:
        lo, hi = (lead if lead <= k else 0), n - (trail if trail <= k else 0)
        inner_lo, inner_hi = walk_span(motion.slice(lo, hi), max_pose_frames=max_pose_frames)
        return lo + inner_lo, lo + inner_hi
    pos = motion.positions()
    jump = np.max(np.linalg.norm(np.diff(pos, axis=0), axis=-1), axis=-1)  # (frames - 1,)
    big = jump > max(0.2, 20.0 * float(np.median(jump)))
    k = min(max_pose_frames, n // 4)
    lo = int(np.flatnonzero(big[:k])[-1]) + 1 if big[:k].any() else 0
    tail = np.flatnonzero(big[n - 1 - k:])
    hi = n - 1 - k + int(tail[0]) + 1 if tail.size else n
    return lo, max(hi, lo + 1)


def _treadmill_hint(motion, feet) -> str:
    """What a step error adds when the take was recorded on a treadmill."""
    from ..motion._root import is_treadmill_walk, treadmill_belt

    try:
        belt = treadmill_belt(motion, feet=feet)
    except JaxgaitError:
        return ""
    if not is_treadmill_walk(motion, belt):
        return ""
    return (f"; its stance feet ride a belt at {float(np.hypot(*belt)):.2f} m/s, so it is a "
            "treadmill walk: jaxgait.from_treadmill(motion) gives the overground walk "
            "(build_database and jaxgait import do that by default)")


def detect_steps(
    motion,
    *,
    feet: FeetOverride | None = None,
    contacts: np.ndarray | None = None,
    standing_speed: float = 0.25,
    **contact_options,
) -> StepSegmentation:
    """Cut a walk into steps labelled with :data:`STEP_MODELS` names.

    Heel strikes ``hs_1 < ... < hs_n`` (first frames of contact runs, see
    :func:`foot_contacts`) must alternate between the feet. With a standing start and end,
    ``boundaries = [0, hs_1, ..., hs_{n-1}, T]`` and the labels are
    ``start_<foot(hs_1)>, <foot(hs_2)>, ..., <foot(hs_{n-1})>, stop_<foot(hs_n)>``, a step being
    named after its swinging foot, which strikes at its end. A take that starts walking begins
    at ``hs_1`` with a cyclic step; one that ends walking ends at ``hs_n`` with a cyclic step
    (see the module documentation). "Standing" at an end means both feet in contact and a
    root speed (horizontal, averaged over 0.2 s) below ``standing_speed`` m/s.

    **Arguments:**

    - `motion`: a :class:`jaxgait.Motion` (metres, Y up).
    - `feet`: foot override as in :func:`foot_contacts`; default: found by name.
    - `contacts`: `(frames, 2)` bool to use instead of :func:`foot_contacts`.
    - `standing_speed`: m/s; see above.
    - `**contact_options`: passed to :func:`foot_contacts`.

    **Returns:** a :class:`StepSegmentation` (`boundaries` `(steps + 1,)`, `labels`,
    `contacts` `(frames, 2)`).

    **Raises:** :class:`jaxgait.TrainingDataError` when the strikes do not alternate or there are
    too few of them for one step.

    ```python
    steps = jaxgait.detect_steps(motion)
    steps.labels            # ('start_left', 'right', 'left', ..., 'stop_right')
    ```
    """
    n_frames = motion.n_frames
    if contacts is not None:
        contacts = np.asarray(contacts, bool)
        if contacts.shape != (n_frames, 2):
            raise ShapeError(
                f"contacts must be (frames, 2) = ({n_frames}, 2), got {contacts.shape}")
    lo, hi = walk_span(motion)
    if (lo, hi) != (0, n_frames):  # pose frames (a T-pose) before or after the walk
        inner = detect_steps(
            motion.slice(lo, hi), feet=feet,
            contacts=None if contacts is None else contacts[lo:hi],
            standing_speed=standing_speed, **contact_options)
        full = np.zeros((n_frames, 2), bool)
        full[lo:hi] = inner.contacts
        return StepSegmentation(inner.boundaries + lo, inner.labels, full)
    if contacts is None:
        contacts = foot_contacts(motion, feet=feet, **contact_options)
    t, foot = heel_strikes(contacts)
    same = np.flatnonzero(foot[1:] == foot[:-1])
    if same.size:
        k = int(same[0])
        raise TrainingDataError(
            f"heel strikes do not alternate: the {_SIDES[foot[k]]} foot strikes at frames "
            f"{int(t[k])} and {int(t[k + 1])} with no {_SIDES[1 - foot[k]]} strike between "
            f"(strikes at {t.tolist()}); check the contacts (foot_contacts options or feet=)"
        )

    root = np.asarray(motion.root_positions)
    horizontal = [a for a in range(3) if a != UP_AXIS]
    window = max(1, int(round(0.2 * motion.fps)))

    def standing(frames: slice, frame: int) -> bool:
        seg = root[frames][:, horizontal]
        if len(seg) < 2:
            return bool(contacts[frame].all())
        speed = np.linalg.norm(seg[-1] - seg[0]) / ((len(seg) - 1) / motion.fps)
        return bool(contacts[frame].all()) and speed < standing_speed

    start_standing = n_frames > 0 and standing(slice(0, window + 1), 0)
    end_standing = n_frames > 0 and standing(slice(max(0, n_frames - window - 1), n_frames), -1)
    names = [_SIDES[f] for f in foot]
    if start_standing:
        bounds = [0] + t.tolist()
        labels = names.copy()
        if labels:
            labels[0] = "start_" + labels[0]
    else:
        bounds = t.tolist()
        labels = names[1:]
    if end_standing and len(bounds) >= 2:
        bounds[-1] = n_frames
        labels[-1] = labels[-1] if labels[-1].startswith("start_") else "stop_" + labels[-1]
        if labels[-1].startswith("start_"):
            labels = []  # a single step from standing to standing: not in the grammar
    if len(labels) < 1:
        raise TrainingDataError(
            f"a take of {n_frames} frames with heel strikes at {t.tolist()} has no complete "
            "step (a start step needs a later step, a cyclic step two strikes)"
            + _treadmill_hint(motion, feet)
        )
    return StepSegmentation(np.asarray(bounds, np.int64), tuple(labels), contacts)
