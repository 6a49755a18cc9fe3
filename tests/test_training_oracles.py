"""Independent oracles for the training maths, in float64 on small problems.

- CMLLR / CSMAPLR: the sufficient statistics (G, k, beta) by plain loops from posteriors
  (Gales 1998, HTS), and the recovery of a KNOWN transform from data generated through it.
- MAP: means, variances and duration pdfs against the closed forms at finite tau.
- EM: the M-step against its closed form, the duration M-step against a brute-force grid, and
  the recovery of a known HSMM (means, variances, duration pdfs) within 3-sigma bounds that
  halve when the data quadruple.
- SAT: the canonical model moves towards the known model behind transformed subjects.

Each oracle is written from the formulas, not from the library's code; the tests of the
CMLLR recovery also show that a wrong Jacobian weight (beta x 0.8) misses their tolerance.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _gait_fakes import discrete_gaussian as _discrete_gaussian
from _gait_fakes import sample_alternating_take

import jaxgait

# the training internals these oracles check; `_ad` is the module whose cmllr_statistics the
# recovery test swaps for a wrong one (a monkeypatch needs the module fit_cmllr reads)
from jaxgait import AdaptationConfig, fit_average_model
from jaxgait.internal import (
    GaitStatistics,
    TrainingTake,
    cmllr_statistics,
    fit_cmllr,
    gait_statistics,
    initial_model,
    make_batch,
    map_update,
    max_duration_for,
    maximise,
    maximise_reporting,
)
from jaxgait.internal import _transforms_module as _ad  # noqa: E402
from jaxgait.internal import update_durations as _update_durations

STATIC = ((1.0,),)  # one window: the observations are the static features themselves


def _skeleton(joints: int, rng) -> jaxgait.Skeleton:
    names = tuple(f"j{i}" for i in range(joints))
    return jaxgait.Skeleton(names, (-1,) + tuple(range(joints - 1)), rng.normal(size=(joints, 3)))


def _model(dm, dv, mean, var, skel, step_names, windows=STATIC) -> jaxgait.GaitModel:
    return jaxgait.GaitModel(np.asarray(dm, np.float64), np.asarray(dv, np.float64),
                             np.asarray(mean, np.float64), np.asarray(var, np.float64), skel,
                             fps=30.0, step_names=step_names, windows=windows)


# --------------------------------------------------------------- CMLLR statistics by loops
def _reference_cmllr_statistics(gamma, obs, mean, var, block):
    """G, k, beta by plain loops (Gales 1998 / HTS), from frame posteriors.

    gamma: (T, M, N) frame posteriors; obs: (T, F); mean, var: (M, N, F).
    For row i of block b, with xi_t = [o_t,block; 1]:
    G_i = sum_s (sum_t gamma_t(s) xi_t xi_t^T) / sigma_si^2,
    k_i = sum_s mu_si / sigma_si^2 sum_t gamma_t(s) xi_t,  beta = sum_t sum_s gamma_t(s).
    """
    n_t, n_m, n_n = gamma.shape
    n_b = obs.shape[1] // block
    g = np.zeros((n_m, n_b, block, block + 1, block + 1))
    k = np.zeros((n_m, n_b, block, block + 1))
    beta = np.zeros(n_m)
    for m in range(n_m):
        for s in range(n_n):
            for t in range(n_t):
                beta[m] += gamma[t, m, s]
                for b in range(n_b):
                    xi = np.append(obs[t, b * block:(b + 1) * block], 1.0)
                    for i in range(block):
                        f = b * block + i
                        g[m, b, i] += gamma[t, m, s] * np.outer(xi, xi) / var[m, s, f]
                        k[m, b, i] += mean[m, s, f] / var[m, s, f] * gamma[t, m, s] * xi
    return g, k, beta


def _statistics_from_posteriors(gamma, obs, durations, block):
    """GaitStatistics (the documented sums) from frame posteriors, by numpy einsum."""
    n_b = obs.shape[1] // block
    xi = np.concatenate([obs.reshape(len(obs), n_b, block), np.ones((len(obs), n_b, 1))], -1)
    return GaitStatistics(
        occupancy=jnp.asarray(gamma.sum(0)),
        first=jnp.asarray(np.einsum("tmn,tf->mnf", gamma, obs)),
        second=jnp.asarray(np.einsum("tmn,tf->mnf", gamma, obs**2)),
        blocks=jnp.asarray(np.einsum("tmn,tbi,tbj->mnbij", gamma, xi, xi)),
        duration=jnp.asarray(durations),
        log_likelihood=jnp.asarray(0.0), n_frames=jnp.asarray(float(len(obs))),
        n_failed=jnp.asarray(0.0),
    )


@pytest.mark.parametrize("block", [3, 6])
def test_cmllr_statistics_match_plain_loops(block):
    rng = np.random.default_rng(0)
    n_t, n_m, n_n, joints = 23, 2, 3, 2
    f = 3 * joints
    logits = rng.normal(size=(n_t, n_m * n_n))
    gamma = (np.exp(logits) / np.exp(logits).sum(1, keepdims=True)).reshape(n_t, n_m, n_n)
    obs = rng.normal(size=(n_t, f))
    mean = rng.normal(size=(n_m, n_n, f))
    var = rng.uniform(0.3, 2.0, size=(n_m, n_n, f))
    model = _model(rng.uniform(2, 4, (n_m, n_n)), np.ones((n_m, n_n)), mean, var,
                   _skeleton(joints, rng), ("a", "b"))
    stats = _statistics_from_posteriors(gamma, obs, np.zeros((n_m, n_n, 8)), block)
    g, k, beta = cmllr_statistics(model, stats)
    g_ref, k_ref, beta_ref = _reference_cmllr_statistics(gamma, obs, mean, var, block)
    np.testing.assert_allclose(np.asarray(g), g_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(k), k_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(beta), beta_ref, rtol=1e-12)


# ------------------------------------------------------------- CMLLR recovery of a known W
def _transformed_statistics(rng, *, spread, sd, frames_per_state, a_true, b_true):
    """One step model x 4 states, one joint (one 3-block); hard alignment: x ~ N(mu_s, sd^2)
    and o = A^-1 (x - b), so that the CMLLR transform A o + b maps the data onto the model."""
    n_n, f = 4, 3
    mean = spread * rng.normal(size=(1, n_n, f))
    var = np.broadcast_to((sd * np.array([1.0, 0.6, 0.35])) ** 2, (1, n_n, f)).copy()
    model = _model(np.full((1, n_n), 3.0), np.ones((1, n_n)), mean, var, _skeleton(1, rng),
                   ("a",))
    x = mean[0].repeat(frames_per_state, 0) + np.sqrt(var[0, 0]) * rng.normal(
        size=(n_n * frames_per_state, f))
    obs = np.linalg.solve(a_true, (x - b_true).T).T
    gamma = np.zeros((len(obs), 1, n_n))
    gamma[np.arange(len(obs)), 0, np.arange(len(obs)) // frames_per_state] = 1.0
    return model, _statistics_from_posteriors(gamma, obs, np.zeros((1, n_n, 8)), 3)


def _cmllr_error(model, stats, a_true, b_true):
    a, bias, n_bad = fit_cmllr(model, stats, regression="global", prior_weight=0.0,
                               rtol=1e-10, atol=1e-10, max_steps=2000)
    assert int(n_bad) == 0
    w = np.concatenate([np.asarray(a[0, 0]), np.asarray(bias[0, 0])[:, None]], 1)
    w_true = np.concatenate([a_true, b_true[:, None]], 1)
    return float(np.abs(w - w_true).max())


# (spread of the state means, noise sd of the first dimension, tolerance on max |W - W_true|).
# The means must break the symmetry: with no spread the auxiliary function only sees
# diag(A Cov(o) A^T), so A is determined only up to a rotation in whitened space. In the
# low-signal case (spread ~ noise) the Jacobian term beta log|det A| carries much of the scale
# of A; in the high-signal case the means pin A down and beta matters less.
# Measured (seed 1, 2000 frames per state, 4 states): correct code 0.0137 / 0.0045,
# beta x 0.8 0.090 / 0.0175: tolerances 2.5x / 2x the correct error, and 2.6x / 1.9x below
# the wrong one.
RECOVERY_CASES = {"low_signal": (0.5, 0.3, 0.035), "high_signal": (3.0, 0.3, 0.009)}


@pytest.mark.parametrize("case", list(RECOVERY_CASES))
def test_cmllr_recovers_known_transform(case, monkeypatch):
    spread, sd, tol = RECOVERY_CASES[case]
    rng = np.random.default_rng(1)
    a_true = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    b_true = 0.5 * rng.normal(size=3)
    model, stats = _transformed_statistics(rng, spread=spread, sd=sd, frames_per_state=2000,
                                           a_true=a_true, b_true=b_true)
    err = _cmllr_error(model, stats, a_true, b_true)
    assert err < tol, (case, err)
    # the tolerance is one that a Jacobian weight beta x 0.8 cannot meet
    real = _ad.cmllr_statistics

    def wrong_beta(*args):
        g, k, beta = real(*args)
        return g, k, 0.8 * beta

    monkeypatch.setattr(_ad, "cmllr_statistics", wrong_beta)
    err_wrong = _cmllr_error(model, stats, a_true, b_true)
    assert err_wrong > tol, (case, err, err_wrong)


# -------------------------------------------------------- CSMAPLR: classes under a prior
def _two_class_statistics(rng, *, transforms, frames=(2000, 2000)):
    """Two step models ("a", "b") x 4 states, one joint: class c's data are x ~ N(mu, var)
    mapped by the inverse of its own transform (o = A_c^-1 (x - b_c)), hard-aligned."""
    n_n, f = 4, 3
    mean = 3.0 * rng.normal(size=(2, n_n, f))
    var = np.broadcast_to((0.3 * np.array([1.0, 0.6, 0.35])) ** 2, (2, n_n, f)).copy()
    model = _model(np.full((2, n_n), 3.0), np.ones((2, n_n)), mean, var, _skeleton(1, rng),
                   ("a", "b"))
    obs, rows = [], []
    for c, ((a_c, b_c), n_f) in enumerate(zip(transforms, frames, strict=True)):
        x = mean[c].repeat(n_f, 0) + np.sqrt(var[c, 0]) * rng.normal(size=(n_n * n_f, f))
        obs.append(np.linalg.solve(a_c, (x - b_c).T).T)
        rows += [(c, s) for s in range(n_n) for _ in range(n_f)]
    obs = np.concatenate(obs)
    gamma = np.zeros((len(obs), 2, n_n))
    for t, (c, s) in enumerate(rows):
        gamma[t, c, s] = 1.0
    return model, _statistics_from_posteriors(gamma, obs, np.zeros((2, n_n, 8)), 3)


def _penalised_auxiliary(w, g, k, beta, tau, w_prior):
    """-(beta log|det A| - w G w / 2 + w . k - tau |W - W_prior|^2 / 2) of one 3-block, numpy
    (the CSMAPLR objective, Yamagishi et al. 2009, with HTS's prior covariance tau^-1 I)."""
    w = w.reshape(3, 4)
    sign, logdet = np.linalg.slogdet(w[:, :3])
    if sign <= 0:
        return np.inf
    quad = np.einsum("ri,rij,rj->", w, g, w)
    return -(beta * logdet - 0.5 * quad + np.sum(w * k) - 0.5 * tau * np.sum((w - w_prior) ** 2))


def test_csmaplr_classes_recover_their_transforms_and_maximise_the_penalised_function():
    """regression="step": each step model (class) gets its own transform, shrunk towards the
    root's. Oracles: with a weak prior each class recovers the transform its data were made
    with (two different ones); every fitted block maximises its penalised auxiliary function
    (scipy BFGS on a numpy copy, started at the library's answer, finds no better point), the
    root towards the identity and each class towards the root; a huge prior gives every class
    the root's transform; a class with too little data uses the root's."""
    import equinox as eqx
    from scipy.optimize import minimize

    fit = eqx.filter_jit(fit_cmllr)  # one compilation per option set, not op by op

    rng = np.random.default_rng(3)
    truth = [(np.eye(3) + 0.25 * rng.normal(size=(3, 3)), 0.4 * rng.normal(size=3))
             for _ in range(2)]
    model, stats = _two_class_statistics(rng, transforms=truth)
    g, k, beta = (np.asarray(x) for x in _ad.cmllr_statistics(model, stats))
    eye = np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    kw = dict(regression="step", min_class_occupancy=jnp.asarray(50.0), rtol=1e-10, atol=1e-10,
              max_steps=2000)
    for tau in (1.0, 300.0):
        a, bias, n_bad = fit(model, stats, prior_weight=jnp.asarray(tau), **kw)
        assert int(n_bad) == 0
        w = np.concatenate([np.asarray(a[:, 0]), np.asarray(bias[:, 0])[..., None]], -1)
        # the root: the summed statistics, shrunk towards the identity
        root = minimize(_penalised_auxiliary, eye.ravel(),
                        args=(g.sum(0)[0], k.sum(0)[0], beta.sum(), tau, eye),
                        method="BFGS", options={"gtol": 1e-9, "maxiter": 5000})
        w_root = root.x.reshape(3, 4)
        for c in range(2):
            f_lib = _penalised_auxiliary(w[c], g[c, 0], k[c, 0], beta[c], tau, w_root)
            best = minimize(_penalised_auxiliary, w[c].ravel(),
                            args=(g[c, 0], k[c, 0], beta[c], tau, w_root), method="BFGS",
                            options={"gtol": 1e-9, "maxiter": 5000})
            assert best.fun >= f_lib - 1e-6 * abs(f_lib), (tau, c, f_lib, best.fun)
            np.testing.assert_allclose(w[c], best.x.reshape(3, 4), atol=2e-4)
        if tau == 1.0:  # 8000 frames a class: the prior barely moves them from their own
            for c, (a_c, b_c) in enumerate(truth):
                err = np.abs(w[c] - np.concatenate([a_c, b_c[:, None]], 1)).max()
                assert err < 0.02, (c, err)
            assert np.abs(w[0] - w[1]).max() > 0.2  # the two classes really differ
    # a prior far above the data's weight (G ~ 1e6 here) ties every class to the root and the
    # root to the identity; a class under min_class_occupancy uses the root's transform
    a, bias, _ = fit(model, stats, prior_weight=jnp.asarray(1e11), **kw)
    np.testing.assert_allclose(np.asarray(a[0]), np.asarray(a[1]), atol=1e-3)
    np.testing.assert_allclose(np.asarray(a[0, 0]), np.eye(3), atol=1e-3)
    a_g, b_g, _ = fit(model, stats, prior_weight=jnp.asarray(1.0),
                      **{**kw, "regression": "global"})
    a_s, b_s, _ = fit(model, stats, prior_weight=jnp.asarray(1.0),
                      **{**kw, "min_class_occupancy": jnp.asarray(float(beta.max()) + 1.0)})
    np.testing.assert_allclose(np.asarray(a_s), np.asarray(a_g), atol=1e-9)
    np.testing.assert_allclose(np.asarray(b_s), np.asarray(b_g), atol=1e-9)


@pytest.mark.parametrize("case", ["data", "little_data", "no_data"])
def test_cmllr_row_sweeps_reach_the_penalised_maximiser(case):
    """The closed-form row-by-row sweeps (HTS's update, which seeds BFGS) on their own: with a
    prior (tau > 0, towards a W_prior that is not the identity) they converge to the maximiser
    of the penalised auxiliary function (scipy BFGS on the numpy copy). "little_data" has a
    Jacobian weight beta of 0.5 frames (below 1, above 0); "no_data" (beta = 0, and G = k = 0)
    leaves the prior's maximiser, W_prior itself."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(5)
    a_true = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    b_true = 0.5 * rng.normal(size=3)
    model, stats = _transformed_statistics(rng, spread=0.5, sd=0.3, frames_per_state=50,
                                           a_true=a_true, b_true=b_true)
    g, k, beta = (np.asarray(x) for x in cmllr_statistics(model, stats))
    g, k, beta = g[0, 0], k[0, 0], float(beta[0])
    scale = {"data": 1.0, "little_data": 0.5 / beta, "no_data": 0.0}[case]
    g, k, beta = g * scale, k * scale, beta * scale
    tau = 2.0
    w_prior = np.concatenate([np.eye(3) + 0.1 * rng.normal(size=(3, 3)),
                              0.2 * rng.normal(size=(3, 1))], 1)
    w = np.asarray(_ad.cmllr_row_sweeps(g, k, beta, tau, w_prior, w_prior, 400))
    if case == "no_data":
        np.testing.assert_allclose(w, w_prior, atol=1e-12)
        return
    best = minimize(_penalised_auxiliary, w_prior.ravel(), args=(g, k, beta, tau, w_prior),
                    method="BFGS", options={"gtol": 1e-10, "maxiter": 5000})
    # scipy stops on precision loss ~2e-6 from the sweeps' point, at a slightly lower value
    np.testing.assert_allclose(w, best.x.reshape(3, 4), atol=1e-5)
    f_lib = _penalised_auxiliary(w, g, k, beta, tau, w_prior)
    assert f_lib <= best.fun + 1e-12 * abs(best.fun), (f_lib, best.fun)
    assert np.linalg.det(w[:, :3]) > 0  # the identity's side of det A = 0


def test_the_fits_default_to_the_adaptation_config():
    """A direct call of fit_cmllr / fit_duration_transform / map_update with its defaults fits
    what adapt does with the default AdaptationConfig (fit_cmllr's default prior weight was
    1 frame against the config's 100)."""
    from jaxgait.internal import fit_duration_transform

    rng = np.random.default_rng(3)
    truth = [(np.eye(3) + 0.25 * rng.normal(size=(3, 3)), 0.4 * rng.normal(size=3))
             for _ in range(2)]
    model, stats = _two_class_statistics(rng, transforms=truth, frames=(30, 8))
    cfg = AdaptationConfig()
    a, bias, _ = fit_cmllr(model, stats)
    a_c, bias_c, _ = fit_cmllr(model, stats, prior_weight=cfg.prior_weight,
                               min_class_occupancy=cfg.min_class_occupancy)
    np.testing.assert_allclose(np.asarray(a), np.asarray(a_c), atol=1e-12)
    np.testing.assert_allclose(np.asarray(bias), np.asarray(bias_c), atol=1e-12)
    a_1, _, _ = fit_cmllr(model, stats, prior_weight=1.0,
                          min_class_occupancy=cfg.min_class_occupancy)
    assert np.abs(np.asarray(a_1) - np.asarray(a)).max() > 1e-3  # the prior matters here
    s, d, _ = fit_duration_transform(model, stats)
    s_c, d_c, _ = fit_duration_transform(model, stats, prior_weight=cfg.duration_prior_weight)
    np.testing.assert_allclose(np.asarray([s, d]), np.asarray([s_c, d_c]), atol=1e-12)
    out = map_update(model, stats)
    out_c = map_update(model, stats, tau=cfg.map_tau, duration_tau=cfg.map_duration_tau)
    for x, y in zip(jax.tree.leaves(out), jax.tree.leaves(out_c), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-12)


def test_the_fits_count_the_fits_that_stopped_early():
    """``n_unconverged`` counts the block and class fits that did not reach their tolerance.
    NaN statistics in block 1 of step model "b": the root's fit of that block fails (it
    keeps a finite iterate, so class "a", shrunk towards it, still converges) and so does
    class "b"'s own fit of it, counted only while "b" has enough data for its own transform.
    Durations: an infinite count in one bin of "b" (its occupancy stays above any
    threshold) makes the root's and "b"'s duration fits fail."""
    import equinox as eqx

    from jaxgait.internal import fit_duration_transform

    rng = np.random.default_rng(4)
    n_m, n_n, f, n_t = 2, 3, 6, 240  # two joints: two 3-blocks
    mean = rng.normal(size=(n_m, n_n, f))
    var = rng.uniform(0.3, 1.0, size=(n_m, n_n, f))
    model = _model(np.full((n_m, n_n), 3.0), np.ones((n_m, n_n)), mean, var,
                   _skeleton(2, rng), ("a", "b"))
    gamma = np.zeros((n_t, n_m, n_n))
    gamma[np.arange(n_t), np.arange(n_t) % n_m, (np.arange(n_t) // n_m) % n_n] = 1.0
    obs = np.einsum("tmn,mnf->tf", gamma, mean) + 0.3 * rng.normal(size=(n_t, f))
    chi = np.stack([[8 * _discrete_gaussian(3.0 + s, 1.5, 12) for s in range(n_n)]
                    for _ in range(n_m)])
    good = _statistics_from_posteriors(gamma, obs, chi, 3)
    bad = eqx.tree_at(lambda s: (s.blocks, s.duration), good,
                      (good.blocks.at[1, :, 1].set(jnp.nan),
                       good.duration.at[1, 0, 2].set(jnp.inf)))
    fit = eqx.filter_jit(fit_cmllr)

    def n_bad(stats, regression, threshold=50.0):
        return int(fit(model, stats, regression=regression, prior_weight=jnp.asarray(1.0),
                       min_class_occupancy=jnp.asarray(threshold))[2])

    assert n_bad(good, "step") == 0
    assert n_bad(bad, "step") == 2  # the root's block 1 and class "b"'s
    assert n_bad(bad, "step", threshold=200.0) == 1  # "b" (120 frames) takes the root's
    assert n_bad(bad, "global") == 1
    assert int(fit_duration_transform(model, good, regression="step")[2]) == 0
    assert int(fit_duration_transform(model, bad, regression="step")[2]) == 2
    assert int(fit_duration_transform(model, bad, regression="global")[2]) == 1


# ---------------------------------------------------------------------------------- MAP
def _map_problem(rng):
    n_m, n_n, f, max_d = 2, 3, 3, 12
    mean0 = rng.normal(size=(n_m, n_n, f))
    var0 = rng.uniform(0.2, 1.0, size=(n_m, n_n, f))
    dm0 = rng.uniform(3, 6, size=(n_m, n_n))
    dv0 = rng.uniform(1.5, 3.0, size=(n_m, n_n))
    model = _model(dm0, dv0, mean0, var0, _skeleton(1, rng), ("a", "b"))
    n_t = 40
    logits = 2 * rng.normal(size=(n_t, n_m * n_n))
    gamma = (np.exp(logits) / np.exp(logits).sum(1, keepdims=True)).reshape(n_t, n_m, n_n)
    obs = 1.5 * rng.normal(size=(n_t, f)) + 0.5
    chi = rng.uniform(0, 1, size=(n_m, n_n, max_d)) * (rng.uniform(size=(n_m, n_n, 1)) * 4)
    return model, gamma, obs, chi


@pytest.mark.parametrize("tau", [0.5, 5.0, 50.0])
def test_map_update_matches_closed_forms(tau):
    rng = np.random.default_rng(2)
    model, gamma, obs, chi = _map_problem(rng)
    chi[0, 0] = 0.0
    chi[0, 0, :2] = (30.0, 3.0)  # a short state: its MAP mean lies below 2 frames
    chi[1, 1] = 0.0  # no data, and a prior mean under one frame: the MAP mean stops at 1
    model = model.replace(duration_mean=model.duration_mean.at[0, 0].set(1.2).at[1, 1].set(0.5))
    stats = _statistics_from_posteriors(gamma, obs, chi, 3)
    dtau, floor_ratio, min_dv = 0.3 * tau, 0.01, 1.0
    out = map_update(model, stats, tau=tau, duration_tau=dtau, variances=True,
                     variance_floor_ratio=floor_ratio, min_duration_variance=min_dv)
    mu0, v0 = np.asarray(model.mean), np.asarray(model.variance)
    dm0, dv0 = np.asarray(model.duration_mean), np.asarray(model.duration_variance)
    n_m, n_n, f = mu0.shape
    mu = np.zeros_like(mu0)
    var = np.zeros_like(v0)
    raw_var = np.zeros_like(v0)
    dm = np.zeros_like(dm0)
    dv = np.zeros_like(dv0)
    for m in range(n_m):
        for s in range(n_n):
            occ = sum(gamma[t, m, s] for t in range(len(obs)))
            for i in range(f):
                s1 = sum(gamma[t, m, s] * obs[t, i] for t in range(len(obs)))
                s2 = sum(gamma[t, m, s] * obs[t, i] ** 2 for t in range(len(obs)))
                mu[m, s, i] = (tau * mu0[m, s, i] + s1) / (tau + occ)
                second = (tau * (v0[m, s, i] + mu0[m, s, i] ** 2) + s2) / (tau + occ)
                raw = raw_var[m, s, i] = second - mu[m, s, i] ** 2
                var[m, s, i] = max(raw, floor_ratio * v0[m, s, i])
            n0 = sum(chi[m, s, d - 1] for d in range(1, chi.shape[-1] + 1))
            n1 = sum(chi[m, s, d - 1] * d for d in range(1, chi.shape[-1] + 1))
            n2 = sum(chi[m, s, d - 1] * d * d for d in range(1, chi.shape[-1] + 1))
            dmean = (dtau * dm0[m, s] + n1) / (dtau + n0)
            dvar = (dtau * (dv0[m, s] + dm0[m, s] ** 2) + n2) / (dtau + n0) - dmean**2
            dm[m, s] = max(dmean, 1.0)
            dv[m, s] = max(dvar, min_dv)
    # the floors are not what the comparison checks: most values are above them
    assert np.mean(var > floor_ratio * v0 * 1.0001) > 0.9
    assert np.mean(dv > min_dv * 1.0001) > 0.5
    assert 1.0 < dm[0, 0] < 2.0 and dm[1, 1] == 1.0
    np.testing.assert_allclose(np.asarray(out.mean), mu, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(out.variance), var, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(out.duration_mean), dm, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(out.duration_variance), dv, rtol=1e-10)
    # the MAP duration pdf is the discretised Gaussian of those moments
    from jaxgait import duration_log_pmf

    logp = np.asarray(duration_log_pmf(out.duration_mean, out.duration_variance, 12))
    np.testing.assert_allclose(np.exp(logp[1, 2]), _discrete_gaussian(dm[1, 2], dv[1, 2], 12),
                               rtol=1e-10)
    # the signature's defaults: duration_tau 2 (step occurrences), variance floor ratio 0.01,
    # min_duration_variance 1
    dflt = map_update(model, stats, tau=tau)
    same = map_update(model, stats, tau=tau, duration_tau=2.0, variance_floor_ratio=0.01,
                      min_duration_variance=1.0)
    for x, y in zip((dflt.duration_mean, dflt.duration_variance, dflt.variance),
                    (same.duration_mean, same.duration_variance, same.variance)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.allclose(np.asarray(dflt.duration_mean), np.asarray(out.duration_mean))
    # a floor that binds for about half of the variances: the median ratio to the prior's
    ratio = float(np.median(raw_var / v0))
    high = map_update(model, stats, tau=tau, duration_tau=dtau, variances=True,
                      variance_floor_ratio=ratio, min_duration_variance=min_dv)
    assert 0.3 < np.mean(raw_var < ratio * v0) < 0.7
    np.testing.assert_allclose(np.asarray(high.variance), np.maximum(raw_var, ratio * v0),
                               rtol=1e-10, atol=1e-12)
    # means-only MAP keeps the prior variances exactly
    keep = map_update(model, stats, tau=tau, duration_tau=dtau, variances=False)
    np.testing.assert_array_equal(np.asarray(keep.variance), v0)
    np.testing.assert_allclose(np.asarray(keep.mean), mu, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ EM M-step
def test_maximise_matches_closed_form():
    rng = np.random.default_rng(3)
    model, gamma, obs, chi = _map_problem(rng)
    gamma[:, 1, 2] *= 1e-3  # a state below min_occupancy keeps its parameters
    # duration counts exactly proportional to pmfs of the family: the duration M-step's
    # maximiser is that pmf (Gibbs' inequality), variances from 1.2 (near the floor of 1)
    m_true = rng.uniform(2, 7, size=chi.shape[:2])
    v_true = rng.uniform(1.2, 3.0, size=chi.shape[:2])
    chi = np.stack([[20 * _discrete_gaussian(m, v, chi.shape[-1]) for m, v in zip(mr, vr)]
                    for mr, vr in zip(m_true, v_true)])
    stats = _statistics_from_posteriors(gamma, obs, chi, 3)
    floor = np.full(3, 0.05)
    new = maximise(model, stats, jnp.asarray(floor), min_occupancy=1.0)
    occ = gamma.sum(0)[..., None]
    mu = np.einsum("tmn,tf->mnf", gamma, obs) / occ
    var = np.maximum(np.einsum("tmn,tf->mnf", gamma, obs**2) / occ - mu**2, floor)
    have = occ > 1.0
    assert not have[1, 2, 0] and have.sum() == have.size - 1
    np.testing.assert_allclose(np.asarray(new.mean), np.where(have, mu, model.mean), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(new.variance), np.where(have, var, model.variance),
                               rtol=1e-10)
    np.testing.assert_allclose(np.asarray(new.duration_mean), m_true, rtol=2e-3)
    np.testing.assert_allclose(np.asarray(new.duration_variance), v_true, rtol=5e-3)


@pytest.mark.parametrize("entry", ["maximise", "maximise_reporting"])
def test_maximise_defaults_are_the_documented_floors(entry):
    """With their defaults, both M-step entry points update a state seen in more than one frame
    (``min_occupancy=1``, observations and durations alike) and floor a duration variance at
    one frame^2 (``min_duration_variance=1``): a state seen in 0.5 frames keeps its parameters,
    one seen in 1.5 frames takes the closed form, and a state whose durations are all 4 frames
    gets mean 4 and variance 1 (a spike's best discretised Gaussian has the smallest variance
    allowed)."""
    rng = np.random.default_rng(7)
    model, gamma, obs, chi = _map_problem(rng)
    gamma[:, 1, 2] *= 0.5 / gamma[:, 1, 2].sum()
    gamma[:, 0, 1] *= 1.5 / gamma[:, 0, 1].sum()
    chi[1, 2] *= 0.5 / chi[1, 2].sum()
    chi[0, 1] = 20 * _discrete_gaussian(4.0, 2.5, chi.shape[-1])
    chi[0, 1] *= 1.5 / chi[0, 1].sum()
    chi[1, 0] = 0.0
    chi[1, 0, 3] = 25.0  # every duration of state (1, 0) is 4 frames
    stats = _statistics_from_posteriors(gamma, obs, chi, 3)
    floor = jnp.full(3, 0.05)
    new = maximise(model, stats, floor) if entry == "maximise" else \
        maximise_reporting(model, stats, floor)[0]
    occ = gamma.sum(0)[..., None]
    mu = np.einsum("tmn,tf->mnf", gamma, obs) / occ
    for name in ("mean", "variance", "duration_mean", "duration_variance"):
        np.testing.assert_array_equal(np.asarray(getattr(new, name))[1, 2],
                                      np.asarray(getattr(model, name))[1, 2], err_msg=name)
    np.testing.assert_allclose(np.asarray(new.mean)[0, 1], mu[0, 1], rtol=1e-12)
    assert abs(float(new.duration_mean[0, 1]) - float(model.duration_mean[0, 1])) > 1e-3
    np.testing.assert_allclose(float(new.duration_mean[1, 0]), 4.0, atol=1e-3)
    np.testing.assert_allclose(float(new.duration_variance[1, 0]), 1.0, atol=1e-3)


def test_initial_model_floors_duration_variances_at_one_frame():
    """Steps of 10 frames split uniformly into 5 states: every state lasts exactly 2 frames, so
    the moments give variance 0 and the default floor ``min_duration_variance=1`` applies."""
    rng = np.random.default_rng(8)
    takes = [TrainingTake(rng.normal(size=(40, 3)), np.array([0, 1, 0, 1], np.int32),
                          np.array([0, 10, 20, 30, 40])) for _ in range(2)]
    init = initial_model(takes, _skeleton(1, rng), fps=30.0, step_names=("a", "b"),
                         windows=STATIC, dtype=jnp.float64)
    np.testing.assert_array_equal(np.asarray(init.duration_mean), 2.0)
    np.testing.assert_array_equal(np.asarray(init.duration_variance), 1.0)


def test_initial_model_is_the_moments_of_the_uniform_split():
    """Frame t of a step of L frames goes to state floor(5 t / L); a state seen in more than one
    frame gets its frames' moments, variances floored at 0.01 x the global variance (a state of
    constant frames), a state of one frame the global mean and variance (+ floor); durations
    are the moments of the segment lengths, variances floored at one frame^2, a state with one
    segment the variance of all segments (a plain-loop oracle). Step model "c" is seen twice,
    in 10 and 25 frames (2 and 5 per state: two segments), "d" once in 5 (1 per state: global),
    "e" never, "f" once in 10 (2 per state: moments)."""
    rng = np.random.default_rng(9)
    takes = []
    for n_take, lengths in enumerate(([10, 13, 11, 27], [12, 10, 24, 11], [15, 12, 10, 13])):
        labels = [0, 1, 0, 1] + ([2, 3] if n_take == 0 else [2, 5] if n_take == 1 else [])
        lengths = lengths + ([10, 5] if n_take == 0 else [25, 10] if n_take == 1 else [])
        b = np.concatenate([[0], np.cumsum(lengths)])
        x = rng.normal(size=(b[-1], 3)) * [1.0, 2.0, 0.5] + [0.0, 1.0, -1.0]
        for i in (1, 3):  # state 4 of step model "b": constant frames
            n = b[i + 1] - b[i]
            state = (5 * np.arange(n)) // n
            x[b[i]:b[i + 1]][state == 4] = [0.3, -0.2, 0.1]
        takes.append(TrainingTake(x, np.array(labels, np.int32), b))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # step model "e" has no data: no 0 / 0
        init = initial_model(takes, _skeleton(1, rng), fps=30.0,
                             step_names=("a", "b", "c", "d", "e", "f"), windows=STATIC,
                             dtype=jnp.float64)
    frames = {(m, s): [] for m in range(6) for s in range(5)}
    lengths = {(m, s): [] for m in range(6) for s in range(5)}
    for t in takes:
        for i, lab in enumerate(t.labels):
            n = t.boundaries[i + 1] - t.boundaries[i]
            for s in range(5):
                seg = [t.static[t.boundaries[i] + k] for k in range(n) if (5 * k) // n == s]
                frames[(int(lab), s)] += seg
                lengths[(int(lab), s)].append(len(seg))
    everything = np.concatenate([t.static for t in takes])
    floor = 0.01 * everything.var(axis=0)
    all_lengths = [n for v in lengths.values() for n in v]
    assert np.var(all_lengths) > 1.0 and np.var(lengths[(1, 2)]) > 1.0  # above the floor
    for (m, s), f in frames.items():
        f = np.asarray(f)
        if m == 4:  # no data: the global moments and the average state duration
            np.testing.assert_allclose(np.asarray(init.mean)[m, s], everything.mean(0),
                                       rtol=1e-12)
            np.testing.assert_allclose(np.asarray(init.variance)[m, s],
                                       everything.var(0) + floor, rtol=1e-10)
            np.testing.assert_allclose(float(init.duration_mean[m, s]), np.mean(all_lengths),
                                       rtol=1e-12)
            np.testing.assert_allclose(float(init.duration_variance[m, s]),
                                       np.var(all_lengths), rtol=1e-12)
            continue
        if len(f) > 1:
            mean, var = f.mean(0), np.maximum(f.var(0), floor)
        else:
            mean, var = everything.mean(0), everything.var(0) + floor
        np.testing.assert_allclose(np.asarray(init.mean)[m, s], mean, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(init.variance)[m, s], var, rtol=1e-10)
        d = lengths[(m, s)]
        np.testing.assert_allclose(float(init.duration_mean[m, s]), np.mean(d), rtol=1e-12)
        dv = max(np.var(d), 1.0) if len(d) > 1 else max(np.var(all_lengths), 1.0)
        np.testing.assert_allclose(float(init.duration_variance[m, s]), dv, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(init.variance)[1, 4], floor, rtol=1e-10)
    assert [len(frames[(2, s)]) for s in range(5)] == [7] * 5
    assert [len(frames[(3, s)]) for s in range(5)] == [1] * 5
    assert [len(frames[(5, s)]) for s in range(5)] == [2] * 5


def test_a_flat_duration_histogram_is_capped_at_a_uniform_pmf():
    """Durations spread evenly over the whole support: the auxiliary function keeps growing,
    ever more slowly, with the variance (the pmf tends to the uniform one), so the fit is
    capped at (10 max_duration)^2, where the pmf is uniform within 0.5 %."""
    max_d = 12
    dm, dv, _ = _update_durations(jnp.asarray(3.0), jnp.asarray(4.0), jnp.full(max_d, 5.0),
                                  min_duration_variance=1.0, min_count=1.0)
    cap = (10.0 * max_d) ** 2
    assert float(dv) <= cap * (1 + 1e-12)
    p = _discrete_gaussian(float(dm), float(dv), max_d)
    assert np.abs(p * max_d - 1).max() < 5e-3


@pytest.mark.parametrize("m_true,v_true", [(4.3, 2.0), (2.2, 1.3), (8.5, 6.0)])
def test_duration_m_step_maximises_the_exact_auxiliary_function(m_true, v_true):
    """update_durations vs a brute-force grid over (mean, variance) of
    sum_d chi(d) log p(d; m, v), p the Gaussian discretised and normalised on 1 .. D."""
    max_d = 14
    chi = 30 * _discrete_gaussian(m_true, v_true, max_d)
    chi = chi + np.random.default_rng(4).uniform(0, 0.5, max_d)

    def q(m, v):
        return float(chi @ np.log(_discrete_gaussian(m, v, max_d)))

    grid = [(m, v) for m in np.linspace(1, max_d, 131) for v in np.linspace(1.0, 20, 191)]
    q_grid = max(q(m, v) for m, v in grid)
    dm, dv, _ = _update_durations(jnp.asarray(3.0), jnp.asarray(4.0), jnp.asarray(chi),
                                  min_duration_variance=1.0, min_count=1.0)
    assert float(dv) >= 1.0
    q_lib = q(float(dm), float(dv))
    assert q_lib >= q_grid - 1e-6, (q_lib, q_grid)
    # (the maximiser may lie off the grid: a noisy histogram heavy at d = 1 is best fitted by
    # a far negative mean with a large variance, an exponential-like pmf; that is allowed)
    # counts exactly proportional to a pmf of the family: the maximiser is that pmf (Gibbs)
    exact = 30 * _discrete_gaussian(m_true, v_true, max_d)
    dm, dv, _ = _update_durations(jnp.asarray(3.0), jnp.asarray(4.0), jnp.asarray(exact),
                                  min_duration_variance=1.0, min_count=1.0)
    np.testing.assert_allclose([float(dm), float(dv)], [m_true, v_true], rtol=2e-3)


# --------------------------------------------------------------------- EM: a known HSMM
EM_TRUTH = dict(
    names=("a", "b"),
    mean=np.array([[[3.0, -2.0, 1.0], [4.5, 0.5, -3.0], [-1.0, 3.5, 2.0], [2.0, 2.0, -4.0],
                    [-3.5, -1.0, 0.5]],
                   [[-2.5, 4.0, -1.5], [0.5, -3.5, 3.0], [5.0, 1.0, 1.0], [-4.0, -2.5, -2.0],
                    [1.5, 4.5, 3.5]]]),
    sd=np.array([0.15, 0.25, 0.2]),
    dm=np.array([[3.0, 5.0, 4.0, 6.0, 3.5], [4.5, 3.0, 5.5, 4.0, 6.5]]),
    dv=np.array([[1.0, 2.0, 1.5, 2.5, 1.2], [1.8, 1.0, 2.2, 1.5, 3.0]]),
    max_d=14,
)


def _sample_hsmm_take(rng, steps=4):
    """A take of ``steps`` alternating step models of EM_TRUTH (a b a b ...), 5 states each."""
    t = EM_TRUTH
    return sample_alternating_take(rng, t["mean"], t["sd"], t["dm"], t["dv"], t["max_d"],
                                   steps=steps)


def _fit_known_hsmm(n_takes, seed):
    rng = np.random.default_rng(seed)
    takes = [_sample_hsmm_take(rng) for _ in range(n_takes)]
    skel = _skeleton(1, rng)
    init = initial_model(takes, skel, fps=30.0, step_names=EM_TRUTH["names"], windows=STATIC,
                         dtype=jnp.float64)
    model, hist = fit_average_model(takes, skel, fps=30.0, init=init,
                                    max_duration=EM_TRUTH["max_d"], max_iterations=6,
                                    tolerance=0.0, variance_floor_fraction=1e-4,
                                    dtype=jnp.float64)
    return model, n_takes


@pytest.fixture(scope="module")
def known_hsmm_fits():
    return {n: _fit_known_hsmm(n, seed) for n, seed in ((8, 10), (32, 11))}


def _standard_errors(n_takes):
    """Standard errors of the ML estimates from the expected counts: each state occurs
    n_takes * 2 times (4 steps a b a b), lasting dm frames on average."""
    t = EM_TRUTH
    occurrences = 2 * n_takes
    frames = occurrences * t["dm"][..., None]
    v = t["sd"] ** 2
    return dict(mean=np.sqrt(v / frames), var=v * np.sqrt(2 / frames),
                dm=np.sqrt(t["dv"] / occurrences), dv=t["dv"] * np.sqrt(2 / occurrences))


def _family_sigma(k: int) -> float:
    """The z bound with the family-wise error of ONE 3-sigma bound (0.27 %) over k estimates
    (Bonferroni): 3 sigma per estimate would fail by chance for one of 30 estimates in ~8 % of
    seeds; this keeps "3 sigma" as the test's false-alarm rate."""
    from scipy.stats import norm

    return float(norm.isf(0.0027 / 2 / k))


def test_em_recovers_a_known_hsmm(known_hsmm_fits):
    """Means, variances, duration means and variances within family-wise 3-sigma bounds of
    the truth at N = 8 and 4N = 32 takes (the bounds at 4N are half those at N: the standard
    errors go as 1/sqrt(data)); and the errors do shrink about as fast."""
    t = EM_TRUTH
    rms = {}
    for n, (model, _) in known_hsmm_fits.items():
        se = _standard_errors(n)
        err = dict(mean=np.asarray(model.mean) - t["mean"],
                   var=np.asarray(model.variance) - t["sd"] ** 2,
                   dm=np.asarray(model.duration_mean) - t["dm"],
                   dv=np.asarray(model.duration_variance) - t["dv"])
        for name, e in err.items():
            z = np.abs(e / se[name])
            assert z.max() < _family_sigma(z.size), (n, name, z.max(), _family_sigma(z.size))
        rms[n] = {name: float(np.sqrt(np.mean(e**2))) for name, e in err.items()}
    # expected ratio 0.5; 0.75 is ~2.5 standard deviations of the ratio of 30-value RMSs away
    for name in ("mean", "var"):
        assert rms[32][name] < 0.75 * rms[8][name], (name, rms)


# -------------------------------------------------------------------------- SAT: known
def test_adaptive_training_moves_towards_the_known_canonical_model():
    """Subjects o = A_s^-1 (x - b_s), x from a known model: pooled EM blurs the model, SAT
    (transforms per subject, canonical re-estimated from transformed statistics) recovers it."""
    rng = np.random.default_rng(12)
    skel = _skeleton(1, rng)
    a_s = [np.diag([1.3, 0.8, 1.1]), np.diag([0.75, 1.25, 0.9]), np.eye(3)]
    b_s = [np.array([0.6, -0.4, 0.3]), np.array([-0.5, 0.5, -0.2]), np.zeros(3)]
    groups = {}
    for g, (a, b) in enumerate(zip(a_s, b_s)):
        takes = []
        for _ in range(6):
            tk = _sample_hsmm_take(rng)
            o = np.linalg.solve(a, (tk.static - b).T).T
            takes.append(TrainingTake(o, tk.labels, tk.boundaries))
        groups[f"s{g}"] = takes
    pooled = [tk for v in groups.values() for tk in v]
    init = initial_model(pooled, skel, fps=30.0, step_names=EM_TRUTH["names"], windows=STATIC,
                         dtype=jnp.float64)
    average, _ = fit_average_model(pooled, skel, fps=30.0, init=init,
                                   max_duration=EM_TRUTH["max_d"], max_iterations=4,
                                   tolerance=0.0, dtype=jnp.float64)
    cfg = AdaptationConfig(max_duration=EM_TRUTH["max_d"], regression="global", rounds=2,
                           prior_weight=1.0, map_tau=None)
    canonical = jaxgait.adaptive_training(average, groups, iterations=2, config=cfg)

    def distance(model):
        """(mean |log variance ratio|, mean |mean error| / sd after the best global affine map
        of the model's means onto the truth's): the canonical model of SAT is defined up to a
        transform common to all subjects, so its means are compared up to one."""
        v = np.asarray(model.variance)
        mu = np.asarray(model.mean).reshape(-1, 3)
        xi = np.concatenate([mu, np.ones((len(mu), 1))], 1)
        w, *_ = np.linalg.lstsq(xi, EM_TRUTH["mean"].reshape(-1, 3), rcond=None)
        res = (xi @ w - EM_TRUTH["mean"].reshape(-1, 3)) / EM_TRUTH["sd"]
        return np.abs(np.log(v / EM_TRUTH["sd"] ** 2)).mean(), np.abs(res).mean()

    (lv_avg, mu_avg), (lv_sat, mu_sat) = distance(average), distance(canonical)
    # measured (seed 12): log-variance error 1.91 (pooled EM) -> 0.13 (SAT), aligned mean
    # error 0.090 -> 0.030 sd
    assert lv_sat < 0.25 * lv_avg, (lv_avg, lv_sat)
    assert mu_sat < 0.5 * mu_avg, (mu_avg, mu_sat)
    # the subjects share the known durations: the canonical durations stay on them
    # (36 occurrences per state: standard errors ~ 0.24 dv and 0.17 sd; measured 0.12, 0.14)
    dv_err = np.abs(np.log(np.asarray(canonical.duration_variance) / EM_TRUTH["dv"])).mean()
    dm_err = (np.abs(np.asarray(canonical.duration_mean) - EM_TRUTH["dm"])
              / np.sqrt(EM_TRUTH["dv"])).mean()
    assert dv_err < 0.35 and dm_err < 0.5, (dv_err, dm_err)


def test_duration_pmf_support_and_statistics_algebra():
    """duration_log_pmf refuses an empty support; GaitStatistics add and scale leaf-wise."""
    from jaxgait import duration_log_pmf

    with pytest.raises(jaxgait.ConfigurationError, match="max_duration"):
        duration_log_pmf(jnp.ones(2), jnp.ones(2), 0)
    one = np.asarray(duration_log_pmf(jnp.ones(1), jnp.ones(1), 1))
    np.testing.assert_allclose(one, 0.0, atol=1e-15)  # one duration: probability 1
    rng = np.random.default_rng(5)
    model, gamma, obs, chi = _map_problem(rng)
    a = _statistics_from_posteriors(gamma, obs, chi, 3)
    b = _statistics_from_posteriors(gamma[::-1] ** 2, obs, 2 * chi, 3)
    for x, y, sum_, scaled in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b),
                                  jax.tree_util.tree_leaves(a + b),
                                  jax.tree_util.tree_leaves(a.scale(0.3))):
        np.testing.assert_allclose(np.asarray(sum_), np.asarray(x) + np.asarray(y), rtol=1e-14)
        np.testing.assert_allclose(np.asarray(scaled), 0.3 * np.asarray(x), rtol=1e-14)


def test_an_impossible_take_adds_nothing_to_the_statistics():
    """A take the model cannot explain (more frames than its states can last) is counted in
    n_failed and contributes nothing else: the statistics equal those of the good take alone."""
    rng = np.random.default_rng(6)
    max_d = EM_TRUTH["max_d"]  # every sampled state lasts at most max_d frames
    good = _sample_hsmm_take(rng, steps=2)
    frames = 2 * 5 * max_d + 10  # 2 steps x 5 states x max_d frames cannot cover it
    bad = TrainingTake(rng.normal(size=(frames, 3)), np.array([0, 1], np.int32),
                       np.array([0, frames // 2, frames]))
    model = initial_model([good], _skeleton(1, rng), fps=30.0, step_names=EM_TRUTH["names"],
                          windows=STATIC, dtype=jnp.float64)
    kw = dict(windows=STATIC, dtype=jnp.float64, n_frames=frames)
    s_both = gait_statistics(model, make_batch([good, bad], **kw), max_duration=max_d,
                             block_size=3)
    s_alone = gait_statistics(model, make_batch([good], **kw), max_duration=max_d,
                              block_size=3)
    assert float(s_both.n_failed) == 1.0 and float(s_alone.n_failed) == 0.0
    assert float(s_alone.n_frames) == good.n_frames
    for name in ("occupancy", "first", "second", "blocks", "duration", "log_likelihood",
                 "n_frames"):
        np.testing.assert_allclose(np.asarray(getattr(s_both, name)),
                                   np.asarray(getattr(s_alone, name)), rtol=1e-12, atol=1e-12,
                                   err_msg=name)
    # takes go through in chunks of 1 .. all, the same sums; no chunk of 0
    s_one = gait_statistics(model, make_batch([good, bad], **kw), max_duration=max_d,
                            block_size=3, chunk=1)
    np.testing.assert_allclose(np.asarray(s_one.blocks), np.asarray(s_both.blocks), rtol=1e-12)
    with pytest.raises(jaxgait.ConfigurationError, match="chunk must be at least 1, got 0"):
        gait_statistics(model, make_batch([good], **kw), max_duration=max_d, chunk=0)


def test_max_duration_for_is_the_documented_cover():
    """factor x (longest step / states), rounded up to a multiple of 4: steps of 12 and 40
    frames, 5 states, factor 2.5 -> ceil(2.5 * 8) = 20 -> 20; factor 3 -> 24; 6 states -> 20."""
    take = TrainingTake(np.zeros((52, 3)), np.array([0, 1], np.int32), np.array([0, 12, 52]))
    assert max_duration_for([take], 5) == 20
    assert max_duration_for([take], 5, factor=3.0) == 24
    assert max_duration_for([take], 6) == 20  # ceil(16.67) = 17 -> 20


def test_duration_classes_maximise_their_function_shrunk_towards_the_root():
    """regression="step": the root's (log alpha, delta) maximises the summed function shrunk
    towards (0, 0); each step model's maximises its own, shrunk towards the root's (scipy
    Nelder-Mead on numpy copies); a step model seen in fewer than ``min_class_occupancy``
    occurrences a state takes the root's."""
    from scipy.optimize import minimize

    from jaxgait.internal import fit_duration_transform

    rng = np.random.default_rng(9)
    model, gamma, obs, _ = _map_problem(rng)
    dm, dv = np.asarray(model.duration_mean), np.asarray(model.duration_variance)
    d = np.arange(1, 21)
    true = [(1.4, 0.5), (0.8, -0.3)]  # (alpha, delta) of step models "a" and "b"
    counts = (15.0, 6.0)  # occurrences of each state
    chi = np.stack([[c * _discrete_gaussian(a * m + b, a**2 * v, 20) for m, v in zip(mr, vr)]
                    for (a, b), c, mr, vr in zip(true, counts, dm, dv)])
    stats = _statistics_from_posteriors(gamma, obs, chi, 3)
    tau = 5.0

    def neg(p, rows, prior):
        alpha, delta = np.exp(p[0]), p[1]
        mu, v = alpha * dm[rows, :, None] + delta, alpha**2 * dv[rows, :, None]
        q = np.sum(chi[rows] * (-0.5 * np.log(v) - (d - mu) ** 2 / (2 * v)))
        return -(q - 0.5 * tau * np.sum((p - prior) ** 2))

    opts = dict(xatol=1e-10, fatol=1e-12, maxiter=8000)
    root = minimize(neg, np.zeros(2), args=([0, 1], np.zeros(2)), method="Nelder-Mead",
                    options=opts).x
    classes = [minimize(neg, root, args=([c], root), method="Nelder-Mead", options=opts).x
               for c in range(2)]
    assert np.abs(classes[0] - classes[1]).max() > 0.2  # the two classes really differ
    scale, bias, n_bad = fit_duration_transform(model, stats, regression="step",
                                                prior_weight=tau, min_class_occupancy=3.0)
    assert int(n_bad) == 0
    got = np.stack([np.log(np.asarray(scale)), np.asarray(bias)], 1)
    np.testing.assert_allclose(got, np.stack(classes), atol=2e-4)
    # "b" (6 occurrences a state) under a threshold of 10 takes the root's transform
    scale, bias, _ = fit_duration_transform(model, stats, regression="step",
                                            prior_weight=tau, min_class_occupancy=10.0)
    got = np.stack([np.log(np.asarray(scale)), np.asarray(bias)], 1)
    np.testing.assert_allclose(got, np.stack([classes[0], root]), atol=2e-4)


@pytest.mark.parametrize("tau", [0.0, 30.0, 1e4, None])
def test_duration_transform_maximises_its_penalised_auxiliary_function(tau):
    """fit_duration_transform (one global class) vs scipy's Nelder-Mead on a numpy copy of
    sum_s sum_d chi_s(d) log N(d; alpha m_s + delta, alpha^2 v_s)
    - tau/2 ((log alpha)^2 + delta^2), written from the docstring. ``None``: the default
    prior weight, AdaptationConfig's documented ``duration_prior_weight`` of 1."""
    from scipy.optimize import minimize

    from jaxgait.internal import fit_duration_transform

    rng = np.random.default_rng(8)
    model, gamma, obs, _ = _map_problem(rng)
    dm, dv = np.asarray(model.duration_mean), np.asarray(model.duration_variance)
    d = np.arange(1, 21)
    chi = np.stack([[15 * _discrete_gaussian(1.4 * m + 0.5, 1.4**2 * v, 20) for m, v in
                     zip(mr, vr)] for mr, vr in zip(dm, dv)])
    stats = _statistics_from_posteriors(gamma, obs, chi, 3)

    def neg(p):
        alpha, delta = np.exp(p[0]), p[1]
        mu, v = alpha * dm[..., None] + delta, alpha**2 * dv[..., None]
        q = np.sum(chi * (-0.5 * np.log(v) - (d - mu) ** 2 / (2 * v)))
        return -(q - 0.5 * tau * (p[0] ** 2 + p[1] ** 2))

    kw = {} if tau is None else {"prior_weight": tau}
    tau = 1.0 if tau is None else tau
    ref = minimize(neg, np.zeros(2), method="Nelder-Mead",
                   options=dict(xatol=1e-9, fatol=1e-12, maxiter=4000)).x
    scale, bias, n_bad = fit_duration_transform(model, stats, regression="global", **kw)
    assert int(n_bad) == 0
    np.testing.assert_allclose([np.log(float(scale[0])), float(bias[0])], ref, atol=2e-4)
