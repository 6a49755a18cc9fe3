"""MLPG against a dense solve of the same normal equations, and its custom VJP."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgait


def dense_W(t_len, windows):
    """The (windows * frames, frames) window matrix with HTS's missing-tap rows flagged."""
    rows, valid = [], []
    for w in windows:
        h = len(w) // 2
        for r in range(t_len):
            row = np.zeros(t_len)
            ok = True
            for j, c in enumerate(w):
                u = r + j - h
                if c == 0:
                    continue
                if 0 <= u < t_len:
                    row[u] += c
                else:
                    ok = False
            rows.append(row)
            valid.append(ok)
    return np.array(rows), np.array(valid)


def dense_mlpg(mean, variance, windows):
    """Dense jnp.linalg.solve of (W' P W) c = W' P mu per dimension (the oracle)."""
    t_len, f = mean.shape
    n_win = len(windows)
    d = f // n_win
    W, valid = dense_W(t_len, windows)
    out = []
    for k in range(d):
        mu = np.concatenate([mean[:, w * d + k] for w in range(n_win)])
        var = np.concatenate([variance[:, w * d + k] for w in range(n_win)])
        p = np.where(valid, 1 / var, 0)
        A = W.T @ (p[:, None] * W)
        out.append(jnp.linalg.solve(jnp.asarray(A), jnp.asarray(W.T @ (p * mu))))
    return np.stack([np.asarray(o) for o in out], axis=1)


def random_inputs(rng, t_len, d, n_win=3, spread=1.0):
    mean = rng.normal(size=(t_len, n_win * d))
    variance = np.exp(rng.uniform(-spread, spread, size=(t_len, n_win * d)))
    return mean, variance


WIDE = ((1.0,), (0.1, -0.3, 0.0, 0.3, -0.1), (1.0, -2.0, 1.0))


# Below 4 x the half-band (2 for the HTS windows, 4 for WIDE) the solve is one-ended; from there
# it is twisted (two parts and a separator), with parts of equal or unequal length (odd / even).
@pytest.mark.parametrize("t_len", [1, 2, 3, 4, 5, 7, 8, 9, 10, 15, 16, 17, 18, 64])
@pytest.mark.parametrize("windows", [jaxgait.HTS_WINDOWS, WIDE, ((1.0,), (-0.5, 0.0, 0.5))])
def test_matches_dense_solve(rng, t_len, windows):
    mean, variance = random_inputs(rng, t_len, 3, len(windows), spread=2.0)
    got = jaxgait.mlpg(mean, variance, windows=windows)
    assert got.shape == (t_len, 3)
    np.testing.assert_allclose(got, dense_mlpg(mean, variance, windows), rtol=1e-9, atol=1e-9)


def test_tiny_and_huge_variances(rng):
    mean, variance = random_inputs(rng, 40, 4)
    variance[::3, :4] = 1e-5     # pinned static frames
    variance[5:15, 4:] = 1e5     # no dynamic information there
    variance[20:30, :4] = 1e5    # statics free, trajectory from the deltas
    got = jaxgait.mlpg(mean, variance)
    want = dense_mlpg(mean, variance, jaxgait.HTS_WINDOWS)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    # pinned frames follow the mean
    pinned = np.array([t for t in range(0, 40, 3) if not 20 <= t < 30])
    np.testing.assert_allclose(got[pinned], mean[pinned, :4], atol=1e-3)


def test_static_only_window_is_the_mean(rng):
    mean, variance = random_inputs(rng, 9, 2, 1)
    np.testing.assert_allclose(jaxgait.mlpg(mean, variance, windows=((1.0,),)), mean, rtol=1e-12)


def test_float32(rng):
    mean, variance = random_inputs(rng, 1000, 6)
    got = jaxgait.mlpg(mean.astype(np.float32), variance.astype(np.float32))
    assert got.dtype == jnp.float32
    want = jaxgait.mlpg(mean, variance)
    np.testing.assert_allclose(got, want, atol=2e-4 * np.abs(want).max())


@pytest.mark.parametrize("t_len", [7, 11])  # one-ended, twisted
def test_vjp_matches_finite_differences(rng, t_len):
    d = 2
    mean, variance = random_inputs(rng, t_len, d)
    weights = rng.normal(size=(t_len, d))
    loss = lambda m, v: jnp.sum(weights * jnp.sin(jaxgait.mlpg(m, v)))
    g_mean, g_var = jax.grad(loss, argnums=(0, 1))(mean, variance)
    eps = 1e-6
    for arr, g, which in ((mean, g_mean, 0), (variance, g_var, 1)):
        fd = np.zeros_like(arr)
        for i in np.ndindex(arr.shape):
            plus, minus = arr.copy(), arr.copy()
            plus[i] += eps
            minus[i] -= eps
            args_p = (plus, variance) if which == 0 else (mean, plus)
            args_m = (minus, variance) if which == 0 else (mean, minus)
            fd[i] = (float(loss(*args_p)) - float(loss(*args_m))) / (2 * eps)
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    # missing-tap rows carry no information: zero gradient there (first/last delta rows)
    assert np.all(g_var[0, d:] == 0) and np.all(g_var[-1, d:] == 0)
    assert np.all(g_mean[0, d:] == 0)


