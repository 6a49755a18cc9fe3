"""Training takes: database takes (motion + step segmentation) in a model's convention.

One conversion for training, adaptation and estimation (:func:`convert_takes`, built on
:mod:`jaxgait.data._prepare`): joints mapped onto one common set, takes cut to their labelled
steps, heading removed per stride, rotations relative to the data's reference frames, and the
steady-step root paths that calibrate :attr:`GaitModel.stride_scale`. Host side (numpy); a
``model`` argument is read by its attributes only (this layer sits below the model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import TrainingDataError
from ..motion._motion import Skeleton

__all__ = ["TrainingTake", "as_training_takes", "convert_takes"]


@dataclass(frozen=True)
class TrainingTake:
    """One take prepared for training (host side, numpy).

    - `static`: `(frames, static_feat)` exponential maps.
    - `labels`: `(steps,)` indices into the model's step names.
    - `boundaries`: `(steps + 1,)` step boundaries (frame indices).
    - `key`: identifies the take in messages (e.g. a ``TakeKey``).
    """

    static: np.ndarray
    labels: np.ndarray
    boundaries: np.ndarray
    key: object = None
    skeleton: Skeleton | None = None
    """The take's own skeleton in the model's convention (its limb lengths), if known."""
    recorded_path: float = 0.0
    rebuilt_path: float = 0.0
    """Steady-step root path of the recording, and of the root rebuilt from its stance feet
    (metres; see :func:`jaxgait.data._prepare.contact_path_ratio`)."""

    @property
    def n_frames(self) -> int:
        return int(self.static.shape[0])


# --------------------------------------------------------------------------- from a database
def as_training_takes(database, keys=None, *, style=None, subjects=None, step_names=None,
                       model=None, joints=None, feet=None):
    """Load takes of a GaitDatabase (or a path, or Take-like objects) as TrainingTakes.

    Without ``model`` the convention is fitted to these takes (common joint set, reference
    pose, see :mod:`jaxgait.data._prepare`); with ``model`` the takes are converted into the model's
    convention. Returns ``(takes, aligned skeleton of the first take, fps)``.
    """
    from contextlib import nullcontext
    from pathlib import Path

    from ..data._steps import STEP_MODELS

    if model is not None:
        step_names = model.step_names
    step_names = tuple(STEP_MODELS if step_names is None else step_names)
    if isinstance(database, (list, tuple)):  # Take-like objects: .key, .motion, .steps
        database = _TakeList(database)
    if isinstance(database, (str, Path)):
        from ..io.database import GaitDatabase

        ctx = GaitDatabase.open(database)
    else:
        ctx = nullcontext(database)
    with ctx as db:
        if keys is None:
            keys = db.takes(style=style) if subjects is None else [
                k for s in subjects for k in db.takes(subject=s, style=style)
            ]
        if not keys:
            avail = ""
            if hasattr(db, "styles"):
                avail = f"; the database has styles {db.styles} and subjects {db.subjects}"
            raise TrainingDataError(
                f"no takes in the database for style={style!r}, subjects={subjects!r}{avail}"
            )
        raw = [db.load(k) for k in keys]
    return convert_takes(raw, step_names=step_names, model=model, joints=joints, feet=feet)


def convert_takes(raw, *, step_names, model=None, joints=None, feet=None):
    """Take-like objects (``.key``, ``.motion``, ``.steps``) -> TrainingTakes (see _prepare)."""
    from ..data._prepare import (
        check_bone_directions,
        common_joint_set,
        contact_path_ratio,
        convert_take,
        fit_reference_frames,
        prepared_matrices,
        select_take_joints,
        warn_mapping,
    )
    from ..motion._feet import foot_joints
    from ..motion._rig import nearest_rotations, to_source

    names = ["/".join(str(x) for x in k) if isinstance(k := getattr(t, "key", None), tuple)
             else str(k) for t in raw]
    for t, name in zip(raw, names):
        unknown = [lab for lab in t.steps.labels if lab not in step_names]
        if unknown:
            raise TrainingDataError(
                f"take {name}: step label {unknown[0]!r} is not one of the model's step names "
                f"{step_names}; relabel the take or train with matching step_names"
            )
    if model is None:
        mapping = common_joint_set([t.motion.skeleton for t in raw], names, joints=joints,
                                   feet=feet)
        warn_mapping(mapping)
        joint_names = mapping.joint_names
        selected = [select_take_joints(t.motion, joint_names, n) for t, n in zip(raw, names)]
        selected = [to_source(m) for m in selected]
        check_bone_directions([m.skeleton for m in selected], names)
        prepared = [prepared_matrices(m, t.steps.boundaries) for m, t in zip(selected, raw)]
        sk0 = selected[0].skeleton
        frames = fit_reference_frames(
            sk0, [m for m, _ in prepared],
            feet=foot_joints(sk0.names, sk0.parents, sk0.end_site_parents, feet=feet),
            steps=[(b, t.steps.labels) for (_, b), t in zip(prepared, raw)],
        )
    else:
        if model.batch_shape:
            raise TrainingDataError("takes are converted with ONE model, not a bank")
        joint_names = model.joint_names
        selected = [t.motion for t in raw]
        frames = nearest_rotations(model.source_frames)
        # the takes' rest bones against the model's, both in the source rig's frames
        check_bone_directions(
            [_source_skeleton(model)]
            + [to_source(select_take_joints(m, joint_names, n)).skeleton
               for m, n in zip(selected, names)],
            ["the model", *names])
    out, skeleton, fps = [], None, None
    use_feet = model.feet if model is not None and feet is None else feet
    for t, m, name in zip(raw, selected, names):
        static, b, skel = convert_take(m, t.steps.boundaries, frames, joint_names, name=name)
        labels = np.array([step_names.index(n) for n in t.steps.labels], np.int32)
        sel = select_take_joints(t.motion, joint_names, name)
        rec, reb = contact_path_ratio(static, skel, t.steps.boundaries, t.steps.labels,
                                      sel.root_positions, feet=use_feet)
        out.append(TrainingTake(static, labels, b, getattr(t, "key", None), skel, rec, reb))
        if skeleton is None:
            skeleton, fps = skel, float(m.fps)
        elif abs(float(m.fps) - fps) > 1e-6 * fps:
            raise TrainingDataError(
                f"take {name} runs at {m.fps:g} fps and the first take at {fps:g} fps; a model "
                "has one frame rate: build the database with fps= (jaxgait import --fps 30), or "
                "resample takes with Motion.resample"
            )
    return out, skeleton, fps


def _source_skeleton(model):
    """A single model's skeleton in its source rig's joint frames."""
    from ..motion._motion import Motion
    from ..motion._rig import to_source

    skel = Skeleton(model.joint_names, model.parents, np.asarray(model.offsets, np.float64),
                    model.end_site_parents, np.asarray(model.end_site_offsets, np.float64),
                    source_frames=np.asarray(model.source_frames, np.float64))
    rest = Motion(skel, float(model.fps), np.zeros((1, 3)), np.zeros((1, skel.n_joints, 3)))
    return to_source(rest).skeleton


class _TakeList:
    """A list of Take-like objects (``.key`` with subject/style, ``.motion``, ``.steps``)
    standing in for a GaitDatabase."""

    def __init__(self, takes):
        self._takes = {t.key: t for t in takes}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def takes(self, subject=None, style=None):
        return [
            k for k in self._takes
            if (subject is None or k.subject == subject) and (style is None or k.style == style)
        ]

    def load(self, key):
        return self._takes[key]
