"""Foot contacts and step segmentation: hand-made contacts, the synthetic walker's ground truth
(engineer C's walker, built independently), and heel-strike counts read off foot-height plots of
real takes."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from _bandai_cache import read_cached
from conftest import BANDAI

import jaxgait
from jaxgait import (
    STEP_MODELS,
    Motion,
    Skeleton,
    StepSegmentation,
    detect_steps,
    find_feet,
    foot_contacts,
    heel_strikes,
)
from jaxgait.errors import ConfigurationError, ShapeError, TrainingDataError


def _still_motion(n_frames, speed=0.0, fps=30.0):
    skel = Skeleton(
        ["Hips", "LeftFoot", "RightFoot"], [-1, 0, 0],
        [[0, 0, 0], [0.1, -0.9, 0], [-0.1, -0.9, 0]],
    )
    root = np.zeros((n_frames, 3))
    root[:, 1] = 0.9
    root[:, 2] = np.arange(n_frames) * speed / fps
    return Motion(skel, fps, root, np.zeros((n_frames, 3, 3)))


def _contacts(n, runs):
    c = np.zeros((n, 2), bool)
    for foot, a, b in runs:
        c[a:b, foot] = True
    return c


def test_heel_strikes_are_contact_onsets():
    c = _contacts(30, [(0, 0, 10), (1, 5, 15), (0, 12, 20), (1, 20, 30), (0, 25, 30)])
    t, foot = heel_strikes(c)
    assert t.tolist() == [5, 12, 20, 25]  # the run at frame 0 is no strike
    assert foot.tolist() == [1, 0, 1, 0]


def test_standing_start_and_end_give_start_and_stop_steps():
    n = 100
    # both feet down until 20; right swings (20-35), left (40-55), right (60-75) lands beside.
    c = _contacts(n, [(0, 0, 40), (1, 0, 20), (1, 35, 60), (0, 55, n), (1, 75, n)])
    steps = detect_steps(_still_motion(n), contacts=c)
    # strikes: right 35, left 55, right 75 -> [0, 35, 55, 100]
    assert steps.boundaries.tolist() == [0, 35, 55, n]
    assert steps.labels == ("start_right", "left", "stop_right")
    assert steps.label_indices.tolist() == [1, 2, 5]
    np.testing.assert_array_equal(steps.contacts, c)
    assert steps.durations.tolist() == [35, 20, 45]


def test_walking_start_and_end_give_cyclic_steps_only():
    n = 60
    # Walking at 1.2 m/s: the left foot is in the air at frame 0.
    c = _contacts(n, [(1, 0, 14), (0, 8, 30), (1, 24, 45), (0, 40, 58)])
    steps = detect_steps(_still_motion(n, speed=1.2), contacts=c)
    assert steps.boundaries.tolist() == [8, 24, 40]  # begins at hs_1, ends at hs_n
    assert steps.labels == ("right", "left")
    # Both feet down at frame 0 but the body moves: still a walking start (double support).
    c2 = c.copy()
    c2[0:3, 0] = True
    steps2 = detect_steps(_still_motion(n, speed=1.2), contacts=c2)
    assert steps2.labels[0] in ("left", "right")


def test_walking_start_standing_end():
    n = 80
    c = _contacts(n, [(1, 0, 14), (0, 8, 30), (1, 24, n), (0, 40, n)])
    root_speed = np.r_[np.full(50, 1.2), np.zeros(30)]
    motion = _still_motion(n)
    root = motion.root_positions.copy()
    root[:, 2] = np.cumsum(root_speed) / 30.0
    motion = Motion(motion.skeleton, 30.0, root, motion.rotations)
    steps = detect_steps(motion, contacts=c)
    assert steps.boundaries.tolist() == [8, 24, n]
    assert steps.labels == ("right", "stop_left")


def test_bad_strike_sequences_raise():
    n = 60
    same_foot = _contacts(n, [(1, 0, n), (0, 0, 10), (0, 20, 30), (0, 40, 50)])
    with pytest.raises(TrainingDataError, match="left foot strikes at frames 20 and 40"):
        detect_steps(_still_motion(n), contacts=same_foot)
    one = _contacts(n, [(1, 0, n), (0, 0, 10), (0, 30, n)])
    with pytest.raises(TrainingDataError, match="no complete step"):
        detect_steps(_still_motion(n), contacts=one)
    with pytest.raises(ShapeError, match=r"\(60, 2\)"):
        detect_steps(_still_motion(n), contacts=np.zeros((59, 2), bool))


def test_step_segmentation_validates():
    c = np.zeros((10, 2), bool)
    with pytest.raises(ShapeError, match="increasing"):
        StepSegmentation(np.array([0, 5, 5]), ("left", "right"), c)
    with pytest.raises(ConfigurationError, match="hop"):
        StepSegmentation(np.array([0, 5]), ("hop",), c)
    with pytest.raises(ShapeError, match="labels"):
        StepSegmentation(np.array([0, 5, 9]), ("left",), c)
    s = StepSegmentation(np.array([2, 5, 9]), ("left", "stop_right"), c)
    assert [STEP_MODELS[i] for i in s.label_indices] == ["left", "stop_right"]


@pytest.mark.parametrize(
    "names, parents, left, right",
    [
        (["Hips", "UpperLeg_L", "Foot_L", "Toes_L", "Foot_R", "Toes_R"], [-1, 0, 1, 2, 0, 4],
         ("Foot_L", "Toes_L"), ("Foot_R", "Toes_R")),
        (["Hips", "LeftUpLeg", "LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"],
         [-1, 0, 1, 2, 0, 4], ("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase")),
        (["pelvis", "l_ankle", "r_ankle", "lToe", "rToe", "leftHand"], [-1, 0, 0, 1, 2, 0],
         ("l_ankle", "lToe"), ("r_ankle", "rToe")),
        # a toe that does not hang from the foot is not its toe (the naming table of
        # tests/test_feet.py covers the conventions)
        (["pelvis", "l_ankle", "r_ankle", "lToe", "rToe"], [-1, 0, 0, 0, 0],
         ("l_ankle",), ("r_ankle",)),
    ],
)
def test_find_feet_by_name(names, parents, left, right):
    skel = Skeleton(names, parents, np.zeros((len(names), 3)))
    assert find_feet(skel) == (left, right)


def test_find_feet_fails_clearly():
    skel = Skeleton(["Hips", "LeftFoot"], [-1, 0], np.zeros((2, 3)))
    with pytest.raises(ConfigurationError, match="no right foot"):
        find_feet(skel)


# ----------------------------------------------------------------------------------------------
# The synthetic walker: true heel strikes are known (foot becomes stationary on the ground).


@pytest.mark.parametrize("style", ["slow", "normal", "fast"])
def test_recovers_synthetic_ground_truth(style):
    for take in range(2):
        motion, truth = jaxgait.synthetic_take(take, style, take=take, key=jax.random.key(7))
        steps = detect_steps(motion)
        assert steps.labels == truth.labels
        assert np.max(np.abs(steps.boundaries - truth.boundaries)) <= 2
        assert np.mean(foot_contacts(motion) == truth.contacts) > 0.9


# ----------------------------------------------------------------------------------------------
# Real takes. Heel-strike counts established by looking at plots of foot-joint heights and speeds
# (left and right, Foot and Toes joints): each swing bump followed by a landing counts as one
# strike. Takes are cut mid-walk by the dataset authors: all but dataset-2 normal_001 start
# walking, and all end walking.

COUNTED = {
    # file: (heel strikes, first label, last label)
    "dataset-2/dataset-2_walk_normal_001.bvh": (15, "start_right", "right"),  # standing start
    "dataset-2/dataset-2_walk_elderly_001.bvh": (26, "left", "left"),
    "dataset-2/dataset-2_walk_active_001.bvh": (14, "left", "left"),
    "dataset-1/dataset-1_walk_sad_002.bvh": (14, "right", "right"),
    "dataset-1/dataset-1_walk_normal_002.bvh": (2, "left", "left"),  # the 31-frame take
}


@pytest.mark.realdata
@pytest.mark.parametrize("name", sorted(COUNTED))
def test_real_takes_match_counted_strikes(name, bandai_dir):
    motion = read_cached(bandai_dir / name)
    steps = detect_steps(motion)
    n_strikes, first, last = COUNTED[name]
    standing_start = first.startswith("start_")
    assert steps.n_steps == (n_strikes if standing_start else n_strikes - 1)
    assert steps.labels[0] == first and steps.labels[-1] == last


ALL = sorted(BANDAI.glob("*/*.bvh")) if BANDAI.is_dir() else []
# Outside 0.3-1.0 s, checked on the plots: an elderly take stumbles near frame 300 (one 8-frame
# step); the sad take walks at 0.37 m/s (steps up to 1.13 s).
DURATION_EXCEPTIONS = {"dataset-2_walk_elderly_008.bvh": (0.25, 1.0),
                       "dataset-1_walk_sad_002.bvh": (0.3, 1.2)}


@pytest.mark.realdata
def test_every_real_take_alternates_with_plausible_durations(bandai_dir):
    for path in ALL:
        motion = read_cached(path)
        steps = detect_steps(motion)
        feet = [lab.split("_")[-1] for lab in steps.labels]
        assert all(a != b for a, b in zip(feet, feet[1:])), (path.name, steps.labels)
        lo, hi = DURATION_EXCEPTIONS.get(path.name, (0.3, 1.0))
        cyclic = steps.durations[[lab in ("left", "right") for lab in steps.labels]] / motion.fps
        assert cyclic.size >= 1
        assert lo <= cyclic.min() and cyclic.max() <= hi, (path.name, cyclic)
        assert not any(lab.startswith("stop_") for lab in steps.labels)  # all end walking
