"""Explicit-duration HSMM inference against brute-force enumeration of segmentations."""

from __future__ import annotations

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import norm

import jaxgait
from jaxgait import LeftRightHSMM, duration_log_pmf, observation_log_likelihood


def random_chain(rng, n_states, n_feat, max_duration, dtype=np.float64):
    return LeftRightHSMM(
        rng.uniform(1.0, max_duration, n_states).astype(dtype),
        rng.uniform(0.5, 4.0, n_states).astype(dtype),
        rng.normal(size=(n_states, n_feat)).astype(dtype),
        rng.uniform(0.3, 2.0, (n_states, n_feat)).astype(dtype),
    )


def brute_force(chain, obs, max_duration):
    """Enumerate every segmentation with scipy densities (independent of the library)."""
    m = np.asarray(chain.mean)
    v = np.asarray(chain.variance)
    dm = np.asarray(chain.duration_mean)
    dv = np.asarray(chain.duration_variance)
    n_states = m.shape[0]
    t_len = obs.shape[0]
    d = np.arange(1, max_duration + 1)
    pmf = norm.pdf(d[None, :], dm[:, None], np.sqrt(dv)[:, None])
    logp = np.log(pmf / pmf.sum(1, keepdims=True))
    logb = norm.logpdf(obs[:, None, :], m[None], np.sqrt(v)[None]).sum(-1)  # (T, S)
    scores, segs = [], []
    for durs in itertools.product(range(1, max_duration + 1), repeat=n_states):
        if sum(durs) != t_len:
            continue
        starts = np.concatenate([[0], np.cumsum(durs)[:-1]])
        score = sum(logp[s, durs[s] - 1] + logb[starts[s] : starts[s] + durs[s], s].sum()
                    for s in range(n_states))
        scores.append(score)
        segs.append((starts, np.array(durs)))
    if not scores:
        return -np.inf, np.zeros((t_len, n_states)), np.zeros((n_states, max_duration)), None
    scores = np.array(scores)
    ll = logsumexp(scores)
    w = np.exp(scores - ll)
    occ = np.zeros((t_len, n_states))
    dur = np.zeros((n_states, max_duration))
    for wi, (starts, durs) in zip(w, segs):
        for s in range(n_states):
            occ[starts[s] : starts[s] + durs[s], s] += wi
            dur[s, durs[s] - 1] += wi
    best = int(np.argmax(scores))
    return ll, occ, dur, (scores[best], *segs[best])


@eqx.filter_jit
def run_all(chain, obs, max_duration, mask=None, state_mask=None):
    """posterior, log-likelihood, Viterbi and gradient in one compilation (keeps tests fast)."""
    kw = dict(max_duration=max_duration, mask=mask, state_mask=state_mask)
    grads = jax.grad(lambda c: jaxgait.hsmm_log_likelihood(c, obs, **kw))(chain)
    return (jaxgait.hsmm_posterior(chain, obs, **kw), jaxgait.hsmm_log_likelihood(chain, obs, **kw),
            jaxgait.hsmm_viterbi(chain, obs, **kw), grads)


CASES = [(1, 1, 1), (4, 1, 6), (5, 2, 3), (7, 3, 4), (9, 3, 5), (10, 4, 4), (8, 4, 6), (6, 3, 2)]


@pytest.mark.parametrize("t_len,n_states,max_duration", CASES)
def test_against_brute_force(rng, t_len, n_states, max_duration):
    chain = random_chain(rng, n_states, 3, max_duration)
    obs = rng.normal(size=(t_len, 3))
    ll, occ, dur, best = brute_force(chain, obs, max_duration)
    post, loglik, path, _ = run_all(chain, obs, max_duration)
    np.testing.assert_allclose(post.log_likelihood, ll, rtol=1e-10)
    np.testing.assert_allclose(post.state_occupancy, occ, atol=1e-10)
    np.testing.assert_allclose(post.duration_occupancy, dur, atol=1e-10)
    np.testing.assert_allclose(post.state_occupancy.sum(1), 1.0, atol=1e-10)
    np.testing.assert_allclose(loglik, ll, rtol=1e-10)
    np.testing.assert_allclose(path.log_likelihood, best[0], rtol=1e-10)
    np.testing.assert_array_equal(path.start, best[1])
    np.testing.assert_array_equal(path.duration, best[2])


