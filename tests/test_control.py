"""Speed measurement, gradient of speed in interp, speed fitting, interp / mix estimation."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _synthesis_fixtures import synthetic_set

from jaxgait import (
    STEP_MODELS,
    Motion,
    estimate_interp,
    estimate_mix,
    fit_interp_to_speed,
    interpolate,
    mix,
    relaxed_speed,
    step_duration_statistics,
    step_durations,
    synthesize,
    synthesize_batch,
    walk_labels,
    walking_speed,
)
from jaxgait.errors import ShapeError

RECOVERY_GRID = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
N_STEPS = 6


@pytest.fixture(scope="module")
def data():
    return synthetic_set()


def test_walking_speed_of_a_constant_velocity_walk(data):
    skel = data.skeleton[0]
    n, fps = 120, 30.0
    root = np.zeros((n, 3))
    root[:, 2] = 1.3 * np.arange(n) / fps
    root[:, 0] = 0.2 * np.arange(n) / fps
    root[:, 1] = 0.9 + 0.02 * np.sin(np.arange(n))
    motion = Motion(skel, fps, root, np.zeros((n, skel.n_joints, 3)))
    b = np.array([0, 10, 40, 70, 100, 120])
    np.testing.assert_allclose(walking_speed(motion, b), np.hypot(1.3, 0.2), rtol=1e-12)
    # only the steady part counts: a still start and stop do not lower the speed
    root2 = root.copy()
    root2[:10] = root2[10]
    root2[100:] = root2[100]
    motion2 = Motion(skel, fps, root2, motion.rotations)
    np.testing.assert_allclose(walking_speed(motion2, b), np.hypot(1.3, 0.2), rtol=1e-12)
    with pytest.raises(ShapeError):
        walking_speed(motion, np.array([0, 60, 120]))
    np.testing.assert_allclose(step_durations(b, fps), np.diff(b) / fps)
    stats = step_duration_statistics(b, fps)
    assert stats["n_steps"] == 3 and stats["mean"] == pytest.approx(1.0)


def test_recorded_speeds_of_the_synthetic_walker_are_ordered(data):
    for s in (0, 1, 2, 3):
        slow = [walking_speed(m, st) for m, st in data.takes[(s, "slow")]]
        fast = [walking_speed(m, st) for m, st in data.takes[(s, "fast")]]
        assert max(slow) < min(fast)


@pytest.mark.slow
def test_speed_gradient_in_interp_matches_finite_differences(data):
    a, b = data.models[(0, "slow")], data.models[(0, "fast")]
    lab = jnp.asarray(walk_labels(N_STEPS))
    n = 288

    def speed(t):
        return relaxed_speed(a, b, t, lab, n_frames=n)

    grad = eqx.filter_jit(jax.grad(speed))
    for t0 in (-0.6, 0.3, 1.4):
        g = float(grad(jnp.asarray(t0)))
        eps = 1e-4
        fd = float((speed(jnp.asarray(t0 + eps)) - speed(jnp.asarray(t0 - eps))) / (2 * eps))
        assert np.isfinite(g) and g > 0
        assert g == pytest.approx(fd, rel=2e-4, abs=1e-6)


def test_relaxed_speed_follows_the_integer_speed(data):
    a, b = data.models[(2, "slow")], data.models[(2, "fast")]
    lab = jnp.asarray(walk_labels(N_STEPS))
    for t in (0.0, 1.0):
        relaxed = float(relaxed_speed(a, b, t, lab, n_frames=288))
        walk = synthesize(interpolate(a, b, t), n_steps=N_STEPS, pad_to=256)
        assert relaxed == pytest.approx(walk.speed, rel=0.03)


@pytest.mark.slow
def test_fit_interp_to_speed_reaches_the_target(data):
    a, b = data.models[(0, "slow")], data.models[(0, "fast")]
    # a speed between the two recorded ones, and one beyond the fast one (extrapolation)
    normal = 0.5 * (walking_speed(*data.takes[(0, "slow")][0])
                    + walking_speed(*data.takes[(0, "fast")][0]))
    for target in (normal, 1.25 * walking_speed(*data.takes[(0, "fast")][0])):
        fit = fit_interp_to_speed(a, b, target, n_steps=N_STEPS)
        # fit.speed is relaxed_speed re-evaluated at the returned interp (not the solver's value)
        assert fit.speed == pytest.approx(target, rel=1e-5)
        # the rendered (integer-duration) walk at that interp is close to the target too
        walk = synthesize(interpolate(a, b, fit.interp), n_steps=N_STEPS, pad_to=256)
        assert walk.speed == pytest.approx(target, rel=0.05)
    assert fit.interp > 1.0


def _grid_motions(data, subject):
    def one(style):
        return jax.tree_util.tree_map(lambda x: x[None], data.models[(subject, style)])

    out = synthesize_batch(one("slow"), one("fast"), jnp.asarray(RECOVERY_GRID), n_steps=N_STEPS)
    motions = []
    for k in range(len(RECOVERY_GRID)):
        n = int(out.n_valid[0, k])
        motions.append(Motion(data.skeleton[subject], 30.0,
                              np.asarray(out.root_positions[0, k, :n]),
                              np.asarray(out.rotations[0, k, :n])))
    return motions


# These hand-fitted test models (state statistics of a uniform split) are recovered by the full
# likelihood; models from the training pipeline need the default fixed-variance objective
# (tests/test_estimate_trained.py), which misses interp 2 here by 0.19.
VARIANCES = "interpolated"


@pytest.mark.slow
def test_estimate_interp_recovers_the_true_value(data):
    s = 0
    a, b = data.models[(s, "slow")], data.models[(s, "fast")]
    labels = [STEP_MODELS[j] for j in walk_labels(N_STEPS)]
    errors = []
    for t, motion in zip(RECOVERY_GRID, _grid_motions(data, s)):
        est = estimate_interp(a, b, motion, labels=labels, variances=VARIANCES)
        errors.append(est - t)
    assert np.max(np.abs(errors)) < 0.1, errors


def test_estimate_mix_recovers_weights(data):
    s = 1
    models = [data.models[(s, "slow")], data.models[(s, "fast")], data.models[(2, "fast")]]
    bank = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)
    truth = np.array([0.5, 0.2, 0.3])
    walk = synthesize(mix(bank, jnp.asarray(truth)), n_steps=N_STEPS, pad_to=256)
    w = estimate_mix(bank, walk.motion, labels=walk.labels)
    assert w.sum() == pytest.approx(1.0, abs=1e-9)
    assert np.max(np.abs(w - truth)) < 0.1, w
