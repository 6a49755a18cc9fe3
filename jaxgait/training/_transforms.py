"""Adaptation transforms and their fits: CMLLR / CSMAPLR feature transforms, duration
transforms, MLLR of the means, MAP (the maths; batching over groups is in :mod:`._adaptation`).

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

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .. import _linalg
from .._types import Array, Blocking, Float, Int, Regression
from ..errors import ConfigurationError
from ..model._model import GaitModel
from ._em import MIN_DURATION_VARIANCE
from ._solvers import polish_and_judge
from ._statistics import GaitStatistics

__all__ = [
    "GaitTransform",
    "identity_transform",
    "apply_transform",
    "fit_cmllr",
    "fit_duration_transform",
    "fit_mllr_mean",
    "map_update",
]


BLOCKINGS = ("joint", "window", "full")

# The defaults of the fits below, shared with AdaptationConfig (one source: a direct call of a
# fit and an adaptation with the default config use the same priors).
PRIOR_WEIGHT = 100.0
"""CSMAPLR prior weight of the feature transforms (frames)."""
DURATION_PRIOR_WEIGHT = 1.0
"""Prior weight of the duration transforms (in step occurrences)."""
MIN_CLASS_OCCUPANCY = 50.0
"""Frames a step-model class needs for its own feature transform."""
MAP_TAU = 10.0
"""MAP prior weight of means and variances (frames)."""
MAP_DURATION_TAU = 2.0
"""MAP prior weight of the duration pdfs (step occurrences)."""
MIN_DURATION_MEAN = 1.0
"""Frames: adapted, MAP and SAT state-duration means stop at one frame (a state lasts at
least one)."""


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
    b = transform.bias.shape[-1]
    a_inv = _linalg.inv(transform.A)  # (M, nb, B, B)
    mu = model.mean.reshape(m, n, -1, b)
    var = model.variance.reshape(m, n, -1, b)
    mean = jnp.einsum("mbij,mnbj->mnbi", a_inv, mu - transform.bias[:, None])
    variance = jnp.einsum("mbij,mnbj->mnbi", a_inv**2, var)
    s = transform.duration_scale[:, None]
    dmean = jnp.maximum(s * model.duration_mean + transform.duration_bias[:, None],
                        MIN_DURATION_MEAN)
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
    sol, ok = polish_and_judge(_cmllr_objective, sol, args)
    return sol.value, ok


def cmllr_statistics(model: GaitModel, stats: GaitStatistics):
    """Per step model (G, k, beta) of the CMLLR auxiliary function, and the global ones."""
    m, n = model.n_step_models, model.n_states
    bsz = model.n_features // stats.blocks.shape[2]  # blocks: (M, N, n_blocks, B+1, B+1)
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
    prior_weight: float = PRIOR_WEIGHT,
    min_class_occupancy: float = MIN_CLASS_OCCUPANCY,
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
        own = beta > min_class_occupancy  # (M,): the classes with their own transform
        w = jnp.where(own[:, None, None, None], w_child, w_root[None])
        n_bad = n_bad + jnp.sum(~ok_child & own[:, None]).astype(jnp.int32)
    return w[..., :-1], w[..., -1], n_bad


# ------------------------------------------------------------------------------ durations
def duration_moments(stats: GaitStatistics):
    d = jnp.arange(1, stats.duration.shape[-1] + 1, dtype=stats.duration.dtype)
    return stats.duration.sum(-1), stats.duration @ d, stats.duration @ (d * d)


def _duration_objective(p, args):
    """-Q / scale of the duration transform of one class: p = (log alpha, delta)."""
    n0, n1, n2, mean, var, tau, p_prior, scale = args
    log_alpha, delta = p
    alpha = jnp.exp(log_alpha)
    mu = alpha * mean + delta
    v = alpha**2 * var
    q = -0.5 * n0 * jnp.log(v) - (n2 - 2 * n1 * mu + n0 * mu**2) / (2 * v)
    prior = tau * jnp.sum((p - p_prior) ** 2)
    return -(jnp.sum(q) - 0.5 * prior) / scale


def fit_duration_transform(
    model: GaitModel,
    stats: GaitStatistics,
    *,
    regression: Regression = "step",
    prior_weight: float = DURATION_PRIOR_WEIGHT,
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
    n0, n1, n2 = duration_moments(stats)  # (M, N)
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
        sol, ok = polish_and_judge(_duration_objective, sol, args)
        return sol.value, ok

    dm, dv = model.duration_mean, model.duration_variance
    root, ok_root = solve(n0.ravel(), n1.ravel(), n2.ravel(), dm.ravel(), dv.ravel(), zero)
    n_bad = (~ok_root).astype(jnp.int32)
    if regression == "global":
        p = jnp.broadcast_to(root, (n0.shape[0], 2))
    else:
        child, ok_child = jax.vmap(lambda a, b, c, d, e: solve(a, b, c, d, e, root))(
            n0, n1, n2, dm, dv)
        # per step model occupancy in "occurrences" of the step: duration counts per state
        own = n0.mean(-1) > min_class_occupancy  # (M,)
        p = jnp.where(own[:, None], child, root[None])
        n_bad = n_bad + jnp.sum(~ok_child & own).astype(jnp.int32)
    log_alpha, delta = p.T
    return jnp.exp(log_alpha), delta, n_bad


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
    occ = stats.occupancy.ravel()
    safe = jnp.maximum(occ, 1e-12)
    obar = (stats.first.reshape(m * n, model.n_features) / safe[:, None]).reshape(
        m * n, -1, block_size)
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
    tau: float = MAP_TAU,
    duration_tau: float = MAP_DURATION_TAU,
    min_duration_variance: float = MIN_DURATION_VARIANCE,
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
    n0, n1, n2 = duration_moments(stats)
    dm, dv = model.duration_mean, model.duration_variance
    dmean = (duration_tau * dm + n1) / (duration_tau + n0)
    dsec = (duration_tau * (dv + dm**2) + n2) / (duration_tau + n0)
    dvar = jnp.maximum(dsec - dmean**2, min_duration_variance)
    return eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance),
        model,
        (mean, variance, jnp.maximum(dmean, MIN_DURATION_MEAN), dvar),
    )
