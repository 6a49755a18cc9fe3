"""The glossary: dimension names used in every annotation, and the array aliases.

Dimension names (use these, and only these, in ``jaxtyping`` annotations):

- ``frames``: time, in frames of the motion (``fps`` frames per second).
- ``joints``: joints of a skeleton, in topological order (a parent before its children).
- ``static_feat``: static features of one frame (3 exponential-map values per modelled joint).
- ``feat``: observation features of one frame, ``[static | delta | delta-delta]``
  = 3 x ``static_feat``.
- ``windows``: the windows of the feature layout (static, delta, delta-delta: 3 by default).
- ``states``: emitting states of a left-to-right chain (5 per step model; concatenated for a walk).
- ``max_dur``: state durations 1 .. ``max_duration`` frames.
- ``models``: a leading axis of a bank of stacked models (subjects x styles, interp values, ...).
- ``steps``: steps of a walk.

Conventions that hold everywhere:

- Lengths in metres, time in frames (durations) or seconds (``fps`` converts), angles in radians.
- World frame: Y is up, walks are normalised to go along +Z.
- Quaternions are ``(w, x, y, z)``, scalar first.
- Local joint rotations are exponential maps (axis * angle), rotating child-frame vectors into
  the parent frame: ``v_parent = R(r) @ v_child``.
"""

from __future__ import annotations

from typing import Literal

from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

__all__ = ["Array", "ArrayLike", "Bool", "Float", "Int", "PRNGKeyArray", "UP_AXIS", "FORWARD_AXIS",
           "FirstFoot", "Blocking", "Regression", "VarianceRule", "Variances", "Objective",
           "DurationRule", "View", "StepTime"]

# The options of the API, one Literal each (checked at run time by the functions that take them,
# with a ConfigurationError naming the allowed values).
FirstFoot = Literal["left", "right"]
"""The foot of a walk's first step."""
Blocking = Literal["joint", "window", "full"]
"""CMLLR block structure: one joint's exp map per window (3x3), one window, or all features."""
Regression = Literal["global", "step"]
"""Adaptation regression classes: one transform for every step model, or one per step model."""
VarianceRule = Literal["log", "linear"]
"""How interpolation combines variances: geometric (default) or linear (HTS, floored)."""
Variances = Literal["fixed", "interpolated"]
"""Observation variances in style estimation: held at interp 0.5, or those of each interp."""
Objective = Literal["auto", "hsmm", "trajectory"]
"""The likelihood style estimation maximises."""
DurationRule = Literal["mean", "rate"]
"""State durations of a synthesized walk: the pdf means, or HTS rate control."""
View = Literal["side", "front", "top"]
"""The camera of a stick-figure picture or animation."""
StepTime = Literal["seconds", "fraction"]
"""The time axis of per-step joint curves: seconds into the step, or the fraction of the step."""

UP_AXIS = 1
"""Index of the vertical (up) axis of world coordinates: Y."""

FORWARD_AXIS = 2
"""Index of the axis walks are normalised to walk along: +Z."""
