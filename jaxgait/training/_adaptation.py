"""Adaptation of the average model: CMLLR / CSMAPLR feature transforms, duration transforms,
MAP, adaptive training (SAT) and the whole paper pipeline.

Feature transform (CMLLR, per regression class c and block b of the features)

.. math::
    \\hat o_b = A_{cb}\\, o_b + b_{cb} \\sim \\mathcal N(\\mu_{sb}, \\Sigma_{sb})
    \\iff o_b \\sim \\mathcal N\\big(A_{cb}^{-1}(\\mu_{sb} - b_{cb}),
    A_{cb}^{-1}\\Sigma_{sb}A_{cb}^{-\\top}\\big)

fitted on the EM auxiliary function (rows :math:`w_r = [a_r\\, b_r]`, :math:`\\xi = [o; 1]`)

.. math::
    Q(W) = \\beta \\log|\\det A| - \\tfrac12\\sum_r \\big(w_r G_r w_r^\\top - 2 w_r k_r^\\top\\big)
           - \\tfrac{\\tau}{2}\\lVert W - W_{\\mathrm{parent}}\\rVert^2,

:math:`G_r = \\sum_s \\sigma^{-2}_{sr}\\sum_t\\gamma_t(s)\\xi_t\\xi_t^\\top`,
:math:`k_r = \\sum_s \\sigma^{-2}_{sr}\\mu_{sr}\\sum_t\\gamma_t(s)\\xi_t^\\top`,
:math:`\\beta = \\sum_{s,t}\\gamma_t(s)`. The last term is CSMAPLR's structural prior: the
root (global) class shrinks towards the identity, each step model's class towards the root.
The adapted model keeps diagonal variances: :math:`\\mathrm{diag}(A^{-1}\\Sigma A^{-\\top})`.

Durations: :math:`d \\sim \\mathcal N(\\alpha_c m_s + \\delta_c, \\alpha_c^2 v_s)` per class.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _linalg
from .._buckets import round_up
from .._types import Array, Blocking, Float, Int, Regression
from ..data._takes import TrainingTake, as_training_takes, convert_takes
from ..data._validation import validate_training_takes
from ..errors import ConfigurationError, TrainingDataError
from ..model._model import GaitModel
from ._em import (
    GaitStatistics,
    TakeBatch,
    converged,
    fit_average_model,
    gait_statistics,
    make_batch,
    max_duration_for,
    newton_polish,
    stride_scale_of,
)

__all__ = [
    "GaitTransform",
    "AdaptationConfig",
    "identity_transform",
    "apply_transform",
    "fit_cmllr",
    "fit_duration_transform",
    "fit_mllr_mean",
    "map_update",
    "adapt",
    "adapt_all",
    "adapt_all_details",
    "AdaptationDetails",
    "adaptive_training",
    "train_gait_models",
    "select_model",
]

BLOCKINGS = ("joint", "window", "full")


def block_size_of(model: GaitModel, blocking: Blocking) -> int:
    """Features per block: 3 (one joint's exp map in one window), static_feat, or feat."""
    if blocking == "joint":
        return 3
    if blocking == "window":
        return model.n_static
    if blocking == "full":
        return model.n_features
    raise ConfigurationError(f"blocking must be one of {BLOCKINGS}; got {blocking!r}")


# --------------------------------------------------------------------------------- transform
class GaitTransform(eqx.Module):
    """Per-step-model CMLLR feature transforms and duration transforms of a GaitModel.

    Regression classes are resolved: each step model carries its own transform (equal to the
    global one for ``regression="global"`` or for a step model with too little data).

    - `A`: `(*models, step_models, n_blocks, block, block)`; `bias`: `(..., n_blocks, block)`.
    - `duration_scale`, `duration_bias`: `(*models, step_models)`.
    """

    A: Float[Array, "*models step_models n_blocks block block"]
    bias: Float[Array, "*models step_models n_blocks block"]
    duration_scale: Float[Array, "*models step_models"]
    duration_bias: Float[Array, "*models step_models"]
    n_unconverged: Int[Array, "*models"] = eqx.field(
        default_factory=lambda: jnp.zeros((), jnp.int32))
    """How many of the optimistix fits behind this transform (CMLLR blocks, duration classes)
    stopped without reaching their tolerance (their last iterate is used); 0 when all did."""


def identity_transform(model: GaitModel, blocking: Blocking = "joint") -> GaitTransform:
    """The transform that leaves ``model`` unchanged."""
    b = block_size_of(model, blocking)
    nb = model.n_features // b
    dt = model.mean.dtype
    m = model.n_step_models
    return GaitTransform(
        jnp.broadcast_to(jnp.eye(b, dtype=dt), (m, nb, b, b)),
        jnp.zeros((m, nb, b), dt),
        jnp.ones((m,), dt),
        jnp.zeros((m,), dt),
    )


def apply_transform(model: GaitModel, transform: GaitTransform) -> GaitModel:
    """The model-space equivalent of a transform (ONE model), diagonal variances kept.

    .. math::
        \\mu' = A^{-1}(\\mu - b),\\quad \\sigma'^2_i = \\sum_k (A^{-1})_{ik}^2\\sigma^2_k,\\quad
        m' = \\alpha m + \\delta,\\quad v' = \\alpha^2 v
    """
    m, n = model.n_step_models, model.n_states
    b = transform.A.shape[-1]
    a_inv = _linalg.inv(transform.A)  # (M, nb, B, B)
    mu = model.mean.reshape(m, n, -1, b)
    var = model.variance.reshape(m, n, -1, b)
    mean = jnp.einsum("mbij,mnbj->mnbi", a_inv, mu - transform.bias[:, None])
    variance = jnp.einsum("mbij,mnbj->mnbi", a_inv**2, var)
    s = transform.duration_scale[:, None]
    dmean = jnp.maximum(s * model.duration_mean + transform.duration_bias[:, None], 1.0)
    dvar = s**2 * model.duration_variance
    return eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance),
        model,
        (mean.reshape(model.mean.shape), variance.reshape(model.mean.shape), dmean, dvar),
    )


