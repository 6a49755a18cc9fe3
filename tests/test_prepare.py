"""Take conversion (issue 11): rig-independent features, slicing, heading, durations, step models.

Oracles: the rig variants of tests/_rigs.py are built with scipy and their own forward
kinematics (not jaxgait.motion._rig); brute-force sums for the duration pmf; the straight take for
the curved one.
"""

from __future__ import annotations

from collections import namedtuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _rigs import bones_along_x, curved_walk, dummy_root, rename, with_fingers, with_tpose

import jaxgait
from jaxgait import common_joint_set, duration_pmf_mean, walk_labels
from jaxgait.internal import (
    change_frames,
    convert_take,
    fit_reference_frames,
    heading_per_stride,
    prepared_matrices,
    to_source,
)


@pytest.fixture(scope="module")
def take():
    subject = jaxgait.synthetic_subject(0, key=jax.random.key(0))
    return jaxgait.synthetic_take(subject, "normal", key=jax.random.key(1))


def _features(motion, steps, names=None):
    names = motion.skeleton.names if names is None else names
    m = motion.select_joints(names) if motion.skeleton.names != tuple(names) else motion
    mats, _ = prepared_matrices(m, steps.boundaries)
    frames = fit_reference_frames(m.skeleton, [mats])
    return convert_take(m, steps.boundaries, frames, names)


def test_aligned_features_do_not_depend_on_the_rigs_joint_frames(take):
    motion, steps = take
    ref, b, skel = _features(motion, steps)
    for seed in (0, 3):
        x_rig = bones_along_x(motion, seed=seed)
        # the variant really is a rig near the branch cut
        assert np.percentile(np.linalg.norm(x_rig.rotations, axis=-1), 50) > 2.5
        got, b2, skel2 = _features(x_rig, steps)
        np.testing.assert_allclose(got, ref, atol=1e-9)
        np.testing.assert_array_equal(b2, b)
        np.testing.assert_allclose(skel2.offsets, skel.offsets, atol=1e-12)


def test_aligned_features_stay_away_from_pi_on_a_rig_near_pi(take):
    motion, steps = take
    static, _, _ = _features(bones_along_x(motion, seed=1), steps)
    angles = np.linalg.norm(static.reshape(static.shape[0], -1, 3), axis=-1)
    assert np.percentile(angles, 99.9) < 2.5
    assert angles.max() < 0.9 * np.pi


def test_to_source_undoes_the_alignment_and_keeps_positions(take):
    motion, steps = take
    x_rig = bones_along_x(motion, seed=2)
    mats, _ = prepared_matrices(x_rig, steps.boundaries, heading=False)
    aligned = change_frames(x_rig, fit_reference_frames(x_rig.skeleton, [mats]))
    np.testing.assert_allclose(aligned.positions(), x_rig.positions(), atol=1e-9)
    back = to_source(aligned)
    assert back.skeleton.is_source
    np.testing.assert_allclose(back.skeleton.offsets, x_rig.skeleton.offsets, atol=1e-12)
    rb = jaxgait.expmap_to_matrix(jnp.asarray(back.rotations, jnp.float64))
    rx = jaxgait.expmap_to_matrix(jnp.asarray(x_rig.rotations, jnp.float64))
    with jax.enable_x64(True):
        np.testing.assert_allclose(np.asarray(rb), np.asarray(rx), atol=1e-9)


