"""Checks of training data before EM: problems are named by take, never turned into NaN.

:func:`validate_training_takes` looks at takes the way :func:`jaxgait.train_average_model` and
:func:`jaxgait.adapt` will use them (a left-to-right chain of ``n_states`` states per step over
the whole take) and either raises :class:`jaxgait.TrainingDataError` naming the take and what to
change, or returns warnings for problems that training handles by a documented rule:

==========================================  ========================================================
problem                                     rule
==========================================  ========================================================
NaN / inf in a motion                       error (frame and joint named)
fewer frames than the labels need           error: a chain of ``steps x n_states`` states needs
                                            at least that many frames
a step with fewer frames than states        error: the uniform initial split gives a state no frame
boundaries not increasing / outside take    error
unknown step label                          error
joint count different from the model        error (when ``model`` is given)
a joint component that never moves          warning: its variance is floored (``min_variance`` /
                                            the global variance floor of the EM)
==========================================  ========================================================
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import TrainingDataError

__all__ = ["validate_training_takes"]


def _name(key, index: int) -> str:
    if key is None:
        return f"take #{index}"
    if isinstance(key, tuple) and len(key) == 3:
        return "/".join(str(k) for k in key)
    return str(key)


def _unpack(take, index, step_names):
    """(name, static (frames, 3 * joints), label indices, boundaries, joint names or None)."""
    from ._steps import STEP_MODELS

    names = tuple(STEP_MODELS if step_names is None else step_names)
    key = getattr(take, "key", None)
    where = _name(key, index)
    if hasattr(take, "static"):  # a TrainingTake
        static = np.asarray(take.static, dtype=np.float64)
        labels = np.asarray(take.labels)
        skel = getattr(take, "skeleton", None)
        joint_names = None if skel is None else skel.names
    elif hasattr(take, "motion") and hasattr(take, "steps"):  # a database Take
        rot = np.asarray(take.motion.rotations, dtype=np.float64)
        root = np.asarray(take.motion.root_positions, dtype=np.float64)
        bad = ~np.isfinite(root).all(axis=-1)
        if bad.any():
            raise TrainingDataError(
                f"take {where}: root position is NaN or infinite at frame {int(np.argmax(bad))}; "
                "fix or drop the take"
            )
        static = rot.reshape(rot.shape[0], -1)
        joint_names = take.motion.skeleton.names
        unknown = [lab for lab in take.steps.labels if lab not in names]
        if unknown:
            raise TrainingDataError(
                f"take {where}: step label {unknown[0]!r} is not one of the model's step names "
                f"{names}; relabel the take or train with matching step_names"
            )
        labels = np.array([names.index(lab) for lab in take.steps.labels], dtype=np.int64)
        take = take.steps
    else:
        raise TrainingDataError(
            f"take {where}: expected a TrainingTake or a database Take (.motion, .steps); got "
            f"{type(take).__name__}"
        )
    return where, static, labels, np.asarray(take.boundaries, dtype=np.int64), joint_names


def validate_training_takes(
    takes: Sequence,
    *,
    n_states: int,
    model=None,
    step_names: Sequence[str] | None = None,
) -> list[str]:
    r"""Check takes for training or adaptation; raise on unusable data, return warnings.

    A take of :math:`T` frames labelled with :math:`L` steps becomes a left-to-right chain of
    :math:`L \cdot N` states (:math:`N` = ``n_states``) that must start at frame 0 and end at
    frame :math:`T - 1`, each state lasting at least one frame, so it needs
    :math:`T \ge L N`; the uniform initial split of step :math:`i` (frames
    :math:`[b_i, b_{i+1})`) needs :math:`b_{i+1} - b_i \ge N`. A static feature whose value is
    the same in every frame of every take has zero variance: training floors it (a warning).

    **Arguments:**

    - `takes`: :class:`jaxgait.data._takes.TrainingTake` objects
      (``static`` `(frames, static_feat)`,
      ``labels``, ``boundaries``, ``key``) or database :class:`jaxgait.Take` objects.
    - `n_states`: states per step model.
    - `model`: optional :class:`jaxgait.GaitModel` the takes will be used with (checks the
      joint count and takes its ``step_names``).
    - `step_names`: the step model names (default ``model.step_names`` or ``STEP_MODELS``).

    **Returns:** a list of warning messages (empty when all is well).

    **Raises:** :class:`jaxgait.TrainingDataError` naming the first bad take.

    ```python
    for w in validate_training_takes(takes, n_states=5):
        print("warning:", w)
    ```
    """
    if model is not None and step_names is None:
        step_names = model.step_names
    if not takes:
        raise TrainingDataError("no takes to train on")
    n_states = int(n_states)
    warnings: list[str] = []
    total = None  # (sum, sum of squares, count, min, max) over all takes, per static feature
    joint_names = None
    for index, take in enumerate(takes):
        where, static, labels, bounds, names = _unpack(take, index, step_names)
        joint_names = joint_names or names
        if static.ndim != 2 or static.shape[1] % 3:
            raise TrainingDataError(
                f"take {where}: static features must be (frames, 3 * joints); got {static.shape}"
            )
        n_frames, n_static = static.shape
        if model is not None and n_static != 3 * model.n_joints:
            raise TrainingDataError(
                f"take {where} has {n_static // 3} joints but the model has {model.n_joints} "
                f"joints ({model.joint_names[:4]}...); select the model's joints with "
                "Motion.select_joints or use a model trained on this skeleton"
            )
        bad = ~np.isfinite(static)
        if bad.any():
            t, c = (int(i[0]) for i in np.nonzero(bad))
            joint = names[c // 3] if names else f"joint {c // 3}"
            raise TrainingDataError(
                f"take {where}: NaN or infinite rotation at frame {t}, {joint} (component "
                f"{'xyz'[c % 3]}); fix or drop the take (training would give NaN parameters)"
            )
        n_steps = len(labels)
        if n_steps == 0:
            raise TrainingDataError(f"take {where} has no step labels")
        if len(bounds) != n_steps + 1:
            raise TrainingDataError(
                f"take {where}: {n_steps} step labels need {n_steps + 1} boundaries; got "
                f"{len(bounds)}"
            )
        if n_frames < n_steps * n_states:
            raise TrainingDataError(
                f"take {where} has {n_frames} frames, but its {n_steps} steps x {n_states} "
                f"states need at least {n_steps * n_states}; drop the take or use fewer states"
            )
        steps = np.diff(bounds)
        if bounds[0] < 0 or bounds[-1] > n_frames or (steps <= 0).any():
            raise TrainingDataError(
                f"take {where}: step boundaries {bounds.tolist()} must increase within its "
                f"{n_frames} frames"
            )
        short = np.flatnonzero(steps < n_states)
        if short.size:
            i = int(short[0])
            label = labels[i]
            label_name = step_names[label] if step_names is not None else f"model {label}"
            raise TrainingDataError(
                f"take {where}: step {i} ({label_name}, frames {bounds[i]}..{bounds[i + 1]}) "
                f"has {steps[i]} frames, fewer than the {n_states} states of a step model; "
                "fix its segmentation or drop the take"
            )
        stats = (static.min(0), static.max(0))
        total = stats if total is None else (np.minimum(total[0], stats[0]),
                                             np.maximum(total[1], stats[1]))
    if total is not None:
        # a joint whose rotation is the same in every frame of every take (to 1e-8 rad); single
        # components of a moving joint may be constant, and training floors their variance
        still = (total[1] - total[0] <= 1e-8).reshape(-1, 3).all(axis=1)
        frozen = [joint_names[j] if joint_names else f"joint {j}" for j in np.flatnonzero(still)]
        if frozen:
            warnings.append(
                f"joint{'s' if len(frozen) > 1 else ''} {', '.join(frozen)} never move in any "
                f"of the {len(takes)} takes: their variance is zero and is floored "
                "(min_variance); leave them out with joints=[...] if that is not meant"
            )
    return warnings
