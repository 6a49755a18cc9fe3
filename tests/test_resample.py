"""Motion.resample and build_database(fps=): takes of different frame rates in one model.

Oracle: scipy's ``Slerp`` (rotations) and ``np.interp`` (root) evaluated at the new frame
times, independently of the library's quaternion code.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

import jaxgait
from jaxgait.errors import ShapeError, TrainingDataError
from jaxgait.internal import as_training_takes


@pytest.fixture(scope="module")
def take60():
    subject = jaxgait.synthetic_subject(0, key=jax.random.key(11))
    return jaxgait.synthetic_take(subject, "normal", take=0, key=jax.random.key(12), fps=60.0)


def _matrices(rotvecs):
    r = np.asarray(rotvecs, np.float64)
    return Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix().reshape(r.shape[:-1] + (3, 3))


@pytest.mark.parametrize("fps", [40.0, 30.0, 24.0, 100.0])
def test_resample_matches_scipy_slerp(take60, fps):
    motion, _ = take60
    out = motion.resample(fps)
    n = motion.n_frames
    times = np.arange(n) / motion.fps
    want_count = int(np.floor((n - 1) * fps / motion.fps + 1e-9)) + 1
    assert out.n_frames == want_count and out.fps == fps
    new_t = np.arange(out.n_frames) / fps
    assert new_t[-1] <= times[-1] + 1e-12
    for c in range(3):
        np.testing.assert_allclose(out.root_positions[:, c],
                                   np.interp(new_t, times, motion.root_positions[:, c]),
                                   atol=1e-12)
    got = _matrices(out.rotations)
    for j in range(motion.skeleton.n_joints):
        want = Slerp(times, Rotation.from_rotvec(motion.rotations[:, j]))(new_t).as_matrix()
        np.testing.assert_allclose(got[:, j], want, atol=1e-9, err_msg=f"joint {j}")
    # continuous exponential maps: no frame-to-frame jump anywhere near 2 pi
    assert np.abs(np.diff(out.rotations, axis=0)).max() < 0.5


def test_integer_ratio_keeps_every_other_frame(take60):
    motion, _ = take60
    out = motion.resample(30)
    np.testing.assert_allclose(out.root_positions, motion.root_positions[::2], atol=1e-12)
    np.testing.assert_allclose(_matrices(out.rotations), _matrices(motion.rotations[::2]),
                               atol=1e-12)
    assert out.length_unit == motion.length_unit and out.skeleton is motion.skeleton


def test_resample_refuses_a_bad_rate(take60):
    motion, _ = take60
    for bad in (0, -30, float("nan")):
        with pytest.raises(ShapeError, match="fps must be a positive number"):
            motion.resample(bad)


def test_database_of_mixed_rates_trains_at_one(take60, tmp_path):
    motion60, steps60 = take60
    subject = jaxgait.synthetic_subject(1, key=jax.random.key(11))
    motion30, _ = jaxgait.synthetic_take(subject, "normal", take=0, key=jax.random.key(13))
    jaxgait.write_bvh(tmp_path / "a60.bvh", motion60)
    jaxgait.write_bvh(tmp_path / "b30.bvh", motion30)
    entries = [(tmp_path / "a60.bvh", "a", "normal"), (tmp_path / "b30.bvh", "b", "normal")]
    jaxgait.build_database(tmp_path / "mixed.h5", entries, progress=False)
    with pytest.raises(TrainingDataError,
                       match=r"runs at 30 fps and the first take at 60 fps.*fps=.*--fps 30"):
        as_training_takes(tmp_path / "mixed.h5")
    report = jaxgait.build_database(tmp_path / "one.h5", entries, fps=30, progress=False)
    assert not report.failures
    with jaxgait.GaitDatabase.open(tmp_path / "one.h5") as db:
        takes = {k.subject: db.load(k) for k in db.takes()}
    assert {t.motion.fps for t in takes.values()} == {30.0}
    # the resampled take walks as fast as its 60 fps original, with steps half as many frames
    # (heel strikes detected on the 30 fps frames: within 2 frames of the halved ones)
    a = takes["a"]
    assert a.steps.labels == steps60.labels
    np.testing.assert_allclose(jaxgait.walking_speed(a.motion, a.steps),
                               jaxgait.walking_speed(motion60, steps60), rtol=0.02)
    np.testing.assert_allclose(np.asarray(a.steps.boundaries),
                               np.asarray(steps60.boundaries) / 2, atol=2.0)
    training, _, fps = as_training_takes(tmp_path / "one.h5")
    assert fps == 30.0 and len(training) == 2
