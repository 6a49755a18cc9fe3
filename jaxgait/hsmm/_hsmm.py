"""The left-to-right explicit-duration HSMM pytree (one chain of emitting states)."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp

from .._types import Array, ArrayLike, Float
from ..errors import ShapeError

__all__ = ["LeftRightHSMM", "concatenate"]


class LeftRightHSMM(eqx.Module):
    """A left-to-right chain of ``states`` emitting states, no skips, explicit durations.

    State ``s`` lasts ``d`` frames with probability proportional to the Gaussian density
    ``N(d; duration_mean[s], duration_variance[s])`` discretised on ``d = 1 .. max_duration`` and
    normalised over that support (``max_duration`` is given to the inference functions, not
    stored). While in state ``s`` each frame is drawn from the diagonal Gaussian
    ``N(o; mean[s], diag(variance[s]))``. A sequence starts in state 0 at frame 0 and ends when
    the last state ends at the last frame.

    **Arguments:**

    - `duration_mean`: `(states,)` mean state duration, frames.
    - `duration_variance`: `(states,)` variance of the state duration, frames^2 (> 0).
    - `mean`: `(states, feat)` observation means.
    - `variance`: `(states, feat)` observation variances (> 0).

    ```python
    means, variances = jnp.linspace(-1.0, 1.0, 5)[:, None] * jnp.ones(3), jnp.ones((5, 3))
    chain = jaxgait.LeftRightHSMM(jnp.full(5, 6.0), jnp.full(5, 2.0), means, variances)
    chain.n_states, chain.n_features   # (5, 3)
    ```
    """

    duration_mean: Float[Array, "*models states"]
    duration_variance: Float[Array, "*models states"]
    mean: Float[Array, "*models states feat"]
    variance: Float[Array, "*models states feat"]

    def __init__(
        self,
        duration_mean: Float[ArrayLike, "*models states"],
        duration_variance: Float[ArrayLike, "*models states"],
        mean: Float[ArrayLike, "*models states feat"],
        variance: Float[ArrayLike, "*models states feat"],
    ):
        self.duration_mean = jnp.asarray(duration_mean)
        self.duration_variance = jnp.asarray(duration_variance)
        self.mean = jnp.asarray(mean)
        self.variance = jnp.asarray(variance)

    def __check_init__(self):
        s = self.duration_mean.shape
        if self.duration_variance.shape != s:
            raise ShapeError(
                f"duration_variance shape {self.duration_variance.shape} != duration_mean shape {s}"
            )
        if self.mean.shape[:-1] != s or self.variance.shape != self.mean.shape:
            raise ShapeError(
                f"mean {self.mean.shape} and variance {self.variance.shape} must be "
                f"(*models, states, feat) with states matching duration_mean {s}"
            )

    @property
    def n_states(self) -> int:
        return self.duration_mean.shape[-1]

    @property
    def n_features(self) -> int:
        return self.mean.shape[-1]


def concatenate(chains: Sequence[LeftRightHSMM]) -> LeftRightHSMM:
    """Concatenate chains end to end (e.g. the step models of a walk's label sequence).

    The last state of ``chains[i]`` is followed by the first state of ``chains[i + 1]``.
    """
    if not chains:
        raise ShapeError("concatenate needs at least one chain")
    feats = {c.n_features for c in chains}
    if len(feats) != 1:
        raise ShapeError(f"chains have different feature sizes {sorted(feats)}")
    return LeftRightHSMM(
        jnp.concatenate([c.duration_mean for c in chains], axis=-1),
        jnp.concatenate([c.duration_variance for c in chains], axis=-1),
        jnp.concatenate([c.mean for c in chains], axis=-2),
        jnp.concatenate([c.variance for c in chains], axis=-2),
    )
