"""State-duration pdfs: Gaussians discretised on ``1 .. max_duration`` frames."""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.special import logsumexp

from .._types import Array, ArrayLike, Float
from ..errors import ConfigurationError

__all__ = ["duration_log_pmf"]


def duration_log_pmf(
    duration_mean: Float[ArrayLike, "*models states"],
    duration_variance: Float[ArrayLike, "*models states"],
    max_duration: int,
) -> Float[Array, "*models states max_dur"]:
    r"""Log probability of each duration ``d = 1 .. max_duration`` under each state's Gaussian.

    .. math::
        \log p_s(d) = -\frac{(d - \mu_s)^2}{2\sigma^2_s}
            - \log \sum_{d'=1}^{D_{\max}} \exp\!\Big(-\frac{(d' - \mu_s)^2}{2\sigma^2_s}\Big)

    i.e. the Gaussian density evaluated at the integers and normalised over that support (the
    Gaussian's own normalising constant cancels). Smooth in both parameters, so gradients reach
    duration means and variances. Keeps the dtype of ``duration_mean``.

    **Arguments:**

    - `duration_mean`: `(*models, states)` mean durations, frames.
    - `duration_variance`: `(*models, states)` variances, frames^2 (> 0).
    - `max_duration`: static int, the longest duration a state can last.

    **Returns:**

    `(*models, states, max_dur)`; column ``d - 1`` holds ``log p_s(d)``.

    ```python
    logp = duration_log_pmf(jnp.array([4.0, 7.5]), jnp.array([1.0, 4.0]), 12)  # (2, 12)
    ```
    """
    if not isinstance(max_duration, int) or isinstance(max_duration, bool) or max_duration < 1:
        raise ConfigurationError(
            f"max_duration must be a positive Python int (static); got {max_duration!r}"
        )
    mean = jnp.asarray(duration_mean)
    if not jnp.issubdtype(mean.dtype, jnp.floating):
        mean = mean.astype(jnp.result_type(float))
    variance = jnp.asarray(duration_variance, dtype=mean.dtype)
    d = jnp.arange(1, max_duration + 1, dtype=mean.dtype)
    logits = -0.5 * jnp.square(d - mean[..., None]) / variance[..., None]
    return logits - logsumexp(logits, axis=-1, keepdims=True)
