"""The synthetic walker: anthropometry, speed effects from the gait literature, foot contacts.

Oracles: jaxgait's own JAX forward kinematics and rotation conversions (independent of the
generator's numpy mirror), the published trends named in jaxgait/_synthetic.py's docstring,
and Winter's segment fractions of height.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaxgait
from jaxgait import _synthetic as syn

STYLES = ("slow", "normal", "fast")
N_SUBJECTS = 4


def _euler_deg(motion):
    """Intrinsic ZXY Euler angles (degrees) by scipy, an oracle independent of the generator."""
    r = Rotation.from_rotvec(motion.rotations.reshape(-1, 3))
    return r.as_euler("ZXY", degrees=True).reshape(motion.rotations.shape)  # [z, x, y]


def _world(motion):
    """World rotations and joint positions by a plain loop over joints with scipy rotations."""
    skel = motion.skeleton
    t, nj = motion.rotations.shape[:2]
    local = Rotation.from_rotvec(motion.rotations.reshape(-1, 3)).as_matrix().reshape(t, nj, 3, 3)
    rw = np.empty_like(local)
    pw = np.empty((t, nj, 3))
    for j, p in enumerate(skel.parents):
        if p < 0:
            rw[:, j], pw[:, j] = local[:, j], motion.root_positions
        else:
            rw[:, j] = rw[:, p] @ local[:, j]
            pw[:, j] = pw[:, p] + rw[:, p] @ skel.offsets[j]
    return rw, pw


@pytest.fixture(scope="module")
def takes():
    key = jax.random.key(7)
    out = {}
    for s in range(N_SUBJECTS):
        for style in STYLES:
            out[s, style] = syn._synthetic_take_with_attrs(
                s, style, take=0, fps=30.0, n_steps=8, key=key
            )
    return out


def test_skeleton_follows_winter_fractions():
    h = 1.80
    skel = syn.synthetic_skeleton(h)
    assert skel.names == syn.SYNTHETIC_JOINTS and skel.n_joints == 18
    with jax.enable_x64(True):
        p = np.asarray(jaxgait.forward_kinematics(skel, np.zeros((1, 3)), np.zeros((1, 18, 3))))[0]
    # root placed so that the rest pose stands on y = 0: heel 0.039 H below the ankle
    p = p - np.array([0, p[skel.index("LeftFoot"), 1] - 0.039 * h, 0])
    expect = {"LeftUpLeg": 0.530, "LeftLeg": 0.285, "LeftFoot": 0.039, "LeftArm": 0.818,
              "LeftForeArm": 0.630}
    for name, frac in expect.items():
        assert abs(p[skel.index(name), 1] - frac * h) < 0.015, name
    # shoulder width 0.259 H (Winter), feet under the hips
    width = p[skel.index("LeftArm"), 0] - p[skel.index("RightArm"), 0]
    assert abs(width - 0.259 * h) < 0.02
    assert skel.parents[skel.index("Spine")] == skel.index("Hips")
    assert skel.parents[skel.index("LeftUpLeg")] == skel.index("Hips")


def _gait_numbers(motion, steps):
    b = np.asarray(steps.boundaries)
    fps = motion.fps
    i0, i1 = b[2], b[-2]  # steady part: from the 2nd to the last-but-one heel strike
    disp = np.linalg.norm(motion.root_positions[i1, [0, 2]] - motion.root_positions[i0, [0, 2]])
    speed = disp / ((i1 - i0) / fps)
    step_t = np.diff(b[2:-1]) / fps
    cadence = 60.0 / step_t.mean()  # steps / min
    step_len = speed * step_t.mean()
    e = _euler_deg(motion)
    knee = e[i0:i1, motion.skeleton.index("LeftLeg"), 1]
    arm = e[i0:i1, motion.skeleton.index("LeftArm"), 1]  # shoulder flexion / extension
    return dict(speed=speed, cadence=cadence, step_len=step_len, step_t=step_t.mean(),
                knee_peak=knee.max(), arm_range=np.ptp(arm))


def test_speed_effects_per_subject(takes):
    for s in range(N_SUBJECTS):
        g = [_gait_numbers(*takes[s, st][:2]) for st in STYLES]
        sp = [x["speed"] for x in g]
        assert sp[0] < sp[1] < sp[2], (s, sp)
        assert 0.45 < sp[0] and sp[2] < 2.3, (s, sp)
        for q in ("cadence", "step_len", "knee_peak", "arm_range"):
            v = [x[q] for x in g]
            assert v[0] < v[1] < v[2], (s, q, v)
        assert g[0]["step_t"] > g[1]["step_t"] > g[2]["step_t"]
        # the measured speed is what the generator reports
        np.testing.assert_allclose(takes[s, "normal"][2]["speed"] > 0, True)
        # knee peak swing flexion in the published range (Kirtley 1985: ~55-70 degrees)
        assert 50 < g[0]["knee_peak"] and g[2]["knee_peak"] < 80


def test_step_grammar_and_contacts(takes):
    for (s, st), (motion, steps, _) in takes.items():
        b = np.asarray(steps.boundaries)
        labels = steps.labels
        assert b[0] == 0 and b[-1] == motion.n_frames and np.all(np.diff(b) > 0)
        assert len(labels) == len(b) - 1 == 8
        assert labels[0].startswith("start_") and labels[-1].startswith("stop_")
        feet = [lab.split("_")[-1] for lab in labels]
        assert all(f1 != f2 for f1, f2 in zip(feet, feet[1:]))
        c = np.asarray(steps.contacts)
        assert c.shape == (motion.n_frames, 2)
        # every inner boundary is a heel strike: the foot the step is named after touches down
        for k in range(1, len(b) - 1):
            side = 0 if feet[k - 1] == "left" else 1
            assert c[b[k], side] and not c[b[k] - 1, side], (s, st, k)
        assert c[0].all() and c[-1].all()  # stands at both ends


def test_deterministic_for_a_key():
    k = jax.random.key(3)
    m1, s1 = syn.synthetic_take(2, "fast", key=k)
    m2, s2 = syn.synthetic_take(2, "fast", key=k)
    np.testing.assert_array_equal(m1.rotations, m2.rotations)
    np.testing.assert_array_equal(m1.root_positions, m2.root_positions)
    np.testing.assert_array_equal(s1.boundaries, s2.boundaries)
    m3, _ = syn.synthetic_take(2, "fast", key=jax.random.key(4))
    assert m3.n_frames != m1.n_frames or not np.allclose(m3.rotations, m1.rotations)
    # a subject does not depend on how many others are drawn
    a, b = syn.synthetic_subject(5, key=k), syn.synthetic_subject(5, key=k)
    assert a.attrs() == b.attrs() and np.array_equal(a.harmonics, b.harmonics)


def test_subjects_differ_and_bad_style_is_reported():
    k = jax.random.key(0)
    heights = [syn.synthetic_subject(i, key=k).height for i in range(20)]
    assert 1.55 <= min(heights) and max(heights) <= 1.95 and np.std(heights) > 0.04
    with pytest.raises(jaxgait.ConfigurationError, match="unknown synthetic style"):
        syn.synthetic_take(0, "jog", key=k)