# --------------------------------------------------------------------------------- CMLLR fit
def _cmllr_objective(w, args):
    """-Q / scale for ONE block: w (B, B+1) rows [A | b]."""
    g, k, beta, tau, w_prior, scale = args
    a = w[:, :-1]
    _, logdet = _linalg.slogdet(a)
    quad = jnp.einsum("ri,rij,rj->", w, g, w) - 2 * jnp.sum(w * k)
    prior = tau * jnp.sum((w - w_prior) ** 2)
    return -(beta * logdet - 0.5 * quad - 0.5 * prior) / scale


def cmllr_row_sweeps(g, k, beta, tau, w_prior, w, n_sweeps: int):
    """``n_sweeps`` sweeps of the closed-form row-by-row CMLLR update (Gales 1998, as in HTS).

    With the prior folded in (``G'_r = G_r + tau I``, ``k'_r = k_r + tau w_prior_r``) the
    auxiliary function of row ``r`` given the other rows is
    ``beta log|p_r . w_r| - w_r G'_r w_r / 2 + w_r . k'_r`` with ``p_r = [cofactors of row r of
    A, 0]``; its stationary points are ``w_r = (alpha p_r + k'_r) G'_r^-1`` where
    ``e alpha^2 + f alpha - beta = 0`` (``e = p G'^-1 p``, ``f = p G'^-1 k'``). The positive root
    is the row's exact maximiser with ``det A > 0`` (the identity's side of ``det A = 0``, where
    the log-determinant is finite), so each row update can only increase the auxiliary function
    (coordinate ascent) and A never becomes a reflection.
    """
    w = jnp.asarray(w)
    bsz = w.shape[0]
    dt = w.dtype
    g, k, w_prior = (jnp.asarray(x, dt) for x in (g, k, w_prior))
    gp = g + tau * jnp.eye(bsz + 1, dtype=dt)
    kp = k + tau * w_prior
    ginv = _linalg.inv(gp)  # (B, B+1, B+1)
    gk = jnp.einsum("rij,rj->ri", ginv, kp)
    tiny = jnp.finfo(dt).tiny

    def row(i, w):
        a = w[:, :-1]
        cof = (_linalg.det(a) * _linalg.inv(a))[:, i]  # cofactors of row i: adj(A)^T
        p = jnp.concatenate([cof, jnp.zeros((1,), dt)])
        gi = ginv[i]
        gp_ = gi @ p
        e = jnp.maximum(p @ gp_, tiny)
        f = gp_ @ kp[i]
        # The positive root keeps det A = p . w_r = alpha e + f > 0 (the basin of the identity,
        # where BFGS from the identity stays; the negative root would reflect the features).
        # With no data (beta = 0) the row is the prior's maximiser, alpha = 0.
        alpha = jnp.where(beta > 0, (-f + jnp.sqrt(f * f + 4.0 * e * beta)) / (2.0 * e), 0.0)
        new = alpha * gp_ + gk[i]
        ok = jnp.all(jnp.isfinite(new))
        return w.at[i].set(jnp.where(ok, new, w[i]))

    return jax.lax.fori_loop(0, n_sweeps * bsz, lambda n, w: row(n % bsz, w), w)


def solve_cmllr_block(g, k, beta, tau, w_prior, w_init, *, rtol=1e-7, atol=1e-7, max_steps=256,
                      sweeps: int = 8):
    """Maximise the CMLLR auxiliary function of ONE block: ``sweeps`` closed-form row-by-row
    sweeps (:func:`cmllr_row_sweeps`, HTS's update) from ``w_init``, then optimistix BFGS from
    there to the tolerance (few steps: it starts next to the optimum), which also tells whether
    the fit converged.

    **Arguments:** `g`: `(block, block+1, block+1)`; `k`: `(block, block+1)`; `beta`: `()`
    occupancy; `tau`: `()` prior weight; `w_prior`, `w_init`: `(block, block+1)`.

    **Returns:** `(block, block+1)` the transform rows ``[A | b]``, and whether BFGS converged.
    """
    scale = jnp.maximum(beta + tau, 1e-6)
    if sweeps:
        w_init = cmllr_row_sweeps(g, k, beta, tau, w_prior, w_init, sweeps)
    sol = optx.minimise(
        _cmllr_objective,
        optx.BFGS(rtol=rtol, atol=atol),
        w_init,
        args=(g, k, beta, tau, w_prior, scale),
        max_steps=max_steps,
        throw=False,  # inside vmapped fits: the outcome is returned, counted and reported
    )
    args = (g, k, beta, tau, w_prior, scale)
    sol = newton_polish(_cmllr_objective, sol, args)
    return sol.value, converged(_cmllr_objective, sol, args)


def cmllr_statistics(model: GaitModel, stats: GaitStatistics):
    """Per step model (G, k, beta) of the CMLLR auxiliary function, and the global ones."""
    m, n = model.n_step_models, model.n_states
    bsz = stats.blocks.shape[-1] - 1
    prec = (1.0 / model.variance).reshape(m, n, -1, bsz)
    pm = (model.mean / model.variance).reshape(m, n, -1, bsz)
    g = jnp.einsum("mnbr,mnbij->mbrij", prec, stats.blocks)
    k = jnp.einsum("mnbr,mnbi->mbri", pm, stats.blocks[..., :, -1])
    beta = stats.occupancy.sum(-1)
    return g, k, beta


