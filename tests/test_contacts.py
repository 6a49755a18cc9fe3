"""Foot contacts in synthesis (issue 11): the block-banded normal equations, their solver, and the
correction that keeps the stance foot the lowest foot.

Oracles: the band of ``W^T P W`` against the dense product of numpy window matrices; the
block-banded solve against ``numpy.linalg.solve`` of the assembled dense system; the corrected
trajectory against ``scipy.optimize.minimize`` (L-BFGS-B) of the same penalised objective,
with ``A`` assembled densely (float64).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from _synthesis_fixtures import fit_uniform_model, procedural_skeleton, procedural_take

from jaxgait import (
    HTS_WINDOWS,
    foot_joints,
    interpolate,
    mlpg,
    state_durations,
    synthesize,
    synthesize_arrays,
    window_valid_mask,
)
from jaxgait.errors import ConfigurationError
from jaxgait.internal import (
    band_of_normal_equations,
    contact_residuals,
    enforce_contacts,
    escalate_contact_weight,
    foot_chain_dims,
    frame_gaussians,
    model_walk_labels,
    solve_block_banded,
    walk_stance,
)

enforce = eqx.filter_jit(enforce_contacts)  # one compilation for the tests' default calls
WIDE = ((1.0,), (-0.5, 0.0, 0.5), (1.0, -2.0, 1.0), (0.1, -0.2, 0.0, 0.2, -0.1))


def _window_matrix(w, n):
    h = len(w) // 2
    out = np.zeros((n, n))
    for t in range(n):
        for i, c in enumerate(w):
            if 0 <= t + i - h < n:
                out[t, t + i - h] += c
    return out


def _dense_normal(precision, windows):
    n, _, d = precision.shape
    a = np.zeros((d, n, n))
    for k, w in enumerate(windows):
        wk = _window_matrix(w, n)
        a += np.einsum("ts,td,tu->dsu", wk, precision[:, k], wk)
    return a


@pytest.mark.parametrize("windows", [HTS_WINDOWS, WIDE])
@pytest.mark.parametrize("n", [1, 2, 3, 5, 9, 17])
def test_band_equals_the_dense_normal_equations(rng, windows, n):
    # rows with a tap outside the walk have precision zero (as in MLPG)
    valid = np.asarray(window_valid_mask(n, windows))[:, :, None]
    precision = rng.uniform(0.5, 2.0, (n, len(windows), 3)) * valid
    band = np.asarray(band_of_normal_equations(jnp.asarray(precision), windows))
    dense = _dense_normal(precision, windows)
    half = max(len(w) // 2 for w in windows)
    assert band.shape == (n, 2 * half + 1, 3)
    for j in range(2 * half + 1):
        for t in range(n):
            want = dense[:, t, t + j] if t + j < n else np.zeros(3)
            np.testing.assert_allclose(band[t, j], want, rtol=1e-12, atol=1e-12)
    # nothing outside the band
    assert np.abs(np.triu(dense, 2 * half + 1)).max(initial=0.0) == 0.0


@pytest.mark.parametrize(("n", "p", "nj"), [(1, 2, 3), (2, 2, 4), (3, 2, 1), (7, 2, 5), (30, 2, 6),
                                            (12, 4, 3)])
def test_block_banded_solve_equals_the_dense_solve(rng, n, p, nj):
    band = rng.uniform(-0.3, 0.3, (n, p, nj))
    g = rng.normal(size=(n, 2, nj)) * (rng.uniform(size=(n, 1, 1)) < 0.5)
    diag = (2.0 * p + rng.uniform(0.5, 1.5, (n, nj)))[..., None] * np.eye(nj) + 5.0 * np.einsum(
        "tki,tkj->tij", g, g)
    dense = np.zeros((n * nj, n * nj))
    for t in range(n):
        dense[t * nj:(t + 1) * nj, t * nj:(t + 1) * nj] = diag[t]
        for j in range(1, p + 1):
            if t + j < n:
                block = np.diag(band[t, j - 1])
                dense[t * nj:(t + 1) * nj, (t + j) * nj:(t + j + 1) * nj] = block
                dense[(t + j) * nj:(t + j + 1) * nj, t * nj:(t + 1) * nj] = block
    assert np.linalg.eigvalsh(dense).min() > 0
    rhs = rng.normal(size=(n, nj))
    got = np.asarray(solve_block_banded(jnp.asarray(diag), jnp.asarray(band), jnp.asarray(rhs)))
    want = np.linalg.solve(dense, rhs.reshape(-1)).reshape(n, nj)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-11)


# ------------------------------------------------------------------------ the correction
@pytest.fixture(scope="module")
def walk():
    """A procedural walker extrapolated to interp 2, whose stance foot is above the swinging
    one (by more than 1 cm) in a third or more of the frames: the MLPG trajectory, the frame
    variances, the stance weights."""
    skel = procedural_skeleton(1.0)
    a = fit_uniform_model([procedural_take("slow", 6, first_foot=f) for f in ("left", "right")],
                          skel, 30.0)
    b = fit_uniform_model([procedural_take("fast", 6, first_foot=f) for f in ("left", "right")],
                          skel, 30.0)
    model = interpolate(a, b, 2.0)
    labels = model_walk_labels(model, 4)
    d = state_durations(model, labels)
    n = synthesize(model, n_steps=4).motion.n_frames
    mean, var, ends, _ = frame_gaussians(model, labels, d, n_frames=n)
    static = mlpg(mean, var, windows=model.windows)
    stance = walk_stance(model, labels, ends, n, None)
    feet = foot_joints(model.joint_names, model.parents, model.end_site_parents, feet=model.feet)
    return model, feet, static, var, stance, ends[-1]


def test_the_fixture_walk_violates_its_contacts(walk):
    model, feet, static, _, stance, _ = walk
    r = np.asarray(contact_residuals(model, feet, static.reshape(len(static), -1, 3), stance))
    assert (r > 0.01).any(axis=1).mean() > 0.3


def test_corrected_walk_keeps_the_stance_foot_lowest(walk):
    model, feet, static, var, stance, n_valid = walk
    fixed = enforce(model, static, var, stance, n_valid)
    r = np.asarray(contact_residuals(model, feet, fixed.reshape(len(fixed), -1, 3), stance))
    assert r.max() < 0.01, r.max()
    # only the rotations that move the feet changed
    dims = foot_chain_dims(model.parents, model.end_site_parents, feet)
    others = np.setdiff1d(np.arange(static.shape[1]), dims)
    assert others.size > 0
    np.testing.assert_array_equal(np.asarray(fixed)[:, others], np.asarray(static)[:, others])


def test_a_walk_without_violations_is_unchanged(walk):
    model, _, static, var, stance, n_valid = walk
    tie = jnp.full((len(static), 2), 0.5, stance.dtype)  # no foot stands: every residual <= 0
    fixed = enforce(model, static, var, tie, n_valid)
    np.testing.assert_array_equal(np.asarray(fixed), np.asarray(static))


def test_correction_is_the_minimum_of_the_penalised_objective(walk):
    """The Gauss-Newton fit reaches the minimum that scipy's L-BFGS-B finds for the same
    objective, ``1/2 u^T A u + lambda/2 sum relu(r)^2`` with ``A`` assembled densely."""
    model, feet, static, var, stance, n_valid = walk
    weight = 1e5
    n = static.shape[0]
    dims = foot_chain_dims(model.parents, model.end_site_parents, feet)
    n_win = len(model.windows)
    prec = np.zeros((n, n_win, len(dims)))
    v3 = np.asarray(var).reshape(n, n_win, -1)[:, :, dims]
    for k, w in enumerate(model.windows):
        h = len(w) // 2
        ok = np.array([all(0 <= t + i - h < n for i, c in enumerate(w) if c != 0)
                       for t in range(n)])
        prec[:, k] = np.where(ok[:, None], 1.0 / v3[:, k], 0.0)
    dense = jnp.asarray(_dense_normal(prec, model.windows))  # (J, n, n)
    c_bar = static[:, dims]

    def objective(flat):
        sub = flat.reshape(c_bar.shape)
        u = sub - c_bar
        quad = jnp.einsum("tj,jts,sj->", u, dense, u)
        rot = static.at[:, dims].set(sub).reshape(n, -1, 3)
        r = jax.nn.relu(contact_residuals(model, feet, rot, stance))
        return 0.5 * quad + 0.5 * weight * jnp.sum(r * r)

    value_and_grad = jax.jit(jax.value_and_grad(objective))
    ref = scipy.optimize.minimize(
        lambda x: tuple(np.asarray(v, np.float64) for v in value_and_grad(jnp.asarray(x))),
        np.asarray(c_bar).ravel(), jac=True, method="L-BFGS-B",
        options={"maxiter": 5000, "ftol": 1e-15, "gtol": 1e-10})
    fixed = eqx.filter_jit(enforce_contacts)(model, static, var, stance, n_valid, steps=30,
                                              weight=weight)
    ours = float(objective(fixed[:, dims].ravel()))
    start = float(objective(c_bar.ravel()))
    assert start > 10 * ref.fun  # the correction matters
    assert ours <= ref.fun * (1 + 1e-3) + 1e-9, (ours, ref.fun)
    np.testing.assert_allclose(np.asarray(fixed[:, dims]).ravel(), ref.x, atol=2e-3)


def test_synthesize_contacts_option(walk):
    model = walk[0]
    plain = synthesize(model, n_steps=4)
    fixed = synthesize(model, n_steps=4, contacts=True)
    auto = synthesize(model, n_steps=4, contacts="auto")  # this walk violates: corrected too
    np.testing.assert_allclose(auto.motion.rotations, fixed.motion.rotations, atol=1e-12)
    assert not np.allclose(plain.motion.rotations, fixed.motion.rotations)
    feet = walk[1]

    def worst(w):
        stance = np.zeros((w.motion.n_frames, 2))
        for i, lab in enumerate(w.labels):
            stance[w.boundaries[i]:w.boundaries[i + 1], 1 if lab.endswith("left") else 0] = 1
        return float(np.max(contact_residuals(model, feet, w.motion.rotations, stance)))

    assert worst(plain) > 0.01 > worst(fixed)
    for bad in ("yes", 1, None):
        with pytest.raises(ConfigurationError, match="contacts"):
            synthesize(model, n_steps=4, contacts=bad)


def test_the_penalty_weight_of_the_correction(walk):
    """The correction's weight is an argument of the compiled walk: too small a penalty leaves
    the stance foot above the other; the default (1e6) keeps it within 1 cm; synthesize uses
    the default where that suffices."""
    model, feet = walk[0], walk[1]
    labels = model_walk_labels(model, 4)
    d = state_durations(model, labels)

    def corrected(weight):
        out = synthesize_arrays(model, labels, d, n_frames=128, contacts=True,
                                contact_weight=None if weight is None else jnp.asarray(weight))
        n = int(out.n_valid)
        worst = float(np.max(contact_residuals(model, feet, out.rotations, out.stance)[:n]))
        return out, n, worst

    weak, _, weak_worst = corrected(1e4)
    default, n, worst = corrected(None)
    same, _, _ = corrected(1e6)
    assert weak_worst > 0.01 > worst
    np.testing.assert_array_equal(np.asarray(same.rotations), np.asarray(default.rotations))
    walked = synthesize(model, n_steps=4, contacts=True)
    np.testing.assert_allclose(walked.motion.rotations, np.asarray(default.rotations)[:n],
                               atol=1e-12)


def test_escalate_contact_weight_stops_at_the_first_fix_and_keeps_the_best():
    calls = []

    def run(weight):
        calls.append(weight)
        return f"walk at {weight:g}"

    excess = {1e6: 0.004, 1e7: -0.001, 1e8: -0.002}
    out = escalate_contact_weight(run, lambda o: excess[float(o.split()[-1])], (1e6, 1e7, 1e8))
    assert out == "walk at 1e+07" and calls == [1e6, 1e7]  # 1e8 is never run
    calls.clear()
    # none reaches the tolerance: the least excess wins, not the last weight
    excess = {1e6: 0.004, 1e7: 0.002, 1e8: 0.003}
    out = escalate_contact_weight(run, lambda o: excess[float(o.split()[-1])], (1e6, 1e7, 1e8))
    assert out == "walk at 1e+07" and calls == [1e6, 1e7, 1e8]
    calls.clear()
    assert escalate_contact_weight(run, lambda o: -1.0, (1e6, 1e7)) == "walk at 1e+06"
    assert calls == [1e6]