def test_component_densities(rng):
    chain = random_chain(rng, 3, 4, 6)
    obs = rng.normal(size=(5, 4))
    np.testing.assert_allclose(
        observation_log_likelihood(chain.mean, chain.variance, obs),
        norm.logpdf(obs[:, None], chain.mean[None], np.sqrt(chain.variance)[None]).sum(-1),
        rtol=1e-12,
    )
    d = np.arange(1, 7)
    pmf = norm.pdf(d, 2.5, 1.5)
    np.testing.assert_allclose(
        duration_log_pmf(jnp.array([2.5]), jnp.array([2.25]), 6)[0], np.log(pmf / pmf.sum()),
        rtol=1e-12,
    )


@pytest.mark.parametrize("t_len,n_states,max_duration", [(2, 3, 4), (13, 3, 4), (1, 2, 3)])
def test_impossible_sequence(rng, t_len, n_states, max_duration):
    chain = random_chain(rng, n_states, 2, max_duration)
    obs = rng.normal(size=(t_len, 2))
    post, loglik, path, grads = run_all(chain, obs, max_duration)
    assert post.log_likelihood == -np.inf and loglik == -np.inf
    assert np.all(post.state_occupancy == 0) and np.all(post.duration_occupancy == 0)
    assert path.log_likelihood == -np.inf and np.all(path.duration == 0)
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(leaf))


def test_empty_input_raises(rng):
    with pytest.raises(jaxgait.ShapeError, match="empty"):
        jaxgait.hsmm_posterior(random_chain(rng, 2, 2, 3), np.zeros((0, 2)), max_duration=3)


def test_gradients_match_finite_differences(rng):
    chain = random_chain(rng, 3, 2, 5)
    obs = rng.normal(size=(9, 2))
    f = lambda c: jaxgait.hsmm_log_likelihood(c, obs, max_duration=5)
    grads = jax.grad(f)(chain)
    eps = 1e-6
    for name in ("duration_mean", "duration_variance", "mean", "variance"):
        x = np.asarray(getattr(chain, name))
        g = np.asarray(getattr(grads, name))
        assert np.all(np.isfinite(g))
        fd = np.zeros_like(x)
        for i in np.ndindex(x.shape):
            for sign in (1, -1):
                xp = x.copy()
                xp[i] += sign * eps
                cp = eqx.tree_at(lambda c: getattr(c, name), chain, jnp.asarray(xp))
                fd[i] += sign * float(f(cp)) / (2 * eps)
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7, err_msg=name)
    # gradient w.r.t. observations too (style fitting differentiates through features)
    go = jax.grad(lambda o: jaxgait.hsmm_log_likelihood(chain, o, max_duration=5))(obs)
    o_plus, o_minus = obs.copy(), obs.copy()
    o_plus[4, 1] += eps
    o_minus[4, 1] -= eps
    fd = (float(jaxgait.hsmm_log_likelihood(chain, o_plus, max_duration=5))
          - float(jaxgait.hsmm_log_likelihood(chain, o_minus, max_duration=5))) / (2 * eps)
    np.testing.assert_allclose(go[4, 1], fd, rtol=1e-5)


def padded(chain, obs, t_pad, s_pad, rng):
    n_states, n_feat = chain.mean.shape
    t_len = obs.shape[0]
    ds = s_pad - n_states
    pad_chain = LeftRightHSMM(
        np.concatenate([chain.duration_mean, np.zeros(ds)]),  # garbage padding on purpose
        np.concatenate([chain.duration_variance, np.zeros(ds)]),
        np.concatenate([chain.mean, np.full((ds, n_feat), np.nan)]),
        np.concatenate([chain.variance, np.zeros((ds, n_feat))]),
    )
    pad_obs = np.concatenate([obs, np.full((t_pad - t_len, n_feat), np.nan)])
    return pad_chain, pad_obs, np.arange(t_pad) < t_len, np.arange(s_pad) < n_states