def fit_cmllr(
    model: GaitModel,
    stats: GaitStatistics,
    *,
    regression: Regression = "step",
    prior_weight: float = 1.0,
    min_class_occupancy: float = 50.0,
    init: GaitTransform | None = None,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    max_steps: int = 256,
) -> tuple[Array, Array, Array]:
    """Fit CMLLR / CSMAPLR feature transforms of ONE model to statistics (optimistix BFGS).

    ``regression="global"``: one class (prior: identity). ``"step"``: the CSMAPLR tree
    root -> six step-model classes; the root is fitted first (shrunk towards identity with
    ``prior_weight``), then each step model (shrunk towards the root); a step model with less
    than ``min_class_occupancy`` frames of data uses the root's transform.

    **Arguments:** `model`: the model the transform maps the data onto (average model);
    `stats`: statistics with `blocks`.

    **Returns:** ``(A, bias, n_unconverged)``: as in :class:`GaitTransform`, and how many block
    fits stopped before their tolerance.
    """
    if stats.blocks is None:
        raise ConfigurationError("fit_cmllr needs statistics with blocks (block_size=...)")
    if regression not in ("global", "step"):
        raise ConfigurationError(f"regression must be 'global' or 'step'; got {regression!r}")
    g, k, beta = cmllr_statistics(model, stats)  # (M, nb, B, B+1, B+1), (M, nb, B, B+1), (M,)
    m, nb, bsz = g.shape[0], g.shape[1], g.shape[2]
    dt = model.mean.dtype
    eye = jnp.concatenate([jnp.eye(bsz, dtype=dt), jnp.zeros((bsz, 1), dt)], axis=1)
    eye = jnp.broadcast_to(eye, (nb, bsz, bsz + 1))
    tau = jnp.asarray(prior_weight, dt)
    if init is None:
        w_init = jnp.broadcast_to(eye, (m,) + eye.shape)
    else:
        w_init = jnp.concatenate([init.A, init.bias[..., None]], axis=-1)
    solve = jax.vmap(
        lambda g_, k_, b_, wp, wi: solve_cmllr_block(
            g_, k_, b_, tau, wp, wi, rtol=rtol, atol=atol, max_steps=max_steps
        ),
        in_axes=(0, 0, None, 0, 0),
    )
    root_init = w_init.mean(0) if init is not None else eye
    w_root, ok_root = solve(g.sum(0), k.sum(0), beta.sum(), eye, root_init)  # (nb, B, B+1)
    n_bad = jnp.sum(~ok_root).astype(jnp.int32)
    if regression == "global":
        w = jnp.broadcast_to(w_root, (m,) + w_root.shape)
    else:
        w_child, ok_child = jax.vmap(lambda g_, k_, b_, wi: solve(g_, k_, b_, w_root, wi))(
            g, k, beta, w_init
        )
        use = (beta > min_class_occupancy)[:, None, None, None]
        w = jnp.where(use, w_child, w_root[None])
        n_bad = n_bad + jnp.sum(~ok_child & use[:, :, 0, 0]).astype(jnp.int32)
    return w[..., :-1], w[..., -1], n_bad


# ------------------------------------------------------------------------------ durations
def _duration_moments(stats: GaitStatistics):
    d = jnp.arange(1, stats.duration.shape[-1] + 1, dtype=stats.duration.dtype)
    return stats.duration.sum(-1), stats.duration @ d, stats.duration @ (d * d)


def _duration_objective(p, args):
    """-Q / scale of the duration transform of one class: p = (log alpha, delta)."""
    n0, n1, n2, mean, var, tau, p_prior, scale = args
    alpha = jnp.exp(p[0])
    mu = alpha * mean + p[1]
    v = alpha**2 * var
    q = -0.5 * n0 * jnp.log(v) - (n2 - 2 * n1 * mu + n0 * mu**2) / (2 * v)
    prior = tau * jnp.sum((p - p_prior) ** 2)
    return -(jnp.sum(q) - 0.5 * prior) / scale


def fit_duration_transform(
    model: GaitModel,
    stats: GaitStatistics,
    *,
    regression: Regression = "step",
    prior_weight: float = 1.0,
    min_class_occupancy: float = 3.0,
    tolerance: float | None = None,
    max_steps: int = 128,
) -> tuple[Array, Array, Array]:
    """Fit the duration transform ``(alpha, delta)`` per step model (CSMAPLR tree as features).

    Maximises :math:`\\sum_s\\sum_d \\chi_s(d)\\log\\mathcal N(d;\\alpha m_s + \\delta,
    \\alpha^2 v_s)` with optimistix BFGS over :math:`(\\log\\alpha, \\delta)`.
    ``tolerance``: of BFGS (default 1e-4 for float32 models, 1e-9 for float64), within
    ``max_steps``.

    **Returns:** ``(duration_scale, duration_bias, n_unconverged)``: each `(step_models,)`, and
    how many class fits stopped before their tolerance.
    """
    n0, n1, n2 = _duration_moments(stats)  # (M, N)
    dt = model.mean.dtype
    tau = jnp.asarray(prior_weight, dt)
    zero = jnp.zeros(2, dt)
    if tolerance is None:  # reachable in the model's dtype
        tolerance = 1e-4 if jnp.finfo(dt).bits <= 32 else 1e-9
    tol = tolerance

    def solve(n0_, n1_, n2_, mean, var, p_prior):
        scale = jnp.maximum(n0_.sum() + tau, 1e-6)
        sol = optx.minimise(
            _duration_objective,
            optx.BFGS(rtol=tol, atol=tol),
            p_prior,
            args=(n0_, n1_, n2_, mean, var, tau, p_prior, scale),
            max_steps=max_steps,
            throw=False,  # inside vmapped fits: the outcome is returned, counted and reported
        )
        args = (n0_, n1_, n2_, mean, var, tau, p_prior, scale)
        sol = newton_polish(_duration_objective, sol, args)
        return sol.value, converged(_duration_objective, sol, args)

    dm, dv = model.duration_mean, model.duration_variance
    root, ok_root = solve(n0.ravel(), n1.ravel(), n2.ravel(), dm.ravel(), dv.ravel(), zero)
    n_bad = (~ok_root).astype(jnp.int32)
    if regression == "global":
        p = jnp.broadcast_to(root, (n0.shape[0], 2))
    else:
        child, ok_child = jax.vmap(lambda a, b, c, d, e: solve(a, b, c, d, e, root))(
            n0, n1, n2, dm, dv)
        # per step model occupancy in "occurrences" of the step: duration counts per state
        use = (n0.mean(-1) > min_class_occupancy)[:, None]
        p = jnp.where(use, child, root[None])
        n_bad = n_bad + jnp.sum(~ok_child & use[:, 0]).astype(jnp.int32)
    return jnp.exp(p[:, 0]), p[:, 1], n_bad


