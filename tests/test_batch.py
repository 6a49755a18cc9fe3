"""Batch synthesis: vmapped grid == loop of single calls; sharded over 4 devices == 1 device."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _synthesis_fixtures import fit_uniform_model, procedural_skeleton, procedural_take

from jaxgait import (
    foot_joints,
    interpolate,
    state_durations,
    synthesize,
    synthesize_arrays,
    synthesize_batch,
    walk_labels,
)
from jaxgait.errors import ShapeError
from jaxgait.internal import (
    boundary_responsibilities,
    foot_points,
    frame_gaussians,
    world_transforms,
)

N_STEPS = 4
INTERPS = (-0.5, 0.4, 1.5)


def _bank(style, n=3):
    models = []
    for i in range(n):
        skel = procedural_skeleton(1.0 + 0.05 * i)
        takes = [procedural_take(style, 6, first_foot=f) for f in ("left", "right")]
        models.append(fit_uniform_model(takes, skel, 30.0))
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)


@pytest.fixture(scope="module")
def banks():
    return _bank("slow"), _bank("fast")


def test_batch_equals_the_loop_of_single_calls(banks):
    a, b = banks
    out = synthesize_batch(a, b, jnp.asarray(INTERPS), n_steps=N_STEPS)
    n_frames = out.rotations.shape[2]
    assert out.rotations.shape[:2] == (3, len(INTERPS))
    lab = walk_labels(N_STEPS)
    for i in range(3):
        for k, t in enumerate(INTERPS):
            m = interpolate(a[i], b[i], t)
            ref = synthesize_arrays(m, lab, state_durations(m, lab), n_frames=n_frames)
            np.testing.assert_allclose(out.rotations[i, k], ref.rotations, atol=1e-10)
            np.testing.assert_allclose(out.root_positions[i, k], ref.root_positions, atol=1e-10)
            np.testing.assert_allclose(out.speed[i, k], ref.speed, rtol=1e-10)
            assert int(out.n_valid[i, k]) == int(ref.n_valid)
    # and the trimmed rows are the walks synthesize() renders
    walk = synthesize(interpolate(a[1], b[1], INTERPS[2]), n_steps=N_STEPS)
    n = walk.motion.n_frames
    np.testing.assert_allclose(out.rotations[1, 2, :n], walk.motion.rotations, atol=1e-9)
    np.testing.assert_allclose(out.root_positions[1, 2, :n], walk.motion.root_positions,
                               atol=1e-9)


def test_relaxed_batch_equals_the_single_relaxed_walks(banks):
    a, b = banks
    out = synthesize_batch(a, b, jnp.asarray(INTERPS), n_steps=N_STEPS, relaxed=True)
    n_frames = out.rotations.shape[2]
    lab = walk_labels(N_STEPS)
    for i, k in ((0, 0), (2, 2)):
        m = interpolate(a[i], b[i], INTERPS[k])
        ref = synthesize_arrays(m, lab, state_durations(m, lab), n_frames=n_frames, relaxed=True)
        np.testing.assert_allclose(out.rotations[i, k], ref.rotations, atol=1e-10)
        np.testing.assert_allclose(out.root_positions[i, k], ref.root_positions, atol=1e-10)
        np.testing.assert_allclose(out.speed[i, k], ref.speed, rtol=1e-10)


def test_a_big_grid_runs_in_chunks_of_models_with_the_same_walks():
    """More walks than one pass of the pipeline takes (56): 5 models x 20 interps run as a
    lax.map over chunks of 2 models, the last chunk padded. Every walk must be the one-pass
    batch's, and a few the single walk's."""
    from jaxgait.internal import batch_core, batch_frames

    a, b = _bank("slow", 5), _bank("fast", 5)
    interps = jnp.linspace(-1.0, 2.0, 20)
    lab = jnp.asarray(walk_labels(N_STEPS))
    n_frames = batch_frames(a, b, interps, lab)
    chunked = batch_core(a, b, interps, lab, n_frames, False, 0.25)
    one_pass = batch_core(a, b, interps, lab, n_frames, False, 0.25, chunked=False)
    assert chunked.rotations.shape[:2] == (5, 20)
    for x, y in zip(jax.tree_util.tree_leaves(chunked), jax.tree_util.tree_leaves(one_pass)):
        np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10)
    for i, k in ((0, 0), (4, 19), (2, 7)):
        m = interpolate(a[i], b[i], interps[k])
        ref = synthesize_arrays(m, lab, state_durations(m, lab), n_frames=n_frames)
        np.testing.assert_allclose(chunked.rotations[i, k], ref.rotations, atol=1e-10)
        np.testing.assert_allclose(chunked.speed[i, k], ref.speed, rtol=1e-10)


def test_a_new_bank_of_the_same_shapes_does_not_recompile(banks, monkeypatch):
    a, b = banks
    traces = []

    def counting(*args, **kwargs):
        traces.append(1)  # runs once per trace of the batch core
        return frame_gaussians(*args, **kwargs)

    # the module synthesize_batch reads frame_gaussians from
    from jaxgait.internal import _batch_module as batch_module
    monkeypatch.setattr(batch_module, "frame_gaussians", counting)
    grid = jnp.asarray([0.25, 0.75])  # a grid no other test compiles for
    first = synthesize_batch(a, b, grid, n_steps=5)
    other = eqx.tree_at(lambda m: m.mean, a, a.mean * 1.01)  # other models, the same shapes
    second = synthesize_batch(other, b, grid, n_steps=5, n_frames=first.rotations.shape[2])
    assert len(traces) == 1
    assert not np.allclose(first.rotations, second.rotations)


def test_integer_path_gather_equals_the_one_hot_product(banks):
    # the frame-level Gaussians are gathered by state; the one-hot product is the definition
    m = interpolate(banks[0][1], banks[1][1], 0.3)
    lab = walk_labels(N_STEPS)
    n = 160
    mean, var, ends, _ = frame_gaussians(m, lab, state_durations(m, lab), n_frames=n)
    resp = boundary_responsibilities(ends, n, None)
    chain = m.chain(lab)
    valid = np.asarray(jnp.isfinite(var) & (var != 1.0))  # rows the padding rules left alone
    np.testing.assert_array_equal(np.asarray(mean)[valid], np.asarray(resp @ chain.mean)[valid])
    np.testing.assert_array_equal(np.asarray(var)[valid],
                                  np.asarray(resp @ chain.variance)[valid])


def test_foot_points_equal_the_skeleton_forward_kinematics():
    # the per-entry FK over the feet's chains against the one matrix FK of _kinematics
    skel = procedural_skeleton(1.0)
    rot = jax.random.normal(jax.random.key(3), (30, skel.n_joints, 3)) * 0.8
    rot = rot.at[4].set(0.0).at[5, :, 1].set(1e-8)  # the identity and the small-angle series
    feet = foot_joints(skel.names, skel.parents, skel.end_site_parents)
    pts = foot_points(skel.parents, skel.offsets, skel.end_site_parents, skel.end_site_offsets,
                      rot, feet)
    zeros = jnp.zeros((30, 3))
    rot_w, pos_w = world_transforms(tuple(skel.parents), jnp.asarray(skel.offsets), zeros, rot)
    rest_r, rest_p = world_transforms(tuple(skel.parents), jnp.asarray(skel.offsets),
                                      zeros[:1], jnp.zeros_like(rot[:1]))
    es = jnp.asarray(skel.end_site_offsets)
    for f, (ankle, toe, tip) in enumerate(feet):
        par = skel.end_site_parents[tip]
        tip_p = pos_w[:, par] + rot_w[:, par] @ es[tip]
        rest_tip = rest_p[0, par] + rest_r[0, par] @ es[tip]
        h = rest_p[0, ankle, 1] - min(rest_p[0, toe, 1], rest_tip[1])
        heel = pos_w[:, ankle] + rot_w[:, ankle] @ jnp.asarray([0.0, -h, 0.0])
        np.testing.assert_allclose(pts[:, f, 0], heel, atol=1e-12)
        np.testing.assert_allclose(pts[:, f, 1], pos_w[:, toe], atol=1e-12)
        np.testing.assert_allclose(pts[:, f, 2], tip_p, atol=1e-12)


def test_batch_checks_its_banks(banks):
    a, b = banks
    with pytest.raises(ShapeError):
        synthesize_batch(a, b[0], jnp.asarray(INTERPS))
    with pytest.raises(ShapeError):
        synthesize_batch(a, b, jnp.ones((2, 2)))


def test_loop_over_subjects_does_not_recompile(banks):
    a, b = banks
    lab = walk_labels(N_STEPS)

    traces = []

    @eqx.debug.assert_max_traces(max_traces=1)
    def one(m):
        traces.append(1)  # a Python side effect: runs once per trace
        return synthesize_arrays(m, lab, state_durations(m, lab), n_frames=160).speed

    fn = eqx.filter_jit(one)
    speeds = [float(fn(interpolate(a[i], b[i], 0.5))) for i in range(3)]
    assert np.all(np.isfinite(speeds))
    assert len(traces) == 1  # traced, and only once for the three subjects


_SHARDED = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh
    from test_batch import _bank
    from jaxgait import synthesize_batch
    assert len(jax.devices()) == 4, jax.devices()
    a, b = _bank("slow", 3), _bank("fast", 3)
    grid = jnp.asarray({interps!r})
    single = synthesize_batch(a, b, grid, n_steps={n_steps})
    mesh = Mesh(np.array(jax.devices()), ("models",))
    sharded = synthesize_batch(a, b, grid, n_steps={n_steps}, mesh=mesh)
    for name in ("rotations", "root_positions", "speed", "n_valid"):
        x, y = np.asarray(getattr(single, name)), np.asarray(getattr(sharded, name))
        assert x.shape == y.shape, (name, x.shape, y.shape)
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    print("SHARDED_OK", len(sharded.rotations.sharding.device_set))
    """
)


@pytest.mark.slow
def test_sharded_batch_equals_one_device():
    tests = str(Path(__file__).resolve().parent)
    code = _SHARDED.format(tests=tests, interps=INTERPS, n_steps=N_STEPS)
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(Path(tests).parent), env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "SHARDED_OK" in proc.stdout
