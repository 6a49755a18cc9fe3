"""Per-joint rotation limits (paper future work): keep extrapolated walks out of impossible poses.

Extrapolating far beyond the recorded speeds (paper section 6: interp -1 or 2) can bend knees
backwards or the spine awkwardly. A :class:`JointLimits` is a box on each joint's exponential
map ``[lower, upper]`` per component, learnt from training data as the range seen there widened
by a margin (:func:`learn_joint_limits`) or given by hand. Synthesis clamps its output into the
box (``synthesize(..., limits=...)``); :func:`count_limit_violations` counts the frames that leave
it. Exponential maps of gait joints stay far from angle pi, where a box would be meaningless, and
for hinge-like joints (knee, elbow) the box is a range of the flexion angle with a sign, so that
"bending backwards" is exactly a violation of the box.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._types import Array, ArrayLike, Float, Int
from ..errors import ConfigurationError, ShapeError

__all__ = ["JointLimits", "learn_joint_limits", "apply_joint_limits", "count_limit_violations"]


class JointLimits(eqx.Module):
    """A box ``lower <= r <= upper`` on every joint's exponential map (radians).

    **Arguments:**

    - `lower`, `upper`: `(joints, 3)`; ``lower <= upper``.

    ```python
    limits = jaxgait.JointLimits(jnp.full((18, 3), -1.5), jnp.full((18, 3), 1.5))  # 18 joints
    jaxgait.count_limit_violations(motion.rotations, limits)   # frames outside the box
    ```
    """

    lower: Float[Array, "joints 3"]
    upper: Float[Array, "joints 3"]

    def __init__(self, lower: Float[ArrayLike, "joints 3"], upper: Float[ArrayLike, "joints 3"]):
        self.lower = jnp.asarray(lower)
        self.upper = jnp.asarray(upper)

    def __check_init__(self):
        if self.lower.shape != self.upper.shape or self.lower.shape[-1:] != (3,):
            raise ShapeError(
                f"JointLimits lower {self.lower.shape} and upper {self.upper.shape} must both be "
                "(joints, 3)"
            )


def learn_joint_limits(
    rotations: Sequence[Float[ArrayLike, "frames joints 3"]], *, margin: float = 0.1
) -> JointLimits:
    """Joint limits from training rotations: the observed range widened by ``margin`` of itself.

    ``lower = min - margin * (max - min)``, ``upper = max + margin * (max - min)`` per joint and
    exponential-map component, over every frame of every sequence (host side, numpy).

    **Arguments:**

    - `rotations`: sequences of `(frames, joints, 3)` exponential maps (e.g. ``motion.rotations``
      of the training takes).
    - `margin`: relative widening (>= 0).

    **Returns:** a :class:`JointLimits`.

    ```python
    limits = learn_joint_limits([take.motion.rotations for take in takes])
    ```
    """
    if margin < 0:
        raise ConfigurationError(f"margin must be >= 0, got {margin}")
    arrs = [np.asarray(r, dtype=np.float64) for r in rotations]
    if not arrs:
        raise ConfigurationError("learn_joint_limits needs at least one sequence of rotations")
    shapes = {a.shape[1:] for a in arrs}
    if len(shapes) != 1 or next(iter(shapes))[-1:] != (3,):
        raise ShapeError(f"rotations must all be (frames, joints, 3); got shapes {sorted(shapes)}")
    allr = np.concatenate(arrs, axis=0)
    lo, hi = allr.min(axis=0), allr.max(axis=0)
    pad = margin * (hi - lo)
    return JointLimits(lo - pad, hi + pad)


def apply_joint_limits(
    rotations: Float[ArrayLike, "frames joints 3"], limits: JointLimits
) -> Float[Array, "frames joints 3"]:
    """Clamp exponential maps into the limits box (``clip(r, lower, upper)``, jit-able)."""
    r = jnp.asarray(rotations)
    return jnp.clip(r, limits.lower.astype(r.dtype), limits.upper.astype(r.dtype))


def count_limit_violations(
    rotations: Float[ArrayLike, "frames joints 3"], limits: JointLimits, *, tolerance: float = 1e-9
) -> Int[Array, ""]:
    """Number of frames in which any joint component leaves the box by more than `tolerance`."""
    r = jnp.asarray(rotations)
    out = (r < limits.lower - tolerance) | (r > limits.upper + tolerance)
    return jnp.sum(jnp.any(out, axis=(-2, -1)))