# ------------------------------------------------------------------------------ MLLR (means)
def fit_mllr_mean(
    model: GaitModel, stats: GaitStatistics, *, block_size: int = 3
) -> tuple[Array, Array]:
    """Mean-only MLLR of ONE model, one global class: :math:`\\mu' = A\\mu + b` per block.

    Fitted with optimistix (Levenberg-Marquardt) on the weighted least-squares form of the
    auxiliary function, residuals :math:`\\sqrt{\\gamma_s}\\sigma_{sr}^{-1}(w_r\\xi_s -
    \\bar o_{sr})`, :math:`\\xi_s = [\\mu_{sb}; 1]`.

    **Returns:** ``(A, bias)``: `(n_blocks, block, block)`, `(n_blocks, block)`.
    """
    m, n = model.n_step_models, model.n_states
    occ = stats.occupancy.reshape(-1)
    safe = jnp.maximum(occ, 1e-12)
    obar = (stats.first.reshape(m * n, -1) / safe[:, None]).reshape(m * n, -1, block_size)
    mu = model.mean.reshape(m * n, -1, block_size)
    sd = jnp.sqrt(model.variance).reshape(m * n, -1, block_size)
    xi = jnp.concatenate([mu, jnp.ones(mu.shape[:-1] + (1,), mu.dtype)], axis=-1)
    sw = jnp.sqrt(occ)[:, None, None]
    nb = mu.shape[1]
    dt = model.mean.dtype
    w0 = jnp.broadcast_to(
        jnp.concatenate([jnp.eye(block_size, dtype=dt), jnp.zeros((block_size, 1), dt)], 1),
        (nb, block_size, block_size + 1),
    )

    def residuals(w, _):
        pred = jnp.einsum("bri,sbi->sbr", w, xi)
        return sw * (pred - obar) / sd

    sol = optx.least_squares(
        residuals, optx.LevenbergMarquardt(rtol=1e-9, atol=1e-9), w0, max_steps=64, throw=True
    )  # a host-level fit: an optimistix error names the failure
    return sol.value[..., :-1], sol.value[..., -1]


# -------------------------------------------------------------------------------------- MAP
def map_update(
    model: GaitModel,
    stats: GaitStatistics,
    *,
    tau: float = 10.0,
    duration_tau: float = 2.0,
    min_duration_variance: float = 1.0,
    variance_floor_ratio: float = 0.01,
    variances: bool = True,
) -> GaitModel:
    """MAP re-estimation of ONE model with itself as prior (weight ``tau`` frames).

    .. math::
        \\hat\\mu_s = \\frac{\\tau\\mu_s + \\sum_t\\gamma_t(s)o_t}
        {\\tau + \\sum_t\\gamma_t(s)},\\quad
        \\hat\\sigma^2_s = \\frac{\\tau(\\sigma^2_s + \\mu_s^2) + \\sum_t\\gamma_t(s)o_t^2}
        {\\tau + \\sum_t\\gamma_t(s)} - \\hat\\mu_s^2

    and the same for durations with ``duration_tau`` (in step occurrences). With
    ``variances=False`` only the means (and durations) are re-estimated.
    """
    occ = stats.occupancy[..., None]
    mu, var = model.mean, model.variance
    mean = (tau * mu + stats.first) / (tau + occ)
    second = (tau * (var + mu**2) + stats.second) / (tau + occ)
    variance = jnp.maximum(second - mean**2, variance_floor_ratio * var)
    if not variances:
        variance = var
    n0, n1, n2 = _duration_moments(stats)
    dm, dv = model.duration_mean, model.duration_variance
    dmean = (duration_tau * dm + n1) / (duration_tau + n0)
    dsec = (duration_tau * (dv + dm**2) + n2) / (duration_tau + n0)
    dvar = jnp.maximum(dsec - dmean**2, min_duration_variance)
    return eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance),
        model,
        (mean, variance, jnp.maximum(dmean, 1.0), dvar),
    )


# ------------------------------------------------------------------------------- adaptation
@dataclass(frozen=True)
class AdaptationConfig:
    """Options of the adaptation (static: changing one recompiles).

    - `blocking`: feature blocks of the CMLLR transform: "joint" (3x3 per joint and window,
      the default: cheap and natural for exp maps), "window" (static/delta/delta-delta) or
      "full".
    - `regression`: "global" or "step" (CSMAPLR tree root -> step models by occupancy).
    - `prior_weight`: CSMAPLR prior weight (frames); `duration_prior_weight`: for durations.
    - `min_class_occupancy`: frames a step-model class needs for its own transform.
    - `rounds`: EM rounds of transform estimation.
    - `map_tau`, `map_duration_tau`: MAP prior weights (``None``: no MAP);
      `map_variances`: also MAP-update the variances (off by default: with a few takes per
      group they overfit, held-out likelihood drops).
    - `max_duration`: longest state duration (frames); ``None`` (the default): from the takes
      being adapted (``max_duration_for``), and at least 2.5 x the model's longest mean state
      duration.
    - `variance_floor_ratio`: adapted variances are floored per dimension at this ratio of
      the smallest variance the average model has in that dimension.
    - `solver_tolerance`, `solver_max_steps`: of the optimistix BFGS transform fits (default
      tolerance: 1e-4 for float32 models, which BFGS reaches in float32 arithmetic, 1e-8 for
      float64); a fit also counts as converged when its Newton decrement is at the dtype's
      resolution (:func:`jaxgait.training._em.converged`), and the others are reported.
    """

    max_duration: int | None = None
    blocking: Blocking = "joint"
    regression: Regression = "step"
    prior_weight: float = 100.0
    duration_prior_weight: float = 1.0
    min_class_occupancy: float = 50.0
    rounds: int = 3
    map_tau: float | None = 10.0
    map_duration_tau: float = 2.0
    map_variances: bool = False
    min_duration_variance: float = 1.0
    variance_floor_ratio: float = 0.1
    solver_tolerance: float | None = None
    solver_max_steps: int = 100


