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

from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

__all__ = ["Array", "ArrayLike", "Bool", "Float", "Int", "PRNGKeyArray", "UP_AXIS", "FORWARD_AXIS"]

UP_AXIS = 1
"""Index of the vertical (up) axis of world coordinates: Y."""

FORWARD_AXIS = 2
"""Index of the axis walks are normalised to walk along: +Z."""
