"""interpolate / mix: endpoints, extrapolation stays positive, mix == interpolate, gradients."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgait import GaitModel, Skeleton, interpolate, mix
from jaxgait.errors import ConfigurationError, ShapeError

N_JOINTS = 3


def _skeleton() -> Skeleton:
    return Skeleton(
        ("Hips", "A", "B"), (-1, 0, 1), np.array([[0, 1, 0], [0, -0.4, 0], [0, -0.4, 0.0]])
    )


def _random_model(rng, dtype=np.float64, scale=1.0) -> GaitModel:
    feat = 9 * N_JOINTS
    return GaitModel(
        (rng.uniform(3, 9, (6, 5)) * scale).astype(dtype),
        rng.uniform(0.5, 4, (6, 5)).astype(dtype),
        rng.normal(size=(6, 5, feat)).astype(dtype),
        np.exp(rng.normal(size=(6, 5, feat)) * 2.0).astype(dtype),
        _skeleton(),
        fps=30.0,
    )


def _arrays(m: GaitModel):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(m)]


def test_endpoints_are_the_models(rng):
    a, b = _random_model(rng), _random_model(rng)
    for rule in ("log", "linear"):
        for t, ref in ((0.0, a), (1.0, b)):
            out = interpolate(a, b, t, variance_rule=rule)
            for x, y in zip(_arrays(out), _arrays(ref)):
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


def test_means_follow_eq1_and_log_variances_are_geometric(rng):
    a, b = _random_model(rng), _random_model(rng)
    t = 0.3
    out = interpolate(a, b, t)
    np.testing.assert_allclose(
        out.mean, np.asarray(a.mean) + t * (np.asarray(b.mean) - np.asarray(a.mean))
    )
    np.testing.assert_allclose(
        out.duration_mean,
        np.asarray(a.duration_mean) * (1 - t) + t * np.asarray(b.duration_mean),
    )
    np.testing.assert_allclose(
        out.variance, np.asarray(a.variance) ** (1 - t) * np.asarray(b.variance) ** t, rtol=1e-10
    )


@pytest.mark.parametrize("rule", ["log", "linear"])
def test_extrapolation_never_nan_or_negative(rng, rule):
    a, b = _random_model(rng), _random_model(rng)
    for t in np.linspace(-3, 4, 15):
        out = interpolate(a, b, float(t), variance_rule=rule)
        for x in _arrays(out):
            assert np.all(np.isfinite(x))
        assert np.all(np.asarray(out.variance) > 0)
        assert np.all(np.asarray(out.duration_variance) > 0)
    # the linear rule really does need its floor for t = 4 on these models
    lin = np.asarray(a.variance) + 4 * (np.asarray(b.variance) - np.asarray(a.variance))
    assert np.any(lin < 0)


@pytest.mark.parametrize("rule", ["log", "linear"])
def test_extrapolated_variances_are_floored_at_a_fraction_of_the_smaller(rng, rule):
    """Oracle: v = max(rule(v_a, v_b, t), floor * min(v_a, v_b)) elementwise, for interpolate and
    for mix with weights outside the simplex. Under the log rule, interp -2 took variances to
    v_a^3 / v_b^2 (7e-14 on trained models) and the float32 walk came out NaN."""
    a, b = _random_model(rng), _random_model(rng)
    va, vb = np.asarray(a.variance), np.asarray(b.variance)
    floor = 0.05
    for t in (-2.0, 0.4, 3.0):
        moved = va ** (1 - t) * vb**t if rule == "log" else va + t * (vb - va)
        ref = np.maximum(moved, floor * np.minimum(va, vb))
        out = interpolate(a, b, t, variance_rule=rule, variance_floor=floor)
        np.testing.assert_allclose(out.variance, ref, rtol=1e-10)
        bank = jax.tree.map(lambda x, y: jnp.stack([x, y]), a, b)
        m = mix(bank, jnp.array([1 - t, t]), variance_rule=rule, variance_floor=floor)
        np.testing.assert_allclose(m.variance, ref, rtol=1e-10)
        if t == -2.0:
            assert np.any(moved < floor * np.minimum(va, vb))  # the floor binds here


def test_float32_stays_float32(rng):
    a, b = _random_model(rng, np.float32), _random_model(rng, np.float32)
    out = interpolate(a, b, 0.5)
    assert out.mean.dtype == jnp.float32 and out.variance.dtype == jnp.float32
    assert (
        mix(
            jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), a, b),
            jnp.array([0.5, 0.5], jnp.float32),
        ).mean.dtype
        == jnp.float32
    )


@pytest.mark.parametrize("rule", ["log", "linear"])
def test_mix_of_two_equals_interpolate(rng, rule):
    a, b = _random_model(rng), _random_model(rng)
    bank = jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), a, b)
    for t in (-1.0, 0.25, 2.0):
        m = mix(bank, jnp.array([1 - t, t]), variance_rule=rule)
        i = interpolate(a, b, t, variance_rule=rule)
        for x, y in zip(_arrays(m), _arrays(i)):
            np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-12)


def test_mix_of_three_is_the_weighted_sum(rng):
    models = [_random_model(rng) for _ in range(3)]
    bank = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)
    w = np.array([0.5, 0.8, -0.3])
    out = mix(bank, w)
    ref = sum(wi * np.asarray(m.mean) for wi, m in zip(w, models))
    np.testing.assert_allclose(out.mean, ref, rtol=1e-12)
    refv = np.exp(sum(wi * np.log(np.asarray(m.variance)) for wi, m in zip(w, models)))
    np.testing.assert_allclose(out.variance, refv, rtol=1e-10)


def test_mix_checks_weights(rng):
    bank = jax.tree_util.tree_map(
        lambda x, y: jnp.stack([x, y]), _random_model(rng), _random_model(rng)
    )
    with pytest.raises(Exception, match="sum to one"):
        jax.block_until_ready(mix(bank, jnp.array([0.5, 0.6])).mean)
    with pytest.raises(ShapeError):
        mix(bank, jnp.ones(3) / 3)
    with pytest.raises(ConfigurationError):
        mix(bank, jnp.array([0.5, 0.5]), variance_rule="cubic")


def test_interpolate_works_on_banks_and_under_vmap(rng):
    a = [_random_model(rng) for _ in range(2)]
    b = [_random_model(rng) for _ in range(2)]
    bank_a = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *a)
    bank_b = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *b)
    out = interpolate(bank_a, bank_b, 0.7)
    grid = jnp.array([-1.0, 0.5, 2.0])
    vm = eqx.filter_vmap(lambda t: interpolate(a[0], b[0], t))(grid)
    for i in range(2):
        ref = interpolate(a[i], b[i], 0.7)
        np.testing.assert_allclose(out.mean[i], ref.mean)
        np.testing.assert_allclose(out.variance[i], ref.variance)
    for k, t in enumerate(grid):
        np.testing.assert_allclose(vm.variance[k], interpolate(a[0], b[0], float(t)).variance)


@pytest.mark.parametrize("rule", ["log", "linear"])
def test_gradient_in_interp_matches_finite_differences(rng, rule):
    a, b = _random_model(rng), _random_model(rng)

    def f(t):
        m = interpolate(a, b, t, variance_rule=rule)
        return (
            jnp.sum(jnp.sin(m.mean))
            + jnp.sum(jnp.log(m.variance) ** 2)
            + jnp.sum(m.duration_mean**2)
        )

    for t0 in (-0.7, 0.4, 1.9):
        g = jax.grad(f)(t0)
        eps = 1e-6
        fd = (f(t0 + eps) - f(t0 - eps)) / (2 * eps)
        assert np.isfinite(g)
        np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_gradient_in_mix_weights(rng):
    models = [_random_model(rng) for _ in range(3)]
    bank = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)

    def f(w):
        m = mix(bank, w, check_sum=False)
        return jnp.sum(m.mean**2) + jnp.sum(m.variance)

    w0 = jnp.array([0.2, 0.5, 0.3])
    g = jax.grad(f)(w0)
    eye = np.eye(3)
    fd = [(f(w0 + 1e-6 * eye[i]) - f(w0 - 1e-6 * eye[i])) / 2e-6 for i in range(3)]
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_incompatible_models_are_refused(rng):
    a = _random_model(rng)
    b = GaitModel(a.duration_mean, a.duration_variance, a.mean, a.variance, _skeleton(), fps=60.0)
    with pytest.raises(ShapeError, match="fps"):
        interpolate(a, b, 0.5)


def test_mix_and_interpolate_keep_the_first_models_convention(rng):
    """Fields that are not mixed (the joint frames) come from the first model: a one-hot mix
    is that model exactly (kills the mutant that takes bank[1] as the template)."""
    a, b = _random_model(rng), _random_model(rng)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    b = b.replace(source_frames=np.broadcast_to(turn, (N_JOINTS, 3, 3)))
    bank = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), a, b)
    for got in (mix(bank, np.array([1.0, 0.0])), interpolate(a, b, 0.0)):
        for x, y in zip(_arrays(got), _arrays(a)):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