def _tolerance(config: AdaptationConfig, model: GaitModel) -> float:
    if config.solver_tolerance is not None:
        return float(config.solver_tolerance)
    return 1e-4 if jnp.finfo(model.mean.dtype).bits <= 32 else 1e-8


def _fit_transform(average, stats, config: AdaptationConfig, init):
    a, bias, n_bad = fit_cmllr(
        average,
        stats,
        regression=config.regression,
        prior_weight=config.prior_weight,
        min_class_occupancy=config.min_class_occupancy,
        init=init,
        rtol=_tolerance(config, average),
        atol=_tolerance(config, average),
        max_steps=config.solver_max_steps,
    )
    ds, db, n_bad_d = fit_duration_transform(
        average, stats, regression=config.regression, prior_weight=config.duration_prior_weight,
        tolerance=_tolerance(config, average), max_steps=config.solver_max_steps,
    )
    return GaitTransform(a, bias, ds, db, n_bad + n_bad_d)


def _adapt_group(average: GaitModel, batch: TakeBatch, config: AdaptationConfig):
    """Adapt ONE model to ONE group of takes: transform EM rounds, then MAP."""
    bsz = block_size_of(average, config.blocking)
    ident = identity_transform(average, config.blocking)

    floor = config.variance_floor_ratio * jnp.min(average.variance, axis=(0, 1))

    def transformed(transform):
        model = apply_transform(average, transform)
        return eqx.tree_at(lambda x: x.variance, model, jnp.maximum(model.variance, floor))

    def one_round(transform, _):
        model = transformed(transform)
        stats = gait_statistics(model, batch, max_duration=config.max_duration, block_size=bsz)
        new = _fit_transform(average, stats, config, transform)
        return new, stats.log_likelihood / jnp.maximum(stats.n_frames, 1)

    transform, lls = jax.lax.scan(one_round, ident, None, length=config.rounds)
    model = transformed(transform)
    stats = gait_statistics(model, batch, max_duration=config.max_duration)
    if config.map_tau is not None:
        model = map_update(
            model,
            stats,
            tau=config.map_tau,
            duration_tau=config.map_duration_tau,
            min_duration_variance=config.min_duration_variance,
            variances=config.map_variances,
        )
        model = eqx.tree_at(lambda x: x.variance, model, jnp.maximum(model.variance, floor))
    lls = jnp.concatenate([lls, (stats.log_likelihood / jnp.maximum(stats.n_frames, 1))[None]])
    return model, transform, lls


def _bank_of(average: GaitModel, params) -> GaitModel:
    """A bank sharing ``average``'s skeleton, from stacked (mean, var, dur mean, dur var)."""
    g = params[0].shape[0]
    offsets = jnp.broadcast_to(average.offsets, (g,) + average.offsets.shape)
    es = jnp.broadcast_to(average.end_site_offsets, (g,) + average.end_site_offsets.shape)
    frames = jnp.broadcast_to(average.source_frames, (g,) + average.source_frames.shape)
    scale = jnp.broadcast_to(average.stride_scale, (g,))
    return eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance, x.offsets,
                   x.end_site_offsets, x.source_frames, x.stride_scale),
        average,
        (*params, offsets, es, frames, scale),
    )


# Progress of a running adapt_all: the compiled program calls _group_done once per group (a
# host callback, the same function in every compilation, so nothing recompiles); it reports to
# the innermost sink pushed here by adapt_all_details, and does nothing when there is none.
_GROUP_SINKS: list[Callable[[], None]] = []


def _group_done(_) -> None:
    if _GROUP_SINKS:
        _GROUP_SINKS[-1]()


@eqx.filter_jit
def _adapt_groups(average, batches: TakeBatch, config: AdaptationConfig, group_chunk: int):
    def one(b):
        # only non-empty arrays cross lax.map (zero-size leaves break its batching reshape)
        model, transform, lls = _adapt_group(average, b, config)
        jax.debug.callback(_group_done, lls[-1])
        return (model.mean, model.variance, model.duration_mean, model.duration_variance), (
            transform, lls
        )

    params, (transforms, lls) = _map_groups(one, batches, group_chunk)
    return _bank_of(average, params), transforms, lls


def _map_groups(fn, batches: TakeBatch, group_chunk: int):
    """``fn`` over the leading groups axis: vmapped ``group_chunk`` at a time, scanned over
    chunks. Never vmaps over a size-1 axis (XLA:CPU in jax 0.10 segfaults on the vmapped
    while loops of the fit there): one group runs unbatched, and the groups are padded with
    copies of the first one to a multiple of the chunk rather than leaving a remainder."""
    n = batches.observations.shape[0]
    tree = jax.tree_util.tree_map
    if n == 1:
        return tree(lambda x: x[None], fn(tree(lambda x: x[0], batches)))
    chunk = max(1, min(group_chunk, n))
    if chunk == 1:
        return jax.lax.map(fn, batches)
    if chunk == n:
        return jax.vmap(fn)(batches)
    extra = -n % chunk
    padded = tree(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], extra, axis=0)]), batches)
    out = jax.lax.map(fn, padded, batch_size=chunk)
    return tree(lambda x: x[:n], out)


