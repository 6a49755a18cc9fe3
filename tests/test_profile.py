"""Walks that change speed (issue 14): synthesize_profile, fit_speed_profile and friends.

Oracles: the walk's own step boundaries and root (speed of every step as the chord of the root
between boundaries over the step time), the constant-interp walks of the same models (seams),
the interps the ramp was made with (estimation), finite differences (gradients).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgait
from jaxgait.internal import step_speeds


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    path = tmp_path_factory.mktemp("profile") / "db.h5"
    jaxgait.synthetic_database(path, n_subjects=3, takes_per_style=2, key=jax.random.key(11),
                               progress=False)
    _, bank, keys = jaxgait.train_gait_models(path, progress=False, em_iterations=5,
                                              sat_iterations=0)
    return bank, keys


@pytest.fixture(scope="module")
def models(trained):
    bank, keys = trained
    return (jaxgait.select_model(bank, keys, "s02", "slow"),
            jaxgait.select_model(bank, keys, "s02", "fast"))


def _max_joint_change(walk) -> float:
    return float(np.abs(np.diff(walk.rotations, axis=0)).max())


def test_a_ramp_follows_its_targets_without_seams(models):
    slow, fast = models
    v_slow = jaxgait.synthesize(slow, n_steps=12).speed
    v_fast = jaxgait.synthesize(fast, n_steps=12).speed
    targets = np.linspace(v_slow, v_fast, 12)
    fit = jaxgait.fit_speed_profile(slow, fast, targets)
    assert fit.converged, fit.result
    measured = step_speeds(fit.walk)  # chord between the walk's own boundaries / step time
    np.testing.assert_allclose(fit.speeds, measured)
    inner = slice(1, -1)  # every cyclic step (the first and last are start and stop)
    assert fit.walk.labels[0].startswith("start_") and fit.walk.labels[-1].startswith("stop_")
    np.testing.assert_allclose(measured[inner], targets[inner], rtol=0.05)
    # the walk is the walk of its interps (the whole-frame corrections are in the interps)
    again = jaxgait.synthesize_profile(slow, fast, fit.interps)
    np.testing.assert_array_equal(again.boundaries, fit.walk.boundaries)
    np.testing.assert_allclose(again.rotations, fit.walk.rotations, atol=1e-9)
    # the interps rise with the targets, from about the slow model to about the fast one
    assert np.all(np.diff(fit.interps[inner]) > -0.05)
    assert fit.interps[1] < 0.25 and fit.interps[-2] > 0.75
    # one MLPG joins the steps: no frame-to-frame jump beyond the constant-interp walks'
    constant = max(_max_joint_change(jaxgait.synthesize(m, n_steps=12)) for m in (slow, fast))
    assert _max_joint_change(fit.walk) <= 1.5 * constant


def test_the_interps_of_a_ramp_are_estimated_back(models):
    slow, fast = models
    ramp = np.linspace(0.0, 1.0, 12)
    walk = jaxgait.synthesize_profile(slow, fast, ramp)
    estimate = jaxgait.estimate_interp_profile(slow, fast, walk)
    assert np.abs(estimate - ramp).max() < 0.1
    # a constant walk comes back flat
    flat = jaxgait.estimate_interp_profile(slow, fast,
                                           jaxgait.synthesize_profile(slow, fast, np.full(8, .5)))
    assert np.abs(flat - 0.5).max() < 0.1


def test_a_constant_profile_is_the_constant_interp_walk(models):
    """The same walk by two computations (per-step pdfs joined vs one interpolated model), so
    compared in float64, where the rounding of the long MLPG solve (float32: a few 1e-5 rad,
    which depends on the trained models' conditioning) does not hide a real difference."""
    with jax.enable_x64(True):
        slow, fast = (jax.tree_util.tree_map(
            lambda x: x.astype(jnp.float64) if isinstance(x, jax.Array) else x, m)
            for m in models)
        for t in (0.0, 0.7):
            prof = jaxgait.synthesize_profile(slow, fast, np.full(8, t))
            const = jaxgait.synthesize(jaxgait.interpolate(slow, fast, t), n_steps=8)
            np.testing.assert_array_equal(prof.boundaries, const.boundaries)
            np.testing.assert_allclose(prof.rotations, const.rotations, atol=1e-9)
            np.testing.assert_allclose(prof.root_positions, const.root_positions, atol=1e-9)
            assert prof.speed == pytest.approx(const.speed, rel=1e-9)


def test_profile_speeds_are_differentiable_and_vmap(models):
    slow, fast = models
    with jax.enable_x64(True):
        a, b = (jax.tree_util.tree_map(
            lambda x: x.astype(jnp.float64) if isinstance(x, jax.Array) else x, m)
            for m in (slow, fast))
        t = jnp.linspace(0.1, 0.9, 6)
        n = jaxgait.profile_frames(a, b, jnp.full(6, -0.2))

        def f(x):
            return jaxgait.profile_speeds(a, b, x, n_frames=n)[2]

        g = jax.grad(f)(t)
        eps = 1e-5
        fd = np.array([(f(t.at[i].add(eps)) - f(t.at[i].add(-eps))) / (2 * eps)
                       for i in range(6)])
        np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-7)
        assert g[2] > 0  # a faster interp on a step makes that step faster
        batch = jax.vmap(lambda x: jaxgait.profile_speeds(a, b, x, n_frames=n))(
            jnp.stack([t, t[::-1]]))
        np.testing.assert_allclose(batch[0], jaxgait.profile_speeds(a, b, t, n_frames=n),
                                   rtol=1e-10)


def test_unreachable_and_malformed_profiles_say_why(models):
    slow, fast = models
    with pytest.raises(jaxgait.ConfigurationError, match="outside what these models walk at"):
        jaxgait.fit_speed_profile(slow, fast, np.full(6, 30.0))
    with pytest.raises(jaxgait.ShapeError, match="at least 2 steps"):
        jaxgait.synthesize_profile(slow, fast, [0.5])


@pytest.mark.slow
def test_trajectory_objective_recovers_the_interp_of_every_subject(trained):
    """objective="trajectory" gives back the interp a walk was synthesized at, within 0.05 over
    -1 .. 2, for every subject of the database (the oracle: the interp the walk was made with)."""
    bank, keys = trained
    errors = {}
    for subject in sorted({k[0] for k in keys}):
        slow = jaxgait.select_model(bank, keys, subject, "slow")
        fast = jaxgait.select_model(bank, keys, subject, "fast")
        for t in (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0):
            walk = jaxgait.synthesize(jaxgait.interpolate(slow, fast, t), n_steps=8)
            errors[(subject, t)] = jaxgait.estimate_interp(slow, fast, walk,
                                                           objective="trajectory") - t
    worst = max(errors, key=lambda k: abs(errors[k]))
    assert abs(errors[worst]) < 0.05, (worst, errors)