def test_masks_and_vmap_equal_loop(rng):
    """Padded ragged batch: vmap == loop of single calls, and each item == brute force."""
    specs = [(7, 3), (10, 4), (5, 2), (2, 3)]  # last one impossible
    singles, batch = [], []
    for t_len, n_states in specs:
        chain = random_chain(rng, n_states, 2, 4)
        obs = rng.normal(size=(t_len, 2))
        singles.append((chain, obs))
        batch.append(padded(chain, obs, 12, 5, rng))
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)
    chains = stack([b[0] for b in batch])
    obs_b, mask_b, smask_b = (jnp.stack([b[i] for b in batch]) for i in (1, 2, 3))

    vmapped = eqx.filter_jit(eqx.filter_vmap(lambda c, o, m, sm: run_all(c, o, 4, m, sm)))(
        chains, obs_b, mask_b, smask_b)
    for i, ((chain, obs), item) in enumerate(zip(singles, batch)):
        t_len, n_states = obs.shape[0], chain.n_states
        loop = run_all(item[0], item[1], 4, item[2], item[3])
        for a, b in zip(jax.tree_util.tree_leaves(vmapped), jax.tree_util.tree_leaves(loop)):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-14)
        post, _, path, grads = jax.tree_util.tree_map(lambda x: x[i], vmapped)
        ll, occ, dur, best = brute_force(chain, obs, 4)
        np.testing.assert_allclose(post.log_likelihood, ll, rtol=1e-10)
        np.testing.assert_allclose(post.state_occupancy[:t_len, :n_states], occ, atol=1e-10)
        assert np.all(post.state_occupancy[t_len:] == 0)
        assert np.all(post.state_occupancy[:, n_states:] == 0)
        np.testing.assert_allclose(post.duration_occupancy[:n_states], dur, atol=1e-10)
        assert np.all(post.duration_occupancy[n_states:] == 0)
        for leaf in jax.tree_util.tree_leaves(grads):
            assert np.all(np.isfinite(leaf))
            assert np.all(leaf[n_states:] == 0)
        if best is None:
            assert path.log_likelihood == -np.inf and np.all(path.duration == 0)
        else:
            np.testing.assert_allclose(path.log_likelihood, best[0], rtol=1e-10)
            np.testing.assert_array_equal(path.start[:n_states], best[1])
            np.testing.assert_array_equal(path.duration[:n_states], best[2])
            assert np.all(path.start[n_states:] == t_len)
            assert np.all(path.duration[n_states:] == 0)
    # gradient of a padded item == gradient of the unpadded chain
    chain, obs = singles[1]
    g = jax.grad(lambda c: jaxgait.hsmm_log_likelihood(c, obs, max_duration=4))(chain)
    for name in ("duration_mean", "duration_variance", "mean", "variance"):
        np.testing.assert_allclose(getattr(vmapped[3], name)[1, : chain.n_states],
                                   getattr(g, name), rtol=1e-10, atol=1e-12)