def _stack_batches(
    groups: Sequence[Sequence[TrainingTake]], windows, dtype, pad=None
) -> TakeBatch:
    t = round_up(max(tk.n_frames for g in groups for tk in g), 32)
    steps = round_up(max(len(tk.labels) for g in groups for tk in g), 4)
    # at least 3 takes per group (weight-0 copies): XLA:CPU (jax 0.10.2) segfaults running the
    # groups-vmapped adaptation when the inner takes axis has size 2
    k = max(3, max(len(g) for g in groups))
    if pad is not None:  # (frames, steps, takes) fixed by the caller: one compilation
        t, steps, k = max(t, pad[0]), max(steps, pad[1]), max(k, pad[2])
    batches = [
        make_batch(g, windows=windows, dtype=dtype, n_frames=t, n_steps=steps, n_takes=k)
        for g in groups
    ]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *batches)


def adapt(
    average_model: GaitModel,
    takes,
    *,
    config: AdaptationConfig | None = None,
    pad: tuple[int, int, int] | None = None,
) -> GaitModel:
    """Adapt the average model to one subject x style's takes (CSMAPLR + durations + MAP).

    A few EM rounds: posteriors under the current adapted model, transform re-fitted with
    optimistix on the auxiliary function, then MAP on top of the transformed model.

    **Arguments:**

    - `average_model`: one GaitModel (the average / canonical model).
    - `takes`: a sequence of :class:`TrainingTake` or of database ``Take`` objects
      (``.motion``, ``.steps``).
    - `config`: an :class:`AdaptationConfig` (default: its defaults; the longest state
      duration then comes from the takes).
    - `pad`: ``(frames, steps, takes)`` to pad to at least: calls with the same padding and
      config (e.g. a loop over subjects) share one compilation.

    **Returns:** the adapted GaitModel.

    ```python
    slow = jaxgait.adapt(average, [db.load(k) for k in db.takes(subject="s03", style="slow")])
    ```
    """
    takes = _to_training_takes(takes, average_model)
    validate_training_takes(takes, n_states=average_model.n_states, model=average_model)
    config = _config(average_model, [takes], config)
    batches = _stack_batches([takes], average_model.windows, average_model.mean.dtype, pad)
    model, transforms, _ = _adapt_groups(average_model, batches, config, 1)
    _report_unconverged(transforms.n_unconverged, ["the takes"], "adapt")
    return _with_group_offsets(model, average_model, [takes])[0]


def _config(average, groups, config) -> AdaptationConfig:
    """``config`` (default: ``AdaptationConfig()``) with its ``max_duration`` resolved."""
    if config is None:
        config = AdaptationConfig()
    if not isinstance(config, AdaptationConfig):
        raise ConfigurationError(
            f"config must be an AdaptationConfig, got {type(config).__name__}: e.g. "
            "config=jaxgait.AdaptationConfig(rounds=2, map_tau=None)")
    if config.max_duration is None:
        max_duration = max(
            max_duration_for([t for g in groups for t in g], average.n_states),
            round_up(2.5 * float(jnp.max(average.duration_mean)), 4),
        )
        config = dataclasses.replace(config, max_duration=int(max_duration))
    return config


def _to_training_takes(takes, model: GaitModel) -> list[TrainingTake]:
    """Database takes (``.motion``, ``.steps``) into the model's convention; TrainingTakes kept."""
    raw = [t for t in takes if not isinstance(t, TrainingTake)]
    converted = iter(convert_takes(raw, step_names=model.step_names, model=model)[0]
                     if raw else [])
    return [t if isinstance(t, TrainingTake) else next(converted) for t in takes]


def _group_offsets(average: GaitModel, groups) -> tuple[np.ndarray, np.ndarray]:
    """Each group's own bone lengths: the skeleton of its first take that carries one."""
    offs, es = [], []
    for g in groups:
        skel = next((t.skeleton for t in g if getattr(t, "skeleton", None) is not None), None)
        same = skel is not None and skel.names == average.joint_names and \
            skel.end_site_offsets.shape == tuple(average.end_site_offsets.shape)
        offs.append(skel.offsets if same else np.asarray(average.offsets))
        es.append(skel.end_site_offsets if same else np.asarray(average.end_site_offsets))
    return np.stack(offs), np.stack(es)


def adapt_all(
    average_model: GaitModel,
    database,
    *,
    by: Sequence[str] = ("subject", "style"),
    groups: dict | None = None,
    group_chunk: int = 8,
    config: AdaptationConfig | None = None,
    pad: tuple[int, int, int] | None = None,
    progress: bool = False,
    callback: Callable[[int, int], None] | None = None,
) -> tuple[GaitModel, list[tuple]]:
    """Adapt the average model to every group (default: subject x style) in one compiled call.

    Groups are padded to a common shape (takes, frames, steps) and mapped in chunks of
    ``group_chunk`` (vmapped inside a chunk): the adaptation is compiled once, whatever the
    number of groups.

    **Arguments:**

    - `average_model`: one GaitModel.
    - `database`: a GaitDatabase or its path (or ``None`` with ``groups`` given).
    - `by`: the take-key fields that define a group, e.g. ``("subject", "style")`` or
      ``("style",)``.
    - `groups`: instead of a database, ``{key: [TrainingTake, ...]}``.
    - `progress`: a progress bar of the groups adapted (the compiled program reports each
      group as it finishes).
    - `callback`: called as ``callback(done, total)`` after each group.
    - `config`, `pad`: see :func:`adapt` (one :class:`AdaptationConfig` for every group).

    **Returns:** ``(bank, keys)``: a GaitModel with a leading `models` axis and the list of
    group keys (tuples of the ``by`` fields) in bank order: ``bank[keys.index(("s03",
    "slow"))]``. :func:`adapt_all_details` returns the transforms and likelihoods too.

    ```python
    bank, keys = jaxgait.adapt_all(average, "gait.h5")
    ```
    """
    details = adapt_all_details(average_model, database, by=by, groups=groups,
                                group_chunk=group_chunk, config=config, pad=pad,
                                progress=progress, callback=callback)
    return details.bank, details.keys


