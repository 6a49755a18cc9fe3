"""Speaker-adaptive training (SAT): the canonical model re-estimated from the statistics of
every group's takes seen through that group's transforms.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from .._types import Array
from ..data._validation import validate_training_takes
from ..model._model import GaitModel
from ._adaptation import (
    AdaptationConfig,
    adapt_group,
    check_group_chunk,
    map_groups,
    report_unconverged,
    resolve_config,
    stack_batches,
    to_training_takes,
    training_settings,
)
from ._em import MIN_OCCUPANCY, observation_update
from ._statistics import GaitStatistics, gait_statistics
from ._transforms import (
    MIN_DURATION_MEAN,
    GaitTransform,
    apply_transform,
    block_size_of,
    duration_moments,
)

__all__ = [
    "adaptive_training",
]


# ------------------------------------------------------------------------------------- SAT
def _transformed_statistics(stats: GaitStatistics, transform: GaitTransform) -> GaitStatistics:
    """Statistics of the transformed features A o + b (per step model) and durations."""
    w = jnp.concatenate([transform.A, transform.bias[..., None]], axis=-1)  # (M, nb, B, B+1)
    x = stats.blocks  # (M, N, nb, B+1, B+1)
    first = jnp.einsum("mbri,mnbi->mnbr", w, x[..., :, -1])
    second = jnp.einsum("mbri,mnbij,mbrj->mnbr", w, x, w)
    m, n = first.shape[:2]
    return GaitStatistics(
        occupancy=stats.occupancy,
        first=first.reshape(m, n, -1),
        second=second.reshape(m, n, -1),
        blocks=None,
        duration=stats.duration,
        log_likelihood=stats.log_likelihood,
        n_frames=stats.n_frames,
        n_failed=stats.n_failed,
    )


def _sat_moment_durations(stats, transform):
    n0, n1, n2 = duration_moments(stats)
    a = transform.duration_scale[:, None]
    c = transform.duration_bias[:, None]
    return n0, (n1 - c * n0) / a, (n2 - 2 * c * n1 + c * c * n0) / a**2


@eqx.filter_jit
def _sat_step(canonical, batches, config: AdaptationConfig, floor, group_chunk):
    bsz = block_size_of(canonical, config.blocking)

    def group(b):
        _, transform, _ = adapt_group(
            canonical, b, AdaptationConfig(**{**config.__dict__, "map_tau": None})
        )
        model = apply_transform(canonical, transform)
        stats = gait_statistics(model, b, max_duration=config.max_duration, block_size=bsz)
        ts = _transformed_statistics(stats, transform)
        n0, n1, n2 = _sat_moment_durations(stats, transform)
        return ts, n0, n1, n2, transform.n_unconverged

    ts, n0, n1, n2, n_bad = map_groups(group, batches, group_chunk)
    ts = jax.tree_util.tree_map(lambda x: x.sum(0), ts)
    n0, n1, n2 = n0.sum(0), n1.sum(0), n2.sum(0)
    # the EM M-step of the transformed statistics (EM's occupancy threshold and floors)
    mean, var = observation_update(canonical, ts, floor)
    okd = n0 > MIN_OCCUPANCY
    dm = jnp.where(okd, n1 / jnp.maximum(n0, 1e-12), canonical.duration_mean)
    dv = jnp.where(
        okd,
        jnp.maximum(n2 / jnp.maximum(n0, 1e-12) - dm**2, config.min_duration_variance),
        canonical.duration_variance,
    )
    new = eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance),
        canonical,
        (mean, var, jnp.maximum(dm, MIN_DURATION_MEAN), dv),
    )
    # every group has a take with frames (validate_training_takes): n_frames > 0
    return new, ts.log_likelihood / ts.n_frames, n_bad


def adaptive_training(
    average_model: GaitModel,
    groups: dict,
    *,
    iterations: int = 2,
    variance_floor: Array | None = None,
    group_chunk: int = 8,
    config: AdaptationConfig | None = None,
    callback: Callable[[int, float], None] | None = None,
) -> GaitModel:
    """Speaker-adaptive training: re-estimate the canonical model given per-group transforms.

    Each iteration fits every group's CMLLR + duration transforms to the current canonical
    model, then re-estimates the canonical means/variances from the *transformed* statistics
    :math:`\\sum\\gamma (A o + b)`, :math:`\\sum\\gamma (A o + b)^2` summed over groups (and
    the durations from :math:`(d - \\delta)/\\alpha`), so that the canonical model explains
    what the transforms leave.

    **Arguments:** `groups`: ``{key: [TrainingTake, ...]}``; `iterations`: 0 turns SAT off;
    `config`: the :class:`AdaptationConfig` of the transform fits (MAP is not used here).

    **Returns:** the canonical GaitModel.
    """
    keys = list(groups)
    glist = [to_training_takes(groups[k], average_model) for k in keys]
    validate_training_takes([t for g in glist for t in g], n_states=average_model.n_states,
                            model=average_model)
    check_group_chunk(group_chunk)
    config = resolve_config(average_model, glist, config)
    batches = stack_batches(glist, average_model.windows, average_model.mean.dtype)
    if variance_floor is None:
        variance_floor = 1e-3 * jnp.min(average_model.variance, axis=(0, 1))
    model = average_model
    for it in range(iterations):
        model, ll, n_bad = _sat_step(model, batches, config, variance_floor,
                                     min(group_chunk, len(keys)))
        report_unconverged(n_bad, keys, f"adaptive training, iteration {it}")
        if callback is not None:
            callback(it, float(ll))
    return model.replace(training=training_settings(model, adaptive_training={
        "iterations": iterations, "groups": len(keys), **config.__dict__}))
