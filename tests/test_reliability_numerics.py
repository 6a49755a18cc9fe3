"""Numerical edge cases of HSMM inference, interpolation/extrapolation and MLPG.

Oracles: an explicit-duration forward recursion in numpy float64 written here (cumulative sums
over each candidate segment, scipy's Gaussian log-density, the duration pmf from its formula);
a closed form (convolution of the duration pmfs) for a 20000-frame chain whose states share one
emission density; a dense ``numpy.linalg.solve`` of the MLPG normal equations.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _synthesis_fixtures import fit_uniform_model, procedural_skeleton, procedural_take
from scipy.special import logsumexp
from scipy.stats import norm

import jaxgait
from jaxgait import HTS_WINDOWS, LeftRightHSMM, hsmm_log_likelihood, hsmm_posterior, mlpg

INTERPS = np.linspace(-3.0, 4.0, 15)


# ------------------------------------------------------------------------------ HSMM oracle
def duration_log_pmf_np(mean, var, max_duration):
    d = np.arange(1, max_duration + 1)
    logits = -0.5 * (d[None] - mean[:, None]) ** 2 / var[:, None]
    return logits - logsumexp(logits, axis=1, keepdims=True)


def forward_loglik_np(mean, var, dmean, dvar, obs, max_duration):
    """log p(obs) of a left-to-right explicit-duration chain, float64, no tricks."""
    obs = np.asarray(obs, np.float64)
    logb = norm.logpdf(obs[:, None, :], mean[None], np.sqrt(var)[None]).sum(-1)  # (T, S)
    logp = duration_log_pmf_np(dmean, dvar, max_duration)
    n_frames, n_states = logb.shape
    prev = np.full(n_frames + 1, -np.inf)
    prev[0] = 0.0  # "state -1 ends at frame -1"
    for s in range(n_states):
        cum = np.concatenate([[0.0], np.cumsum(logb[:, s])])
        terms = np.full((max_duration, n_frames + 1), -np.inf)
        for d in range(1, min(max_duration, n_frames) + 1):
            end = np.arange(d, n_frames + 1)  # segment frames [end - d, end)
            terms[d - 1, end] = prev[end - d] + logp[s, d - 1] + cum[end] - cum[end - d]
        with np.errstate(invalid="ignore"):
            prev = logsumexp(terms, axis=0)
    return float(prev[n_frames])


def _model(rng, n_states, n_feat, dmean, dvar, dtype):
    mean = rng.normal(size=(n_states, n_feat))
    var = rng.uniform(0.3, 2.0, (n_states, n_feat))
    m = LeftRightHSMM(jnp.asarray(dmean, dtype), jnp.asarray(dvar, dtype),
                      jnp.asarray(mean, dtype), jnp.asarray(var, dtype))
    return m, mean, var


def _sample(rng, mean, var, durations):
    return np.concatenate([mean[s] + np.sqrt(var[s]) * rng.normal(size=(d, mean.shape[1]))
                           for s, d in enumerate(durations)])


CASES = {
    # name: (duration means, duration variances, max_duration, observation offset)
    "ordinary": ([8.0, 12.0, 6.0, 10.0], [4.0, 9.0, 2.0, 5.0], 30, 0.0),
    "far-off data (1e3 sd)": ([8.0, 12.0, 6.0, 10.0], [4.0, 9.0, 2.0, 5.0], 30, 1e3),
    "far-off data (1e6 sd)": ([8.0, 12.0, 6.0, 10.0], [4.0, 9.0, 2.0, 5.0], 30, 1e6),
    "peaked durations": ([8.0, 12.0, 6.0, 10.0], [1e-3, 1e-4, 1e-3, 1e-2], 30, 0.0),
    "flat durations": ([8.0, 12.0, 6.0, 10.0], [1e8, 1e8, 1e6, 1e9], 30, 0.0),
    "durations far from the data": ([200.0, 0.5, 30.0, -40.0], [1.0, 0.5, 2.0, 1.0], 30, 0.0),
}


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("case", sorted(CASES))
def test_hsmm_loglik_matches_float64_reference(case, dtype):
    dmean, dvar, max_d, offset = CASES[case]
    rng = np.random.default_rng(5)
    model, mean, var = _model(rng, 4, 3, dmean, dvar, dtype)
    obs = _sample(rng, mean, var, [8, 12, 6, 10]) + offset
    ref = forward_loglik_np(mean, var, np.array(dmean), np.array(dvar), obs, max_d)
    obs_j = jnp.asarray(obs, dtype)
    ll = hsmm_log_likelihood(model, obs_j, max_duration=max_d)
    post = hsmm_posterior(model, obs_j, max_duration=max_d)
    assert ll.dtype == dtype and np.isfinite(ref) and np.isfinite(float(ll))
    # float32: a few ulps of the per-frame terms, which are ~offset^2 for far-off data
    scale = 1.0 + abs(ref)
    tol = 1e-10 if dtype == jnp.float64 else 3e-6
    assert abs(float(ll) - ref) <= tol * scale, (float(ll), ref)
    np.testing.assert_allclose(float(post.log_likelihood), float(ll), rtol=1e-6)
    occ = np.asarray(post.state_occupancy, np.float64)
    assert np.all(np.isfinite(occ)) and np.all(np.isfinite(post.duration_occupancy))
    np.testing.assert_allclose(occ.sum(1), 1.0, atol=1e-4 if dtype == jnp.float32 else 1e-9)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_hsmm_impossible_is_minus_inf_and_nan_free(dtype):
    """-inf exactly when no segmentation fits (T < states or T > states x max_duration)."""
    rng = np.random.default_rng(6)
    model, mean, var = _model(rng, 4, 2, [3.0] * 4, [2.0] * 4, dtype)
    padded = jnp.asarray(rng.normal(size=(24, 2)), dtype)  # one shape: valid prefix by mask
    for n_frames, possible in ((3, False), (4, True), (20, True), (21, False)):
        mask = jnp.arange(24) < n_frames
        obs = np.asarray(padded[:n_frames])
        ll = float(hsmm_log_likelihood(model, padded, max_duration=5, mask=mask))
        ref = forward_loglik_np(mean, var, np.full(4, 3.0), np.full(4, 2.0), obs, 5)
        assert np.isfinite(ref) == possible
        if possible:
            assert abs(ll - ref) <= (1e-10 if dtype == jnp.float64 else 1e-5) * (1 + abs(ref))
        else:
            assert ll == -np.inf
            post = hsmm_posterior(model, padded, max_duration=5, mask=mask)
            assert not np.any(np.isnan(np.asarray(post.state_occupancy)))
            assert float(post.log_likelihood) == -np.inf


@pytest.mark.slow
def test_hsmm_twenty_thousand_frames_closed_form():
    """T = 20000 (40 states x up to 512 frames), float32: equals the closed form in float64.

    All states share one emission density, so log p(o) = sum_t log b(o_t) + log P(sum_s d_s = T)
    with P the convolution of the 40 duration pmfs (numpy, float64).
    """
    n_states, max_d, n_frames = 40, 512, 20000
    rng = np.random.default_rng(7)
    dmean = rng.uniform(400, 600, n_states)
    dmean *= n_frames / dmean.sum()
    dvar = rng.uniform(100, 3000, n_states)
    obs = rng.normal(0.2, 1.3, (n_frames, 2))
    logp = duration_log_pmf_np(dmean, dvar, max_d)
    total = np.array([1.0])
    for s in range(n_states):
        total = np.convolve(total, np.concatenate([[0.0], np.exp(logp[s])]))
    ref = norm.logpdf(obs, 0.5, 1.1).sum() + np.log(total[n_frames])
    f32 = jnp.float32
    model = LeftRightHSMM(jnp.asarray(dmean, f32), jnp.asarray(dvar, f32),
                          jnp.full((n_states, 2), 0.5, f32), jnp.full((n_states, 2), 1.21, f32))
    ll = float(hsmm_log_likelihood(model, jnp.asarray(obs, f32), max_duration=max_d))
    assert np.isfinite(ll)
    assert abs(ll - ref) < 1e-5 * abs(ref), (ll, ref)


def test_hsmm_long_sequence_distinct_states_float32_vs_float64():
    """T = 3000, distinct states: float32 within 1e-5 relative of the float64 reference."""
    rng = np.random.default_rng(8)
    n_states, max_d = 12, 400
    durs = rng.integers(150, 350, n_states)
    dmean, dvar = durs.astype(float) + rng.normal(0, 10, n_states), np.full(n_states, 900.0)
    mean = rng.normal(size=(n_states, 2))
    var = rng.uniform(0.5, 1.5, (n_states, 2))
    obs = _sample(rng, mean, var, durs)
    ref = forward_loglik_np(mean, var, dmean, dvar, obs, max_d)
    for dtype, tol in ((jnp.float64, 1e-11), (jnp.float32, 1e-5)):
        model = LeftRightHSMM(*(jnp.asarray(x, dtype) for x in (dmean, dvar, mean, var)))
        ll = float(hsmm_log_likelihood(model, jnp.asarray(obs, dtype), max_duration=max_d))
        assert abs(ll - ref) <= tol * abs(ref), (dtype, ll, ref)


# ---------------------------------------------------------------------- interpolation
@pytest.fixture(scope="module")
def slow_fast_models():
    skel = procedural_skeleton()
    models = {}
    for style in ("slow", "fast"):
        takes = [procedural_take(style, n_steps=6, first_foot=f) for f in ("left", "right")]
        models[style] = fit_uniform_model(takes, skel, 30.0, dtype=np.float32)
    return models


@pytest.mark.parametrize("rule", ["log", "linear"])
def test_extrapolation_keeps_variances_positive_and_walks_finite(slow_fast_models, rule):
    slow, fast = slow_fast_models["slow"], slow_fast_models["fast"]
    for t in INTERPS:
        m = jaxgait.interpolate(slow, fast, float(t), variance_rule=rule)
        for v in (m.variance, m.duration_variance):
            v = np.asarray(v)
            assert v.dtype == np.float32 and np.all(np.isfinite(v)) and np.all(v > 0), t
        assert np.all(np.isfinite(np.asarray(m.mean))) and np.all(np.isfinite(m.duration_mean))
    for t in (-3.0, 4.0):  # the ends of the range (each walk length compiles once)
        walk = jaxgait.synthesize(jaxgait.interpolate(slow, fast, t, variance_rule=rule),
                                  n_steps=4, pad_to=256)
        assert walk.n_frames >= 4 * 5  # every state lasts at least one frame
        assert np.all(np.isfinite(walk.rotations)) and np.all(np.isfinite(walk.root_positions))


# --------------------------------------------------------------------------------- MLPG
def dense_mlpg(mean, variance, windows=HTS_WINDOWS):
    """argmin_c sum (W c - mu)^T P (W c - mu) by a dense solve; taps outside -> precision 0."""
    n_frames = mean.shape[0]
    n_win = len(windows)
    d = mean.shape[1] // n_win
    out = np.zeros((n_frames, d))
    for k in range(d):
        rows, mus, precs = [], [], []
        for w_i, w in enumerate(windows):
            h = len(w) // 2
            for t in range(n_frames):
                row = np.zeros(n_frames)
                inside = True
                for j, c in enumerate(w):
                    u = t + j - h
                    if 0 <= u < n_frames:
                        row[u] += c
                    elif c != 0:
                        inside = False
                rows.append(row)
                mus.append(mean[t, w_i * d + k])
                precs.append(1.0 / variance[t, w_i * d + k] if inside else 0.0)
        w_mat, mu, p = np.array(rows), np.array(mus), np.array(precs)
        out[:, k] = np.linalg.solve(w_mat.T @ (p[:, None] * w_mat), w_mat.T @ (p * mu))
    return out


@pytest.mark.parametrize("case", ["tiny", "huge", "mixed 1e-6..1e6", "dynamic precision 0"])
def test_mlpg_extreme_variances_match_dense_solve(case):
    rng = np.random.default_rng(9)
    n_frames, d = 40, 2
    mean = rng.normal(size=(n_frames, 3 * d))
    variance = {
        "tiny": np.full((n_frames, 3 * d), 1e-8),
        "huge": np.full((n_frames, 3 * d), 1e8),
        "mixed 1e-6..1e6": 10.0 ** rng.uniform(-6, 6, (n_frames, 3 * d)),
        "dynamic precision 0": np.concatenate(
            [rng.uniform(0.1, 1, (n_frames, d)), np.full((n_frames, 2 * d), np.inf)], axis=1),
    }[case]
    ref = dense_mlpg(mean, variance)
    if case == "dynamic precision 0":
        np.testing.assert_allclose(ref, mean[:, :d], atol=1e-12)
    for dtype, tol in ((jnp.float64, 1e-8), (jnp.float32, 2e-3)):
        out = np.asarray(mlpg(jnp.asarray(mean, dtype), jnp.asarray(variance, dtype)))
        assert out.dtype == dtype and np.all(np.isfinite(out)), (case, dtype)
        err = np.max(np.abs(out - ref)) / (1 + np.max(np.abs(ref)))
        assert err < tol, (case, dtype, err)


def test_mlpg_edges_have_zero_dynamic_precision():
    """Garbage in the dynamic means of edge frames (taps outside) changes nothing."""
    rng = np.random.default_rng(10)
    n_frames, d = 12, 3
    mean = rng.normal(size=(n_frames, 3 * d))
    variance = rng.uniform(0.2, 2, (n_frames, 3 * d))
    valid = np.asarray(jaxgait.window_valid_mask(n_frames, HTS_WINDOWS))  # (T, W)
    spoiled = mean.copy()
    for w in range(1, 3):
        spoiled[~valid[:, w], w * d : (w + 1) * d] = 1e30
    a = np.asarray(mlpg(jnp.asarray(mean), jnp.asarray(variance)))
    b = np.asarray(mlpg(jnp.asarray(spoiled), jnp.asarray(variance)))
    np.testing.assert_allclose(b, a, atol=1e-12)
    np.testing.assert_allclose(a, dense_mlpg(mean, variance), atol=1e-9)
    assert jax.numpy.all(jnp.isfinite(b))
