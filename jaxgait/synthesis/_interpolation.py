"""Interpolation and extrapolation of gait models (paper eq. 1), and mixes of several models.

The paper builds new speeds by moving along the line between two speed models of one subject:

    pdf_new = pdf_a + interp * (pdf_b - pdf_a)                                   (eq. 1)

applied to every Gaussian's mean (observation means and state-duration means). ``interp`` in
[0, 1] interpolates; ``interp < 0`` and ``interp > 1`` extrapolate (the paper uses -1 .. 2).

Variances are not covered by eq. 1. A linear rule ``v_a + interp * (v_b - v_a)`` (what HTS
does) turns negative as soon as one extrapolates far enough, so the default here is the
**log-space (geometric) rule**

    v_new = exp(log v_a + interp * (log v_b - log v_a)) = v_a^(1 - interp) * v_b^interp,

which equals the endpoints at interp 0 and 1, is positive for every real interp, and is smooth
(so gradients in interp exist everywhere). ``variance_rule="linear"`` gives HTS's linear rule
with the result floored at ``variance_floor`` (relative to the smaller endpoint variance, so that
the floor has the data's units).

Everything is pure arithmetic on the :class:`GaitModel` pytree: it works on single models and on
banks (leading ``models`` axes broadcast), under ``jax.vmap`` and ``jax.grad``. The bone offsets
are combined linearly too (they are equal when both models belong to one subject).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._types import ArrayLike, Float, VarianceRule
from ..errors import ConfigurationError, ShapeError
from ..model._model import GaitModel

__all__ = ["interpolate", "mix", "VARIANCE_RULES"]

VARIANCE_RULES = ("log", "linear")
"""How variances are combined: ``"log"`` (geometric, default) or ``"linear"`` (HTS, floored)."""


def _check_compatible(a: GaitModel, b: GaitModel) -> None:
    for field in ("step_names", "joint_names", "parents", "end_site_parents", "fps", "windows"):
        if getattr(a, field) != getattr(b, field):
            raise ShapeError(
                f"interpolate: the two models differ in {field!r}; interpolation needs models that "
                "share one structure (adapt both from the same average model)."
            )
    if a.mean.shape[-3:] != b.mean.shape[-3:]:
        raise ShapeError(f"interpolate: model shapes differ: {a.mean.shape} vs {b.mean.shape}")


def _check_rule(variance_rule: str) -> None:
    if variance_rule not in VARIANCE_RULES:
        raise ConfigurationError(
            f"variance_rule={variance_rule!r}; use one of {VARIANCE_RULES} ('log' stays positive "
            "for any interp, 'linear' is HTS's rule floored at variance_floor)."
        )


def _combine_variance(va, vb, t, rule, floor):
    if rule == "log":
        moved = jnp.exp(jnp.log(va) + t * (jnp.log(vb) - jnp.log(va)))
    else:
        moved = va + t * (vb - va)
    # Both rules are floored: under extrapolation the log rule shrinks a variance geometrically
    # (v_a^3 / v_b^2 at interp -2 reached 7e-14), and such precisions make MLPG's system
    # singular in float32 (the walk came out NaN).
    return jnp.maximum(moved, floor * jnp.minimum(va, vb))


def interpolate(
    model_a: GaitModel,
    model_b: GaitModel,
    interp: Float[ArrayLike, ""],
    *,
    variance_rule: VarianceRule = "log",
    variance_floor: float = 0.01,
) -> GaitModel:
    """Interpolate (or extrapolate) two gait models: paper eq. 1 on every Gaussian.

    Means (observation and duration) move linearly, ``mu = mu_a + interp * (mu_b - mu_a)``;
    variances move linearly in log space, ``v = v_a^(1 - interp) v_b^interp`` (default), or
    linearly, ``v = v_a + interp (v_b - v_a)`` (``variance_rule="linear"``, HTS); under either
    rule a variance never falls below ``variance_floor * min(v_a, v_b)`` (extrapolation would
    otherwise drive it to zero or below). Inside [0, 1] the floor never binds. Duration means
    may become small or negative under strong extrapolation; synthesis clips state durations at
    one frame.

    **Arguments:**

    - `model_a`, `model_b`: :class:`GaitModel` (single models or banks of equal ``models`` shape)
      with the same structure.
    - `interp`: scalar interpolation factor (0 gives `model_a`, 1 gives `model_b`); traced.
    - `variance_rule`: ``"log"`` or ``"linear"``.
    - `variance_floor`: relative floor of both rules (a fraction of the smaller variance).

    **Returns:** a :class:`GaitModel` of the same shape.

    ```python
    faster = jaxgait.interpolate(slow_model, fast_model, 1.5)   # extrapolate past "fast"
    ```
    """
    _check_compatible(model_a, model_b)
    _check_rule(variance_rule)
    t = jnp.asarray(interp, dtype=model_a.mean.dtype)
    if t.ndim != 0:
        raise ShapeError(f"interp must be a scalar (use jax.vmap for a grid); got shape {t.shape}")

    def lin(x, y):
        return x + t * (y - x)

    return eqx.tree_at(
        lambda m: (m.duration_mean, m.duration_variance, m.mean, m.variance, m.offsets,
                   m.end_site_offsets, m.stride_scale),
        model_a,
        (
            lin(model_a.duration_mean, model_b.duration_mean),
            _combine_variance(model_a.duration_variance, model_b.duration_variance, t,
                              variance_rule, variance_floor),
            lin(model_a.mean, model_b.mean),
            _combine_variance(model_a.variance, model_b.variance, t, variance_rule,
                              variance_floor),
            lin(model_a.offsets, model_b.offsets),
            lin(model_a.end_site_offsets, model_b.end_site_offsets),
            lin(model_a.stride_scale, model_b.stride_scale),
        ),
    )


def mix(
    model_bank: GaitModel,
    weights: Float[ArrayLike, " models"],
    *,
    variance_rule: VarianceRule = "log",
    variance_floor: float = 0.01,
    check_sum: bool = True,
) -> GaitModel:
    """A weighted combination of the models of a bank (e.g. a style mixing several subjects).

    ``mu = sum_i w_i mu_i`` for observation and duration means and the bone offsets; variances
    ``v = exp(sum_i w_i log v_i)`` (default) or ``sum_i w_i v_i``, either at least
    ``variance_floor * min_i v_i`` (weights outside the simplex extrapolate).
    The weights must sum to one (affine combination) but may be negative or larger than one
    (extrapolation). For a bank of two models, ``mix(bank, [1 - t, t])`` equals
    ``interpolate(bank[0], bank[1], t)``.

    **Arguments:**

    - `model_bank`: a :class:`GaitModel` bank with one leading ``models`` axis.
    - `weights`: `(models,)`, summing to one (checked with ``eqx.error_if`` when `check_sum`).
    - `variance_rule`, `variance_floor`: as in :func:`interpolate`.

    **Returns:** a single :class:`GaitModel`.

    ```python
    blend = jaxgait.mix(bank[:3], jnp.array([0.5, 0.3, 0.2]))   # keys[:3]: s01 fast, normal, slow
    ```
    """
    _check_rule(variance_rule)
    if len(model_bank.batch_shape) != 1:
        raise ShapeError(
            f"mix needs a bank with exactly one leading models axis; got {model_bank.batch_shape}"
        )
    w = jnp.asarray(weights, dtype=model_bank.mean.dtype)
    n = model_bank.batch_shape[0]
    if w.shape != (n,):
        raise ShapeError(f"weights must have shape ({n},) to match the bank; got {w.shape}")
    if check_sum:
        tol = 1e-4 if w.dtype == jnp.float32 else 1e-8
        w = eqx.error_if(w, jnp.abs(jnp.sum(w) - 1.0) > tol,
                         "mix: weights must sum to one (affine combination of models)")

    def wsum(x):
        return jnp.tensordot(w, x, axes=1)

    def wvar(x):
        moved = jnp.exp(wsum(jnp.log(x))) if variance_rule == "log" else wsum(x)
        return jnp.maximum(moved, variance_floor * jnp.min(x, axis=0))  # as in interpolate

    single = jax.tree_util.tree_map(lambda x: x[0], model_bank)
    return eqx.tree_at(
        lambda m: (m.duration_mean, m.duration_variance, m.mean, m.variance, m.offsets,
                   m.end_site_offsets, m.stride_scale),
        single,
        (
            wsum(model_bank.duration_mean),
            wvar(model_bank.duration_variance),
            wsum(model_bank.mean),
            wvar(model_bank.variance),
            wsum(model_bank.offsets),
            wsum(model_bank.end_site_offsets),
            wsum(model_bank.stride_scale),
        ),
    )
