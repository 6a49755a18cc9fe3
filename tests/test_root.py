"""Root trajectory from foot contacts: against the synthetic walker's own root (which holds the
stance foot's contact point fixed by construction), soft/hard stance weights, slip oracle."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgait import foot_joints, measure_slip, root_trajectory, stance_foot_slip, synthetic_take
from jaxgait.errors import ConfigurationError, ShapeError
from jaxgait.internal import boundary_responsibilities, foot_points, stance_from_boundaries


@pytest.fixture(scope="module")
def takes():
    return {st: synthetic_take(1, st, key=jax.random.key(3), n_steps=7) for st in ("slow", "fast")}


def _rebuild(motion, steps):
    sk = motion.skeleton
    feet = foot_joints(sk.names, sk.parents, sk.end_site_parents)

    @jax.jit
    def rebuild(rotations, ends, swing):
        pts = foot_points(sk.parents, sk.offsets, sk.end_site_parents, sk.end_site_offsets,
                          rotations, feet)
        return root_trajectory(pts, stance_from_boundaries(ends, swing, rotations.shape[0]))

    swing = jnp.asarray([lab.endswith("left") for lab in steps.labels])
    return np.asarray(rebuild(jnp.asarray(motion.rotations),
                              jnp.asarray(steps.boundaries[1:], jnp.float64), swing))


@pytest.mark.parametrize("style", ["slow", "fast"])
def test_root_matches_the_synthetic_walkers_root(takes, style):
    motion, steps = takes[style]
    root = _rebuild(motion, steps)
    truth = motion.root_positions - motion.root_positions[0] * np.array([1.0, 0.0, 1.0])
    assert truth[-1, 2] > 3.0  # a real walk, metres along +Z
    # horizontal: within 1 cm everywhere over the whole 3-5 m walk (no drift). The walker holds
    # its stance foot on a heel/toe rocker, the rebuild on a soft minimum of heel, toe and tip
    # points, so the two contact models differ by a few millimetres per step hand-over.
    assert np.max(np.abs(root[:, [0, 2]] - truth[:, [0, 2]])) < 0.01
    # vertical: the lowest foot point is on the ground, as in the walker (soft-min: < 2 mm)
    assert np.max(np.abs(root[:, 1] - truth[:, 1])) < 0.002


def test_the_walkers_stance_feet_do_not_slip(takes):
    for motion, steps in takes.values():
        assert measure_slip(motion, steps.boundaries, steps.labels).max() < 0.003


def test_foot_joint_names():
    names = ("joint_Root", "Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
             "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
    parents = (-1, 0, 1, 2, 3, 4, 1, 6, 7, 8)
    assert foot_joints(names, parents, (5, 9)) == ((4, 5, 0), (8, 9, 1))
    synth = ("Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")
    assert foot_joints(synth, (-1, 0, 1, 2, 0, 4, 5), ()) == ((3, None, None), (6, None, None))
    with pytest.raises(ConfigurationError, match="no left foot.*'Hips', 'Spine'.*feet="):
        foot_joints(("Hips", "Spine"), (-1, 0), ())
    # the Character Creator rig of issue 11 (a leaf share bone beside the real toe)
    cc = ("CC_Base_Hip", "CC_Base_L_Thigh", "CC_Base_L_Foot", "CC_Base_L_ToeBaseShareBone",
          "CC_Base_L_ToeBase", "CC_Base_L_BigToe1", "CC_Base_R_Thigh", "CC_Base_R_Foot",
          "CC_Base_R_ToeBase")
    assert foot_joints(cc, (-1, 0, 1, 2, 2, 4, 0, 6, 7), (3, 5)) == ((2, 4, None), (7, 8, None))
    assert foot_joints(names, parents, (5, 9), feet=("Foot_L", "Foot_R")) == ((4, 5, 0),
                                                                              (8, 9, 1))


def test_boundary_responsibilities_hard_and_soft():
    ends = jnp.asarray([3.0, 5.0, 9.0])
    hard = np.asarray(boundary_responsibilities(ends, 12, None))
    expected = np.zeros((12, 3))
    expected[:3, 0] = 1
    expected[3:5, 1] = 1
    expected[5:, 2] = 1  # the last segment is open ended
    np.testing.assert_array_equal(hard, expected)
    for tau in (0.05, 0.5, 2.0):
        soft = np.asarray(boundary_responsibilities(ends, 12, tau))
        np.testing.assert_allclose(soft.sum(1), 1.0, atol=1e-12)
        assert np.all(soft >= -1e-12)
    np.testing.assert_allclose(boundary_responsibilities(ends, 12, 1e-3), hard, atol=1e-12)


def test_stance_switches_at_the_heel_strike():
    swing_left = jnp.asarray([True, False, True])
    stance = np.asarray(stance_from_boundaries(jnp.asarray([4.0, 8.0, 12.0]), swing_left, 12))
    # step 0 (left swings): right foot in stance for intervals [0,1) .. [3,4)
    np.testing.assert_array_equal(stance[:4], [[0, 1]] * 4)
    np.testing.assert_array_equal(stance[4:8], [[1, 0]] * 4)
    np.testing.assert_array_equal(stance[8:], [[0, 1]] * 4)


def test_slip_oracle_measures_a_skating_foot():
    n = 11
    pts = np.zeros((n, 2, 3, 3))
    pts[:, 0, :, 1] = [0.0, 0.02, 0.03]  # left heel on the ground
    pts[:, 1, :, 1] = 0.2  # right foot in the air
    pts[:, 0, :, 2] = np.linspace(0, 0.05, n)[:, None]  # left foot skates 5 cm forward
    slip = stance_foot_slip(pts, np.array([0, n - 1]), np.array([False]))
    np.testing.assert_allclose(slip, [0.05], atol=1e-12)
    # the same motion while the left foot swings does not count as slip of the stance foot
    assert stance_foot_slip(pts, np.array([0, n - 1]), np.array([True]))[0] == 0.0


def test_root_trajectory_shapes():
    with pytest.raises(ShapeError):
        root_trajectory(jnp.zeros((5, 2, 3, 3)), jnp.zeros((4, 2)))