def test_vjp_matches_dense_autodiff(rng):
    """Against autodiff of the dense oracle written in jnp (independent derivation)."""
    t_len, d = 12, 3
    mean, variance = random_inputs(rng, t_len, d, spread=1.5)
    W, valid = dense_W(t_len, jaxgait.HTS_WINDOWS)
    ct = rng.normal(size=(t_len, d))

    def dense(m, v):
        mu = jnp.concatenate([m[:, w * d:(w + 1) * d] for w in range(3)])  # (3T, d)
        p = jnp.where(valid[:, None], 1 / jnp.concatenate([v[:, w * d:(w + 1) * d]
                                                           for w in range(3)]), 0)
        return jnp.stack([jnp.linalg.solve(W.T @ (p[:, k:k + 1] * W), W.T @ (p[:, k] * mu[:, k]))
                          for k in range(d)], axis=1)

    got = jax.vjp(jaxgait.mlpg, mean, variance)[1](ct)
    want = jax.vjp(dense, mean, variance)[1](ct)
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)


def test_many_lanes_are_solved_in_chunks_as_the_dense_solve(rng):
    """600 static dimensions are more than one pass of the scans takes (2 x 256 lanes), so the
    solve maps over chunks of lanes, padding the last one: every column, at the chunk edges
    too, is still the dense solve's, and so is the gradient through the chunked map."""
    t_len, d = 9, 600
    mean, variance = random_inputs(rng, t_len, d, spread=2.0)
    cols = np.array([0, 255, 256, 511, 512, 599])
    sub = lambda x: np.concatenate([x[:, w * d + cols] for w in range(3)], axis=1)  # noqa: E731
    got = np.asarray(jaxgait.mlpg(mean, variance))
    np.testing.assert_allclose(got[:, cols], dense_mlpg(sub(mean), sub(variance),
                                                        jaxgait.HTS_WINDOWS),
                               rtol=1e-9, atol=1e-9)
    weights = rng.normal(size=(t_len, d))
    loss = lambda m, v, w: jnp.sum(w * jnp.sin(jaxgait.mlpg(m, v)))  # noqa: E731
    g_mean, g_var = jax.grad(loss, argnums=(0, 1))(mean, variance, weights)
    # the columns are independent: their gradient is the one of the 6-column problem alone
    s_mean, s_var = jax.grad(loss, argnums=(0, 1))(sub(mean), sub(variance), weights[:, cols])
    np.testing.assert_allclose(sub(np.asarray(g_mean)), s_mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sub(np.asarray(g_var)), s_var, rtol=1e-9, atol=1e-12)


def test_mlpg_walks_equals_one_solve_per_walk(rng):
    """mlpg_walks (batch synthesis' solver) folds chunks of walks into the lanes of one solve:
    13 walks of 54 dimensions make chunks of 4 walks and 3 padded ones; each walk and its
    gradient must be the single solve's."""
    from jaxgait.internal import mlpg_walks

    n_walks, t_len, d = 13, 11, 54
    pairs = [random_inputs(rng, t_len, d, spread=2.0) for _ in range(n_walks)]
    means = np.stack([p[0] for p in pairs])
    variances = np.stack([p[1] for p in pairs])
    got = np.asarray(jax.jit(lambda m, v: mlpg_walks(m, v, jaxgait.HTS_WINDOWS))(means,
                                                                               variances))
    assert got.shape == (n_walks, t_len, d)
    weights = rng.normal(size=(n_walks, t_len, d))
    # its own VJP (the factor recomputed chunk by chunk): both gradients, padded chunk included
    g_walks = jax.grad(lambda m, v: jnp.sum(weights * mlpg_walks(m, v, jaxgait.HTS_WINDOWS)),
                       argnums=(0, 1))(means, variances)
    for i, (m, v) in enumerate(pairs):
        np.testing.assert_allclose(got[i], jaxgait.mlpg(m, v), rtol=1e-12, atol=1e-12)
        g_one = jax.grad(lambda x, y: jnp.sum(weights[i] * jaxgait.mlpg(x, y)),
                         argnums=(0, 1))(m, v)
        for a, b in zip(g_walks, g_one):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-12)


def test_vmap_and_jit_equal_loop(rng):
    batch = [random_inputs(rng, 20, 3) for _ in range(4)]
    means = np.stack([b[0] for b in batch])
    variances = np.stack([b[1] for b in batch])
    grad_fn = jax.grad(lambda m, v: jnp.sum(jnp.sin(jaxgait.mlpg(m, v))), argnums=(0, 1))
    out = eqx.filter_vmap(jaxgait.mlpg)(means, variances)
    grads = eqx.filter_jit(eqx.filter_vmap(grad_fn))(means, variances)
    loop_grad = eqx.filter_jit(grad_fn)
    for i, (m, v) in enumerate(batch):
        np.testing.assert_allclose(out[i], jaxgait.mlpg(m, v), rtol=1e-12, atol=1e-12)
        for a, b in zip(grads, loop_grad(m, v)):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-12)
    small_mean, small_var = means[0, :5], variances[0, :5]
    with jax.disable_jit():
        plain = jaxgait.mlpg(small_mean, small_var)
    np.testing.assert_allclose(plain, jaxgait.mlpg(small_mean, small_var), rtol=1e-12,
                               atol=1e-12)