@dataclass(frozen=True)
class AdaptationDetails:
    """What :func:`adapt_all_details` returns.

    - `bank`: the adapted models (a GaitModel with a leading `models` axis).
    - `keys`: the group keys in bank order.
    - `transforms`: the fitted :class:`GaitTransform` of every group (leading `models` axis).
    - `loglik_per_round`: `(models, rounds)` each group's log-likelihood after every round.
    """

    bank: GaitModel
    keys: list
    transforms: GaitTransform
    loglik_per_round: Array


def adapt_all_details(
    average_model: GaitModel,
    database,
    *,
    by: Sequence[str] = ("subject", "style"),
    groups: dict | None = None,
    group_chunk: int = 8,
    config: AdaptationConfig | None = None,
    pad: tuple[int, int, int] | None = None,
    progress: bool = False,
    callback: Callable[[int, int], None] | None = None,
) -> AdaptationDetails:
    """:func:`adapt_all`, also returning every group's transforms and per-round likelihoods.

    The arguments are :func:`adapt_all`'s.

    **Returns:** an :class:`AdaptationDetails`.

    ```python
    details = jaxgait.adapt_all_details(average, "gait.h5")
    details.loglik_per_round[:, -1]          # each group's final log-likelihood
    ```
    """
    if groups is None:
        groups = _group_database(database, by, average_model)
    keys = list(groups)
    glist = [_to_training_takes(groups[k], average_model) for k in keys]
    validate_training_takes([t for g in glist for t in g], n_states=average_model.n_states,
                            model=average_model)
    config = _config(average_model, glist, config)
    batches = _stack_batches(glist, average_model.windows, average_model.mean.dtype, pad)
    from .._progress import progress_bar

    total = len(keys)
    bar = progress_bar(total=total, desc="adapting", unit="group", disable=not progress)
    done = [0]

    def sink() -> None:  # once per group (chunks padded with copies report too: capped)
        if done[0] < total:
            done[0] += 1
            bar.update(1)
            if callback is not None:
                callback(done[0], total)

    _GROUP_SINKS.append(sink)
    try:
        bank, transforms, lls = _adapt_groups(
            average_model, batches, config, max(1, min(group_chunk, len(keys)))
        )
        jax.effects_barrier()  # every callback has run
    finally:
        _GROUP_SINKS.remove(sink)
        bar.close()
    bank = _with_group_offsets(bank, average_model, glist)
    bank = bank.replace(training=_settings(average_model, adaptation=config.__dict__,
                                           groups=len(keys)))
    _report_unconverged(transforms.n_unconverged, keys, "adapt_all")
    return AdaptationDetails(bank, keys, transforms, lls)


def _settings(model: GaitModel, **stage) -> str:
    """The model's training record (json) with one more stage's settings."""
    import json

    from .._version import __version__

    record = json.loads(model.training) if model.training else {}
    record["jaxgait"] = __version__
    record.update(stage)
    return json.dumps(record, default=str)


def _with_group_offsets(bank: GaitModel, average: GaitModel, groups) -> GaitModel:
    """Each adapted model gets its group's own limb lengths and stride scale."""
    offs, es = _group_offsets(average, groups)
    scale = np.array([stride_scale_of(g) if any(getattr(t, "rebuilt_path", 0) for t in g)
                      else float(average.stride_scale) for g in groups])
    return eqx.tree_at(lambda m: (m.offsets, m.end_site_offsets, m.stride_scale), bank,
                       (jnp.asarray(offs, bank.offsets.dtype),
                        jnp.asarray(es, bank.end_site_offsets.dtype),
                        jnp.asarray(scale, bank.stride_scale.dtype)))


def _group_database(database, by, model) -> dict:
    takes, _, _ = as_training_takes(database, style=None, model=model)
    groups: dict = {}
    for t in takes:
        k = tuple(getattr(t.key, f) for f in by)
        groups.setdefault(k, []).append(t)
    return groups


def select_model(bank: GaitModel, keys: Sequence[tuple], *key) -> GaitModel:
    """The model of group ``key`` (e.g. ``select_model(bank, keys, "s03", "slow")``)."""
    key = tuple(key)
    try:
        return bank[list(keys).index(key)]
    except ValueError:
        raise ConfigurationError(f"no model for {key}; the bank has {list(keys)[:6]}...") from None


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
    n0, n1, n2 = _duration_moments(stats)
    a = transform.duration_scale[:, None]
    c = transform.duration_bias[:, None]
    return n0, (n1 - c * n0) / a, (n2 - 2 * c * n1 + c * c * n0) / a**2


@eqx.filter_jit
def _sat_step(canonical, batches, config: AdaptationConfig, floor, group_chunk):
    bsz = block_size_of(canonical, config.blocking)

    def group(b):
        _, transform, _ = _adapt_group(
            canonical, b, AdaptationConfig(**{**config.__dict__, "map_tau": None})
        )
        model = apply_transform(canonical, transform)
        stats = gait_statistics(model, b, max_duration=config.max_duration, block_size=bsz)
        ts = _transformed_statistics(stats, transform)
        n0, n1, n2 = _sat_moment_durations(stats, transform)
        return ts, n0, n1, n2, transform.n_unconverged

    ts, n0, n1, n2, n_bad = _map_groups(group, batches, group_chunk)
    ts = jax.tree_util.tree_map(lambda x: x.sum(0), ts)
    n0, n1, n2 = n0.sum(0), n1.sum(0), n2.sum(0)
    occ = ts.occupancy[..., None]
    have = occ > 1.0
    mean = jnp.where(have, ts.first / jnp.maximum(occ, 1e-12), canonical.mean)
    var = jnp.where(
        have,
        jnp.maximum(ts.second / jnp.maximum(occ, 1e-12) - mean**2, floor),
        canonical.variance,
    )
    okd = n0 > 1.0
    dm = jnp.where(okd, n1 / jnp.maximum(n0, 1e-12), canonical.duration_mean)
    dv = jnp.where(
        okd,
        jnp.maximum(n2 / jnp.maximum(n0, 1e-12) - dm**2, config.min_duration_variance),
        canonical.duration_variance,
    )
    new = eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance),
        canonical,
        (mean, var, jnp.maximum(dm, 1.0), dv),
    )
    return new, ts.log_likelihood / jnp.maximum(ts.n_frames, 1), n_bad


