"""Synthesis: labels, durations, padding invariance, relaxation limit, variability, and the
synthetic-database claims of issue 6 (speed vs interp, step durations, slip, DTW closeness,
joint limits)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _synthesis_fixtures import (
    HELD_OUT_TAKE,
    SUBJECTS,
    TRAIN_TAKES,
    synthetic_set,
)

from jaxgait import (
    STEP_MODELS,
    Motion,
    count_limit_violations,
    integer_durations,
    interpolate,
    learn_joint_limits,
    measure_slip,
    state_durations,
    step_durations,
    synthesize,
    synthesize_arrays,
    synthesize_batch,
    walk_labels,
    walking_speed,
)
from jaxgait.errors import ConfigurationError

GRID = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
N_STEPS = 6
PAD = 256  # every 6-step walk of the test models fits: one compilation


@pytest.fixture(scope="module")
def data():
    return synthetic_set()


@pytest.fixture(scope="module")
def grid_walks(data):
    """All 4 subjects x 7 interp values (slow -> fast) in one batched call."""
    out = synthesize_batch(data.bank("slow"), data.bank("fast"), jnp.asarray(GRID),
                           n_steps=N_STEPS)
    return jax.tree_util.tree_map(np.asarray, out)


def _walk_motion(data, out, i, k):
    n = int(out.n_valid[i, k])
    skel = data.skeleton[SUBJECTS[i]]
    motion = Motion(skel, 30.0, out.root_positions[i, k, :n], out.rotations[i, k, :n])
    b = np.concatenate([[0], np.round(out.step_ends[i, k]).astype(int)])
    return motion, b


def test_walk_labels():
    names = [STEP_MODELS[i] for i in walk_labels(5, "right")]
    assert names == ["start_right", "left", "right", "left", "stop_right"]
    names = [STEP_MODELS[i] for i in walk_labels(2)]
    assert names == ["start_left", "stop_right"]
    with pytest.raises(ConfigurationError):
        walk_labels(1)
    with pytest.raises(ConfigurationError):
        walk_labels(4, "middle")


def test_untrained_start_and_stop_are_named_in_the_warning(data):
    """A model trained without start_left and stop_* steps walks on its trained step models and
    says which ones it left out, and how to use the start step it has."""
    from jaxgait.internal import model_walk_labels

    # the warning is said once per process and trained set; the Bandai-Namco models of
    # test_realdata (trained: start_right, left, right) may have said it in this worker, so
    # this set is listed in an order no trained model has
    model = data.models[(SUBJECTS[0], "slow")].replace(
        trained_steps=("right", "start_right", "left"))
    with pytest.warns(UserWarning) as caught:
        labels = model_walk_labels(model, 4, "left")
    assert [model.step_names[i] for i in labels] == ["left", "right", "left", "right"]
    text = str(caught[-1].message)
    assert "no trained start_left or stop_right step model" in text, text
    assert "first_foot='right' starts with the trained start_right" in text, text
    with pytest.warns(UserWarning, match="no trained stop_left step model"):
        labels = model_walk_labels(model, 4, "right")  # its start step: the stop is missing
    assert [model.step_names[i] for i in labels] == ["start_right", "left", "right", "left"]


def test_rate_control_hits_the_target_length(data):
    model = data.models[(0, "slow")]
    lab = walk_labels(N_STEPS)
    m = np.asarray(state_durations(model, lab))
    d = np.asarray(state_durations(model, lab, rule="rate", total_frames=150.0))
    np.testing.assert_allclose(d.sum(), 150.0, rtol=1e-10)
    # HTS rule: d - m is proportional to the duration variances
    v = np.asarray(model.chain(lab).duration_variance)
    rho = (d - m) / v
    np.testing.assert_allclose(rho, rho[0], rtol=1e-9)
    f = np.asarray(state_durations(model, lab, rule="rate", speed_factor=2.0))
    np.testing.assert_allclose(f.sum(), m.sum() / 2.0, rtol=1e-10)
    with pytest.raises(ConfigurationError):
        state_durations(model, lab, rule="rate")
    walk = synthesize(model, n_steps=N_STEPS, durations="rate", total_frames=150.0,
                           pad_to=PAD)
    assert abs(walk.motion.n_frames - 150) <= len(lab) * model.n_states / 2


def test_padding_never_changes_the_walk(data):
    model = data.models[(1, "fast")]
    lab = walk_labels(N_STEPS)
    d = state_durations(model, lab)
    n = int(jnp.sum(integer_durations(d)))
    exact = synthesize_arrays(model, lab, d, n_frames=n)
    padded = synthesize_arrays(model, lab, d, n_frames=PAD)
    np.testing.assert_allclose(padded.rotations[:n], exact.rotations, atol=1e-9)
    np.testing.assert_allclose(padded.root_positions[:n], exact.root_positions, atol=1e-9)
    np.testing.assert_allclose(padded.rotations[n:], np.broadcast_to(
        exact.rotations[-1], padded.rotations[n:].shape), atol=1e-12)
    np.testing.assert_allclose(padded.speed, exact.speed, rtol=1e-9)
    with pytest.raises(Exception, match="shorter than the walk"):
        jax.block_until_ready(synthesize_arrays(model, lab, 3.0 * d, n_frames=PAD).rotations)


def test_walks_at_many_interps_share_a_few_compilations(data):
    """``synthesize`` pads a walk to a bucket of frames (a power of two up to 1024), so the
    README's loop, one walk per interp, compiles the synthesis core at most twice for the
    seven interps of -1 .. 2 (walks of many lengths), where padding to a multiple of 32 frames
    compiled it once per length bucket of 32 (six times in ``jaxgait demo --small``, 2.3 s
    each). The padding leaves the walk as it is (the test above); the walk's own frame count
    is the sum of its whole-frame durations."""
    slow, fast = data.models[(2, "slow")], data.models[(2, "fast")]
    cache = synthesize_arrays._cached._cache_size
    before = cache()
    lengths = set()
    for t in GRID:
        walk = synthesize(interpolate(slow, fast, t), n_steps=N_STEPS + 2)
        assert walk.motion.n_frames == int(np.sum(integer_durations(walk.durations)))
        lengths.add(walk.motion.n_frames)
    buckets_of_32 = {-(-n // 32) for n in lengths}
    assert len(buckets_of_32) >= 4, sorted(lengths)  # many lengths ...
    assert cache() - before <= 2, (sorted(lengths), cache() - before)  # ... few compilations


def test_relaxed_path_tends_to_the_integer_path(data):
    model = data.models[(1, "fast")]
    lab = walk_labels(N_STEPS)
    d = integer_durations(state_durations(model, lab)).astype(jnp.float64)
    n = int(jnp.sum(d))
    hard = synthesize_arrays(model, lab, d, n_frames=n)
    soft = synthesize_arrays(model, lab, d, n_frames=n, relaxed=True, temperature=1e-3)
    np.testing.assert_allclose(soft.rotations, hard.rotations, atol=1e-6)
    np.testing.assert_allclose(soft.speed, hard.speed, rtol=1e-6)


def test_synthesize_returns_a_motion_on_the_model_skeleton(data):
    model = data.models[(2, "slow")]
    walk = synthesize(model, n_steps=N_STEPS, pad_to=PAD)
    motion = walk.motion
    assert isinstance(motion, Motion)
    assert motion.skeleton == data.skeleton[2]
    assert motion.n_frames == int(np.sum(integer_durations(walk.durations)))
    assert walk.labels == ("start_left", "right", "left", "right", "left", "stop_right")
    assert walk.boundaries[0] == 0 and walk.boundaries[-1] == motion.n_frames
    assert np.all(np.isfinite(motion.rotations)) and np.all(np.isfinite(motion.root_positions))
    # walks along +Z from the origin, standing on the ground
    np.testing.assert_allclose(motion.root_positions[0, [0, 2]], 0.0, atol=1e-12)
    assert motion.root_positions[-1, 2] > 2.0
    assert abs(motion.root_positions[-1, 0]) < 0.1 * motion.root_positions[-1, 2]
    feet_y = motion.positions()[:, [12, 13, 16, 17], 1]
    assert feet_y.min() > -0.02
    # the host speed (numpy, from the Motion) agrees with the jitted one
    np.testing.assert_allclose(walking_speed(motion, walk.boundaries), walk.speed, rtol=1e-6)
    np.testing.assert_allclose(synthesize(model, n_steps=N_STEPS, pad_to=PAD).rotations,
                               motion.rotations)


def test_float32_models_give_float32_walks(data):
    model = jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float32) if isinstance(x, jax.Array) else x,
        data.models[(0, "slow")])
    lab = walk_labels(N_STEPS)
    d = state_durations(model, lab)
    out = synthesize_arrays(model, lab, d, n_frames=PAD)
    assert out.rotations.dtype == jnp.float32 and out.root_positions.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(out.rotations)))


def test_sampled_walks_vary_and_are_reproducible(data):
    model = data.models[(3, "slow")]
    a = synthesize(model, n_steps=N_STEPS, key=jax.random.key(1), pad_to=PAD)
    b = synthesize(model, n_steps=N_STEPS, key=jax.random.key(1), pad_to=PAD)
    c = synthesize(model, n_steps=N_STEPS, key=jax.random.key(2), pad_to=PAD)
    np.testing.assert_array_equal(a.rotations, b.rotations)
    assert a.n_frames != c.n_frames or not np.allclose(a.rotations, c.rotations)
    # statistical: the trajectory noise has mean zero, so the average of sampled trajectories
    # (fixed durations) approaches the mean trajectory at rate 1/sqrt(n)
    lab = walk_labels(N_STEPS)
    d = state_durations(model, lab)
    n = PAD
    mean = synthesize_arrays(model, lab, d, n_frames=n).rotations
    keys = jax.random.split(jax.random.key(3), 16)
    samples = [synthesize_arrays(model, lab, d, n_frames=n, key=k).rotations for k in keys]
    dev1 = float(jnp.sqrt(jnp.mean((samples[0] - mean) ** 2)))
    dev16 = float(jnp.sqrt(jnp.mean((jnp.mean(jnp.stack(samples), 0) - mean) ** 2)))
    assert dev1 > 1e-3
    assert dev16 < 0.5 * dev1  # 1/sqrt(16) = 0.25 expected
    # repeated steps of one sampled walk differ (variability), mean walks repeat exactly-ish
    s = samples[0]
    ends = np.asarray(integer_durations(d)).cumsum()[4::5]
    # steps 1 and 3 are the same step model with the same (mean) durations: equal lengths
    assert ends[4] - ends[3] == ends[2] - ends[1], ends
    assert float(jnp.max(jnp.abs(s[ends[1]:ends[2]] - s[ends[3]:ends[4]]))) > 1e-2


# ----------------------------------------------------------------- synthetic-database claims
def test_speed_is_monotone_and_matches_the_recorded_speeds(data, grid_walks):
    for i, s in enumerate(SUBJECTS):
        speeds = []
        for k in range(len(GRID)):
            motion, b = _walk_motion(data, grid_walks, i, k)
            assert np.all(np.isfinite(motion.rotations))
            assert np.all(np.isfinite(motion.root_positions))
            speeds.append(walking_speed(motion, b))
        assert np.all(np.diff(speeds) > 0), (s, speeds)
        for style, t in (("slow", 0), ("fast", 1)):
            rec = np.mean([walking_speed(m, st) for m, st in
                           [data.takes[(s, style)][k] for k in TRAIN_TAKES]])
            got = speeds[GRID.index(float(t))]
            assert abs(got - rec) < 0.10 * rec, (s, style, got, rec)


def test_step_durations_shrink_from_slow_to_fast(data, grid_walks):
    for i in range(len(SUBJECTS)):
        steady = []
        for k in range(len(GRID)):
            _, b = _walk_motion(data, grid_walks, i, k)
            steady.append(step_durations(b, 30.0)[1:-1].mean())
        assert np.all(np.diff(steady) <= 1e-9), steady
        assert steady[0] > steady[-1]


def test_stance_foot_does_not_slip(data, grid_walks):
    worst = 0.0
    for i in range(len(SUBJECTS)):
        for k in range(len(GRID)):
            motion, b = _walk_motion(data, grid_walks, i, k)
            labels = [STEP_MODELS[j] for j in walk_labels(N_STEPS)]
            slip = measure_slip(motion, b, labels)
            worst = max(worst, float(slip.max()))
    assert worst < 0.01, worst


def _dtw(a: np.ndarray, b: np.ndarray) -> float:
    """Dynamic time warping distance (Euclidean frame cost), divided by the path length."""
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    n, m = cost.shape
    acc = np.full((n + 1, m + 1), np.inf)
    steps = np.zeros((n + 1, m + 1))
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            prev = [(acc[i - 1, j - 1], steps[i - 1, j - 1]), (acc[i - 1, j], steps[i - 1, j]),
                    (acc[i, j - 1], steps[i, j - 1])]
            best = min(prev, key=lambda x: x[0])
            acc[i, j] = cost[i - 1, j - 1] + best[0]
            steps[i, j] = best[1] + 1
    return float(acc[n, m] / steps[n, m])


def _walk_take_distance(motion, b, labels, take_motion, take_steps) -> float:
    """Mean over the walk's steady steps of the DTW distance to the take's steps of that label."""
    rot = motion.rotations.reshape(motion.n_frames, -1)
    trot = take_motion.rotations.reshape(take_motion.n_frames, -1)
    tb, tl = take_steps.boundaries, take_steps.labels
    out = []
    for i in range(1, len(b) - 2):
        mine = rot[b[i]:b[i + 1]]
        theirs = [trot[tb[j]:tb[j + 1]] for j in range(1, len(tb) - 2) if tl[j] == labels[i]]
        out.append(np.mean([_dtw(mine, x) for x in theirs]))
    return float(np.mean(out))


def test_synthesized_walks_are_closest_to_their_own_speed(data, grid_walks):
    labels = [STEP_MODELS[j] for j in walk_labels(N_STEPS)]
    for i, s in enumerate(SUBJECTS):
        held = {st: data.takes[(s, st)][2] for st in ("slow", "fast")}
        assert HELD_OUT_TAKE == 2
        for style, t in (("slow", 0.0), ("fast", 1.0)):
            motion, b = _walk_motion(data, grid_walks, i, GRID.index(t))
            d_same = _walk_take_distance(motion, b, labels, *held[style])
            other = "fast" if style == "slow" else "slow"
            d_other = _walk_take_distance(motion, b, labels, *held[other])
            assert d_same < d_other, (s, style, d_same, d_other)


def test_joint_limits_remove_impossible_poses(data):
    s = 1
    train = [data.takes[(s, st)][k][0].rotations for st in ("slow", "fast") for k in TRAIN_TAKES]
    limits = learn_joint_limits(train, margin=0.05)
    model = interpolate(data.models[(s, "slow")], data.models[(s, "fast")], 3.0)
    free = synthesize(model, n_steps=N_STEPS, pad_to=PAD)
    held = synthesize(model, n_steps=N_STEPS, limits=limits, pad_to=PAD)
    n_free = int(count_limit_violations(free.rotations, limits))
    n_held = int(count_limit_violations(held.rotations, limits))
    assert n_free > 0 and n_held == 0, (n_free, n_held)
    # recorded walks themselves respect the limits they were learnt from
    assert all(int(count_limit_violations(r, limits)) == 0 for r in train)
    # inside the recorded range the limits change nothing
    inside = synthesize(data.models[(s, "slow")], n_steps=N_STEPS, pad_to=PAD)
    inside_l = synthesize(data.models[(s, "slow")], n_steps=N_STEPS, limits=limits, pad_to=PAD)
    assert int(count_limit_violations(inside.rotations, limits)) == 0
    np.testing.assert_allclose(inside.rotations, inside_l.rotations)