def test_jit_equals_no_jit(rng):
    chain = random_chain(rng, 2, 2, 3)
    obs = rng.normal(size=(5, 2))
    jitted = jaxgait.hsmm_posterior(chain, obs, max_duration=3)
    with jax.disable_jit():
        plain = jaxgait.hsmm_posterior(chain, obs, max_duration=3)
    for a, b in zip(jax.tree_util.tree_leaves(jitted), jax.tree_util.tree_leaves(plain)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def sample_sequence(rng, chain, max_duration):
    durs = np.clip(np.round(rng.normal(chain.duration_mean, np.sqrt(chain.duration_variance))),
                   1, max_duration).astype(int)
    states = np.repeat(np.arange(chain.n_states), durs)
    obs = rng.normal(np.asarray(chain.mean)[states], np.sqrt(np.asarray(chain.variance)[states]))
    return obs


def test_float32_matches_float64_on_realistic_size(rng):
    # a smooth chain (neighbouring states alike, as in gait) so that boundaries are uncertain
    n_states, max_duration, n_feat = 30, 40, 162
    chain = LeftRightHSMM(
        rng.uniform(25, 40, n_states), rng.uniform(4, 25, n_states),
        np.cumsum(rng.normal(scale=0.012, size=(n_states, n_feat)), 0),
        rng.uniform(0.05, 0.3, n_feat)
        * np.exp(np.cumsum(rng.normal(scale=0.02, size=(n_states, n_feat)), 0)),
    )
    obs = sample_sequence(rng, chain, max_duration)
    t_len = obs.shape[0]
    # make it T = 1000 (a walk): stretch the durations to fit
    obs = np.concatenate([obs, np.repeat(obs[-1:], max(0, 1000 - t_len), 0)])[:1000]
    chain = eqx.tree_at(lambda c: c.duration_mean, chain, chain.duration_mean * 1000 / t_len)
    f64 = jaxgait.hsmm_posterior(chain, obs, max_duration=max_duration)
    chain32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), chain)
    f32 = jaxgait.hsmm_posterior(chain32, obs.astype(np.float32), max_duration=max_duration)
    assert f32.state_occupancy.dtype == jnp.float32
    assert f32.log_likelihood.dtype == jnp.float32
    # |log-likelihood| ~ 1e5, where a float32 ulp is ~1e-2: naive log space would fail below
    assert np.isfinite(f64.log_likelihood) and abs(f64.log_likelihood) > 5e4
    np.testing.assert_allclose(f32.log_likelihood, f64.log_likelihood, rtol=1e-4)
    np.testing.assert_allclose(f32.state_occupancy, f64.state_occupancy, atol=1e-3)
    np.testing.assert_allclose(f32.duration_occupancy, f64.duration_occupancy, atol=1e-3)
    # the posterior is far from a hard alignment, otherwise the check above says little
    assert np.mean(np.max(f64.state_occupancy, axis=1) < 0.9) > 0.1


def test_internal_windows_sums_and_cumsum_against_numpy(rng):
    """The recursions' building blocks (windows, block segment sums, cumulative sums over
    frames) against direct numpy, at sizes spanning several blocks and not multiples of them."""
    from jaxgait.internal import block_sums as _block_sums
    from jaxgait.internal import cumsum_frames as _cumsum_frames
    from jaxgait.internal import window as _window

    v = rng.normal(size=(2, 23))
    for n in (1, 5, 8, 30):
        ahead = np.asarray(_window(jnp.asarray(v), n, ahead=True, fill=-np.inf))
        behind = np.asarray(_window(jnp.asarray(v), n, ahead=False, fill=-np.inf))
        for k in range(n):
            for t in range(23):
                assert ahead[:, k, t].tolist() == (v[:, t + k] if t + k < 23
                                                   else np.full(2, -np.inf)).tolist()
                assert behind[:, k, t].tolist() == (v[:, t - k] if t >= k
                                                    else np.full(2, -np.inf)).tolist()
    e = rng.normal(size=(3, 107))
    for block in (1, 4, 7, 40):
        sums = _block_sums(jnp.asarray(e), block)
        head, before, _, total_prev = (np.asarray(x) for x in sums)
        for a in range(107):
            b = np.arange(a, min(a + block, 107))
            got = head[:, b] + before[:, a, None] + np.where(b // block != a // block,
                                                             total_prev[:, b], 0)
            want = np.cumsum(e[:, a:], axis=1)[:, : len(b)]
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    x = rng.uniform(size=(4, 101))
    np.testing.assert_allclose(_cumsum_frames(jnp.asarray(x)), np.cumsum(x, 1), rtol=1e-12)