def _report_unconverged(n_unconverged, keys, what: str) -> None:
    """Warn (ConvergenceWarning) naming the groups whose transform fits did not converge."""
    import warnings

    from ..errors import ConvergenceWarning

    counts = np.asarray(n_unconverged).reshape(-1)
    bad = [(k, int(c)) for k, c in zip(keys, counts) if c > 0]
    if bad:
        listed = ", ".join(f"{k}: {c}" for k, c in bad[:8]) + (" ..." if len(bad) > 8 else "")
        warnings.warn(
            f"{what}: optimistix stopped before its tolerance in {sum(c for _, c in bad)} "
            f"transform fits of {len(bad)} of {len(counts)} groups ({listed}); their last "
            "iterate is used. Raise solver_max_steps or loosen solver_tolerance "
            "(AdaptationConfig) if the adapted models look wrong.",
            ConvergenceWarning, stacklevel=3)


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
    glist = [_to_training_takes(groups[k], average_model) for k in keys]
    validate_training_takes([t for g in glist for t in g], n_states=average_model.n_states,
                            model=average_model)
    config = _config(average_model, glist, config)
    batches = _stack_batches(glist, average_model.windows, average_model.mean.dtype)
    if variance_floor is None:
        variance_floor = 1e-3 * jnp.min(average_model.variance, axis=(0, 1))
    model = average_model
    for it in range(iterations):
        model, ll, n_bad = _sat_step(model, batches, config, variance_floor,
                                     max(1, min(group_chunk, len(keys))))
        _report_unconverged(n_bad, keys, f"adaptive training, iteration {it}")
        if callback is not None:
            callback(it, float(ll))
    return model.replace(training=_settings(model, adaptive_training={
        "iterations": iterations, "groups": len(keys), **config.__dict__}))


# -------------------------------------------------------------------------------- pipeline
def train_gait_models(
    database,
    *,
    average_style: str = "normal",
    by: Sequence[str] = ("subject", "style"),
    sat_iterations: int = 1,
    em_iterations: int = 10,
    max_duration: int | None = None,
    progress: bool = True,
    group_chunk: int = 8,
    em_callback: Callable | None = None,
    joints: Sequence[str] | None = None,
    feet=None,
    mesh=None,
    adaptation: AdaptationConfig | None = None,
):
    """The paper's training pipeline in one call: average model, SAT, one adapted model per group.

    1. Average model from every subject's ``average_style`` takes (embedded EM).
    2. ``sat_iterations`` of adaptive training over the same takes grouped by subject (0: off).
    3. Adaptation (CSMAPLR + durations + MAP) to every group of ``by`` (default subject x
       style), compiled once and batched over groups.

    **Arguments:**

    - `database`: a GaitDatabase or its path.
    - `max_duration`: default 2.5 x the longest uniform-split state segment over ALL takes.
    - `em_callback`: called with each EM iteration's :class:`EMProgress`.
    - `mesh`: a one-dimensional :class:`jax.sharding.Mesh`: the average model's EM E-step
      splits its takes over the devices (:mod:`jaxgait._sharding`); adaptive training and
      adaptation run on one device (their groups are chunked, ``group_chunk``).
    - `adaptation`: the :class:`AdaptationConfig` of SAT and of the adaptation (default: its
      defaults; a ``max_duration`` of ``None`` becomes this function's).

    **Returns:** ``(average_model, bank, keys)``; ``bank[i]`` is the model of ``keys[i]``.

    ```python
    average, bank, keys = jaxgait.train_gait_models("gait.h5", em_iterations=3, sat_iterations=0)
    fast_s01 = jaxgait.select_model(bank, keys, "s01", "fast")
    ```
    """
    from .._progress import progress_bar as tqdm

    takes, skeleton, fps = as_training_takes(database, style=None, joints=joints, feet=feet)
    if max_duration is None:
        max_duration = max_duration_for(takes, 5)
    fields = ("subject", "style", "take")
    for f in by:
        if f not in fields:
            raise ConfigurationError(f"by fields must be among {fields}; got {f!r}")
    avg_takes = [t for t in takes if getattr(t.key, "style", None) == average_style]
    if not avg_takes:
        styles = sorted({str(getattr(t.key, "style", None)) for t in takes})
        raise TrainingDataError(
            f"no takes of style {average_style!r} for the average model; the database has "
            f"styles {styles} (pass average_style=)")
    adaptation = AdaptationConfig() if adaptation is None else adaptation
    if isinstance(adaptation, AdaptationConfig) and adaptation.max_duration is None:
        adaptation = dataclasses.replace(adaptation, max_duration=int(max_duration))
    bar = tqdm(total=3, desc="train_gait_models", disable=not progress)
    bar.set_postfix_str("average model (EM)")
    average, _ = fit_average_model(
        avg_takes, skeleton, fps=fps, max_duration=max_duration, max_iterations=em_iterations,
        progress=progress, callback=em_callback, feet=feet, mesh=mesh,
    )
    bar.update(1)
    if sat_iterations:
        bar.set_postfix_str("adaptive training")
        sat_groups: dict = {}
        for t in avg_takes:
            sat_groups.setdefault(t.key.subject, []).append(t)
        average = adaptive_training(
            average, sat_groups, iterations=sat_iterations, group_chunk=group_chunk,
            config=adaptation,
        )
    bar.update(1)
    bar.set_postfix_str("adapting every group")
    groups: dict = {}
    for t in takes:
        groups.setdefault(tuple(getattr(t.key, f) for f in by), []).append(t)
    bank, keys = adapt_all(
        average, None, groups=groups, group_chunk=group_chunk, config=adaptation,
        # no inner bar: the outer one says "adapting every group"
    )
    jax.block_until_ready(bank)
    bar.update(1)
    bar.close()
    return average, bank, keys
