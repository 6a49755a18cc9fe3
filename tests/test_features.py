"""Delta features and window masks against a direct numpy loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgait
from jaxgait.errors import ConfigurationError, ShapeError


def numpy_deltas(x, windows):
    t_len, d = x.shape
    out = np.zeros((t_len, len(windows) * d))
    for w_i, w in enumerate(windows):
        h = len(w) // 2
        for t in range(t_len):
            for j, c in enumerate(w):
                u = min(max(t + j - h, 0), t_len - 1)
                out[t, w_i * d : (w_i + 1) * d] += c * x[u]
    return out


def numpy_mask(t_len, windows):
    m = np.zeros((t_len, len(windows)), bool)
    for w_i, w in enumerate(windows):
        h = len(w) // 2
        for t in range(t_len):
            m[t, w_i] = all(0 <= t + j - h < t_len for j, c in enumerate(w) if c != 0)
    return m


WINDOW_SETS = [
    jaxgait.HTS_WINDOWS,
    ((1.0,), (-0.5, 0.0, 0.5)),
    ((1.0,), (0.1, -0.3, 0.0, 0.3, -0.1), (1.0, -2.0, 1.0)),
]


@pytest.mark.parametrize("windows", WINDOW_SETS)
@pytest.mark.parametrize("t_len", [1, 2, 3, 7, 20])
def test_delta_features_match_numpy(rng, windows, t_len):
    x = rng.normal(size=(t_len, 4))
    got = jaxgait.delta_features(jnp.asarray(x), windows=windows)
    np.testing.assert_allclose(np.asarray(got), numpy_deltas(x, windows), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(
        np.asarray(jaxgait.window_valid_mask(t_len, windows)), numpy_mask(t_len, windows)
    )


def test_default_layout_and_dtype(rng):
    x = rng.normal(size=(6, 5)).astype(np.float32)
    got = jaxgait.delta_features(x)
    assert got.shape == (6, 15) and got.dtype == jnp.float32
    # interior frames: exact HTS deltas
    np.testing.assert_allclose(got[2, 5:10], 0.5 * (x[3] - x[1]), rtol=1e-6)
    np.testing.assert_allclose(got[2, 10:], x[3] - 2 * x[2] + x[1], rtol=1e-5, atol=1e-6)


def test_jit_and_vmap(rng):
    x = rng.normal(size=(3, 9, 2))
    f = jax.jit(jaxgait.delta_features)
    batched = jax.vmap(jaxgait.delta_features)(jnp.asarray(x))
    for i in range(3):
        np.testing.assert_allclose(batched[i], numpy_deltas(x[i], jaxgait.HTS_WINDOWS), atol=1e-12)
        np.testing.assert_allclose(f(x[i]), batched[i], atol=1e-12)


def test_mask_with_padding():
    m = np.asarray(jaxgait.window_valid_mask(8, n_valid=5))
    np.testing.assert_array_equal(m[:5], numpy_mask(5, jaxgait.HTS_WINDOWS))
    assert not m[5:].any()


def test_bad_windows_and_shapes():
    with pytest.raises(ConfigurationError, match="odd"):
        jaxgait.delta_features(jnp.zeros((4, 2)), windows=((1.0,), (-1.0, 1.0)))
    with pytest.raises(ConfigurationError):
        jaxgait.window_valid_mask(4, ())
    with pytest.raises(ShapeError, match="filter_vmap"):
        jaxgait.delta_features(jnp.zeros((2, 4, 2)))