def _mid_stance_heel_above_sole(motion, steps, **fit):
    """Per mid-stance frame (middle third of each step, the standing foot): the virtual heel's
    height above the foot's lowest toe point (toe joint, toe tip), in the aligned convention."""
    from jaxgait.internal import foot_points

    sk = motion.skeleton
    feet = jaxgait.foot_joints(sk.names, sk.parents, sk.end_site_parents)
    mats, b = prepared_matrices(motion, steps.boundaries)
    if fit:
        fit = {"feet": feet, "steps": [(b, steps.labels)]}
    static, b, ask = convert_take(motion, steps.boundaries,
                                  fit_reference_frames(sk, [mats], **fit), sk.names)
    rot = jnp.asarray(static.reshape(len(static), -1, 3))
    pts = np.asarray(foot_points(ask.parents, ask.offsets, ask.end_site_parents,
                                 ask.end_site_offsets, rot, feet))
    out = []
    for i, lab in enumerate(steps.labels):
        stand = 1 if lab.endswith("left") else 0  # the label names the swinging foot
        n = b[i + 1] - b[i]
        mid = slice(b[i] + n // 3, b[i] + 2 * n // 3)
        out.append(pts[mid, stand, 0, 1] - pts[mid, stand, 1:, 1].min(axis=-1))
    return np.concatenate(out)


def test_the_reference_pose_stands_on_flat_feet(take):
    """The virtual heel (under the ankle at the rest pose's lowest foot point) is only right if
    the rest pose stands on flat feet. With the feet and steps, the reference pose puts each
    foot at its mid-stance world orientation, so at mid-stance, when a walking foot is flat on
    the floor, the heel is level with the toes (the geometric oracle); with the mean pose the
    swing phase pitches the reference foot and the heel sinks ~3 cm below the toes. Same on
    a rig whose bones lie along X (joint frames do not matter)."""
    motion, steps = take
    for m in (motion, bones_along_x(motion, seed=4)):
        flat = _mid_stance_heel_above_sole(m, steps, flat=True)
        mean = _mid_stance_heel_above_sole(m, steps)
        assert abs(np.median(flat)) < 0.003, np.median(flat)
        assert np.median(mean) < -0.02, np.median(mean)  # the defect it removes


def test_takes_are_cut_to_their_steps(take):
    motion, steps = take
    padded = with_tpose(motion)  # a rest-pose frame before the walk
    b = steps.boundaries + 1
    static, b_out, _ = convert_take(padded, b, np.broadcast_to(np.eye(3), (18, 3, 3)),
                                    padded.skeleton.names)
    assert static.shape[0] == b[-1] - b[0]
    np.testing.assert_array_equal(b_out, b - b[0])


def test_common_joint_set_drops_dummy_roots_and_fingers_with_a_report(take):
    motion, _ = take
    plain = rename(motion, "cc")
    extra = rename(dummy_root(with_fingers(motion)), "cc")
    mapping = common_joint_set([plain.skeleton, extra.skeleton], ["plain", "extra"])
    assert mapping.joint_names == plain.skeleton.names  # the 18 locomotion joints
    assert "extra" in mapping.dropped and "plain" not in mapping.dropped
    assert len(mapping.dropped["extra"]) == extra.skeleton.n_joints - 18
    assert "not modelled" in str(mapping)


def test_curved_takes_give_straight_features_and_their_speed_along_the_path(take):
    motion, steps = take
    curved = curved_walk(motion, turn_per_metre=0.6)  # ~0.6 rad per metre: a 1.7 m radius circle
    straight_speed = jaxgait.walking_speed(motion, steps)
    assert jaxgait.walking_speed(curved, steps) == pytest.approx(straight_speed, rel=0.01)
    d = curved.root_positions[steps.boundaries[-2]] - curved.root_positions[steps.boundaries[1]]
    net = np.hypot(d[0], d[2]) * motion.fps / (steps.boundaries[-2] - steps.boundaries[1])
    assert net < 0.9 * straight_speed  # the net displacement would have been wrong
    psi = heading_per_stride(curved.root_positions, steps.boundaries)
    assert psi[-1] - psi[0] > 1.0
    names = motion.skeleton.names
    mats, _ = prepared_matrices(motion, steps.boundaries)
    frames = fit_reference_frames(motion.skeleton, [mats])
    a, _, _ = convert_take(motion, steps.boundaries, frames, names)
    b, _, _ = convert_take(curved, steps.boundaries, frames, names)
    # the root's features differ by the heading left inside a stride (< 3 degrees)
    assert np.abs(a - b)[:, :3].max() < np.deg2rad(3)
    np.testing.assert_allclose(a[:, 3:], b[:, 3:], atol=1e-9)


def test_duration_pmf_mean_is_the_mean_of_the_truncated_discretised_gaussian():
    with jax.enable_x64(True):
        mean = jnp.array([-4.1, 3.0, 12.0, 30.0])
        var = jnp.array([33.8, 1.0, 4.0, 50.0])
        got = np.asarray(duration_pmf_mean(mean, var, 20))
        d = np.arange(1, 21)
        for i in range(4):
            w = np.exp(-0.5 * (d - float(mean[i])) ** 2 / float(var[i]))
            assert got[i] == pytest.approx(np.sum(w * d) / np.sum(w), rel=1e-12)
        assert got[2] == pytest.approx(12.0, abs=1e-4)  # well inside the support: the mean
        assert got[0] > 1.0  # a negative mean parameter still gives a real duration
        np.testing.assert_allclose(duration_pmf_mean(mean, var, None), mean)


def test_walks_use_only_trained_step_models():
    names = jaxgait.STEP_MODELS
    cyclic = [names[i] for i in walk_labels(5, "left", names, ("left", "right"))]
    assert cyclic == ["left", "right", "left", "right", "left"]
    start_only = [names[i] for i in walk_labels(4, "right", names,
                                                ("start_right", "left", "right"))]
    assert start_only == ["start_right", "left", "right", "left"]
    with pytest.raises(jaxgait.ShapeError, match="cyclic"):
        walk_labels(4, "left", names, ("start_left", "stop_right", "left"))


@pytest.mark.parametrize("n_steps", [5, 9])
def test_contact_path_ratio_is_the_root_rebuilt_from_the_stance_feet(n_steps):
    """``contact_path_ratio`` (the recordings' foot slide, hence every model's stride scale):
    its rebuilt path is the root of :func:`jaxgait.root_trajectory` from the take's own foot
    points and one-hot stance of its steps, measured along the path between the steady steps'
    boundaries, and its recorded path the same measure of the recorded root. The function pads
    frames and steps to powers of two (one compilation for many takes); the oracle pads
    nothing. 5 and 9 steps pad to 8 and 16."""
    from jaxgait.internal import contact_path_ratio, foot_points, stance_from_boundaries

    subject = jaxgait.synthetic_subject(1, key=jax.random.key(2))
    motion, steps = jaxgait.synthetic_take(subject, "fast", n_steps=n_steps,
                                           key=jax.random.key(3))
    b = np.asarray(steps.boundaries)
    n = b[-1] - b[0]
    sk = motion.skeleton
    rot = motion.rotations[b[0]:b[-1]]
    recorded, rebuilt = contact_path_ratio(rot.reshape(n, -1), sk, b, steps.labels,
                                           motion.root_positions)

    feet = jaxgait.foot_joints(sk.names, sk.parents, sk.end_site_parents)
    pts = foot_points(sk.parents, jnp.asarray(sk.offsets), sk.end_site_parents,
                      jnp.asarray(sk.end_site_offsets), jnp.asarray(rot), feet)
    swing_left = np.array([lab.endswith("left") for lab in steps.labels])
    root = np.asarray(jaxgait.root_trajectory(
        pts, stance_from_boundaries(jnp.asarray(b[1:] - b[0], jnp.float32), swing_left, n)))

    def path(r, idx):
        d = np.diff(r[idx], axis=0)
        return np.sum(np.hypot(d[:, 0], d[:, 2]))

    inner = b[1:-1] - b[0]
    assert rebuilt > 0.5  # metres: several steady steps
    np.testing.assert_allclose(rebuilt, path(root, inner), rtol=1e-5)
    np.testing.assert_allclose(recorded, path(motion.root_positions[b[0]:b[-1]], inner),
                               rtol=1e-12)


_Key = namedtuple("_Key", "subject style take")
_Take = namedtuple("_Take", "key motion steps")


def test_takes_with_other_joint_frames_are_refused(take):
    """One database of the same walk exported twice, once with the rig's own joint frames and
    once with bones along X (another export's axes): the rotations of the two mean different
    poses, so training refuses them, naming the take and a bone, instead of pooling them."""
    motion, steps = take
    takes = [_Take(_Key("s00", "normal", 0), motion, steps),
             _Take(_Key("s00", "normal", 1), bones_along_x(motion, seed=0), steps)]
    with pytest.raises(jaxgait.TrainingDataError,
                       match=r"take s00/normal/1: bone '\w+' points \d+ degrees away from that "
                             r"of take s00/normal/0"):
        jaxgait.train_average_model(takes, max_iterations=1, progress=False)
    # the same rig twice trains
    same = [_Take(_Key("s00", "normal", k), motion, steps) for k in range(2)]
    model = jaxgait.train_average_model(same, max_iterations=1, progress=False)
    assert model.n_joints == motion.skeleton.n_joints


def test_adapting_takes_with_other_joint_frames_is_refused(take):
    """The same check between a trained model and the takes adapted to it: a take exported with
    bones along X would be converted with the model's joint frames and adapt to wrong poses."""
    from jaxgait.internal import convert_takes

    motion, steps = take
    model = jaxgait.train_average_model([_Take(_Key("s00", "normal", 0), motion, steps)],
                                        max_iterations=1, progress=False)
    other = [_Take(_Key("s01", "fast", 0), bones_along_x(motion, seed=0), steps)]
    with pytest.raises(jaxgait.TrainingDataError,
                       match=r"take s01/fast/0: bone '\w+' points \d+ degrees away from that "
                             r"of the model"):
        convert_takes(other, step_names=model.step_names, model=model)
    same = [_Take(_Key("s01", "fast", 0), motion, steps)]
    (converted,), _, _ = convert_takes(same, step_names=model.step_names, model=model)
    assert converted.static.shape == (steps.boundaries[-1] - steps.boundaries[0],
                                      3 * model.n_joints)