def test_vmap_rule_nested_and_with_one_argument_batched(rng):
    """vmap of mlpg folds the walks into the solver's lanes (a custom_vmap rule): nested vmaps,
    an unbatched variance and grad of a vmap must give the single solves."""
    m = rng.normal(size=(2, 3, 15, 9))
    v = np.exp(rng.uniform(-1, 1, size=(2, 3, 15, 9)))
    nested = jax.vmap(jax.vmap(jaxgait.mlpg))(m, v)
    shared_var = jax.vmap(jaxgait.mlpg, in_axes=(0, None))(m[0], v[0, 0])
    # weighted, so that walks and frames swapped (a wrong batch axis) would change the number
    w = rng.normal(size=(3, 15, 3))
    grad = jax.grad(lambda x: jnp.sum(w * jnp.sin(jax.vmap(jaxgait.mlpg)(x, v[0]))))(m[0])
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(nested[i, j], jaxgait.mlpg(m[i, j], v[i, j]),
                                       rtol=1e-12, atol=1e-12)
    for j in range(3):
        np.testing.assert_allclose(shared_var[j], jaxgait.mlpg(m[0, j], v[0, 0]),
                                   rtol=1e-12, atol=1e-12)
        one = jax.grad(lambda x: jnp.sum(w[j] * jnp.sin(jaxgait.mlpg(x, v[0, j]))))(m[0, j])
        np.testing.assert_allclose(grad[j], one, rtol=1e-12, atol=1e-12)


def test_shape_errors():
    with pytest.raises(jaxgait.ShapeError):
        jaxgait.mlpg(jnp.zeros((5, 7)), jnp.ones((5, 7)))
    with pytest.raises(jaxgait.ShapeError, match="filter_vmap"):
        jaxgait.mlpg(jnp.zeros((2, 5, 6)), jnp.ones((2, 5, 6)))


# 5 frames: the one-ended solve; 8, 11, 12: the twisted one (even and odd parts, log det of the
# separator's Schur complement)
@pytest.mark.parametrize("n", [5, 8, 11, 12])
def test_trajectory_log_density_matches_a_dense_gaussian_and_ignores_padding(n):
    """log N(c; c_bar, R^-1) with R = W^T P W built densely (edge rows of precision zero)."""
    from jaxgait.internal import trajectory_log_density

    rng = np.random.default_rng(3)
    d = 2
    mean = rng.normal(size=(n, 3 * d))
    var = rng.uniform(0.3, 3.0, size=(n, 3 * d))
    c = rng.normal(size=(n, d))
    total = 0.0
    for k in range(d):
        r = np.zeros((n, n))
        rhs = np.zeros(n)
        for w_i, w in enumerate(jaxgait.HTS_WINDOWS):
            h = len(w) // 2
            m = np.zeros((n, n))
            ok = np.ones(n, bool)
            for t in range(n):
                for j, cf in enumerate(w):
                    u = t + j - h
                    if 0 <= u < n:
                        m[t, u] = cf
                    elif cf != 0:
                        ok[t] = False
            p = np.where(ok, 1.0 / var[:, w_i * d + k], 0.0)
            r += m.T @ np.diag(p) @ m
            rhs += m.T @ (p * mean[:, w_i * d + k])
        e = c[:, k] - np.linalg.solve(r, rhs)
        total += -0.5 * e @ r @ e + 0.5 * np.linalg.slogdet(r)[1] - 0.5 * n * np.log(2 * np.pi)
    with jax.enable_x64(True):
        got = float(trajectory_log_density(jnp.asarray(c), jnp.asarray(mean), jnp.asarray(var)))
        assert got == pytest.approx(total, rel=1e-12)
        # the MLPG mean is the density's mode
        mu_c = jaxgait.mlpg(jnp.asarray(mean), jnp.asarray(var))
        assert float(trajectory_log_density(mu_c, mean, var)) > got
        # padding beyond n_valid changes nothing but the constant of the padded frames
        pad = 4
        cp = np.concatenate([c, rng.normal(size=(pad, d))])
        mp = np.concatenate([mean, rng.normal(size=(pad, 3 * d))])
        vp = np.concatenate([var, rng.uniform(0.3, 3.0, size=(pad, 3 * d))])
        padded = float(trajectory_log_density(cp, mp, vp, n_valid=n))
        assert padded + 0.5 * pad * d * np.log(2 * np.pi) == pytest.approx(total, rel=1e-12)
