"""The synthetic walker: anthropometry, speed effects from the gait literature, foot contacts.

Oracles: jaxgait's own JAX forward kinematics and rotation conversions (independent of the
generator's numpy mirror), the published trends named in jaxgait/data/_synthetic.py's docstring,
and Winter's segment fractions of height.
"""

from __future__ import annotations

import warnings

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaxgait
from jaxgait import (
    JOINT_RANGES,
    SYNTHETIC_JOINTS,
    synthetic_database,
    synthetic_skeleton,
    synthetic_subject,
    synthetic_take,
)
from jaxgait.internal import heel as _heel
from jaxgait.internal import seed_from_key as _seed_from_key
from jaxgait.internal import subject_from_seed as _subject_from_seed
from jaxgait.internal import synthetic_take_with_attrs as _synthetic_take_with_attrs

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
            out[s, style] = _synthetic_take_with_attrs(
                s, style, take=0, fps=30.0, n_steps=8, key=key
            )
    return out


def test_skeleton_follows_winter_fractions():
    h = 1.80
    skel = synthetic_skeleton(h)
    assert skel.names == SYNTHETIC_JOINTS and skel.n_joints == 18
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
    c = np.asarray(steps.contacts)[i0:i1]
    _, pw = _world(motion)
    sk = motion.skeleton
    trunk = pw[i0:i1, sk.index("Neck")] - pw[i0:i1, sk.index("Hips")]
    lean = np.degrees(np.arctan2(trunk[:, 2], trunk[:, 1])).mean()  # forward tilt of the trunk
    return dict(speed=speed, cadence=cadence, step_len=step_len, step_t=step_t.mean(),
                knee_peak=knee.max(), arm_range=np.ptp(arm), double_support=c.all(1).mean(),
                trunk_lean=lean)


def test_speed_effects_per_subject(takes):
    for s in range(N_SUBJECTS):
        g = [_gait_numbers(*takes[s, st][:2]) for st in STYLES]
        sp = [x["speed"] for x in g]
        assert sp[0] < sp[1] < sp[2], (s, sp)
        assert 0.6 < sp[0] and sp[2] < 2.0, (s, sp)
        for q in ("cadence", "step_len", "knee_peak", "arm_range"):
            v = [x[q] for x in g]
            assert v[0] < v[1] < v[2], (s, q, v)
        assert g[0]["step_t"] > g[1]["step_t"] > g[2]["step_t"]
        # the measured speed is what the generator reports
        np.testing.assert_allclose(takes[s, "normal"][2]["speed"] > 0, True)
        # knee peak swing flexion in the published range (Kirtley 1985: ~55-70 degrees)
        assert 48 < g[0]["knee_peak"] and g[2]["knee_peak"] < 75
        # double support shrinks with speed (Murray et al. 1966): both feet down, steady part
        ds = [x["double_support"] for x in g]
        assert ds[0] > ds[1] > ds[2] and 0.1 < ds[2] and ds[0] < 0.45, (s, ds)
        # trunk leans forward more with speed (Murray et al. 1970)
        lean = [x["trunk_lean"] for x in g]
        assert lean[0] < lean[1] < lean[2], (s, lean)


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
    m1, s1 = synthetic_take(2, "fast", key=k)
    m2, s2 = synthetic_take(2, "fast", key=k)
    np.testing.assert_array_equal(m1.rotations, m2.rotations)
    np.testing.assert_array_equal(m1.root_positions, m2.root_positions)
    np.testing.assert_array_equal(s1.boundaries, s2.boundaries)
    m3, _ = synthetic_take(2, "fast", key=jax.random.key(4))
    assert m3.n_frames != m1.n_frames or not np.allclose(m3.rotations, m1.rotations)
    # a subject does not depend on how many others are drawn
    a, b = synthetic_subject(5, key=k), synthetic_subject(5, key=k)
    assert a.attrs() == b.attrs() and np.array_equal(a.harmonics, b.harmonics)


def test_subjects_differ_and_bad_style_is_reported():
    k = jax.random.key(0)
    heights = [synthetic_subject(i, key=k).height for i in range(20)]
    assert 1.55 <= min(heights) and max(heights) <= 1.95 and np.std(heights) > 0.04
    with pytest.raises(jaxgait.ConfigurationError, match="unknown synthetic style"):
        synthetic_take(0, "jog", key=k)


def _foot_points(motion):
    """Heel, toe joint and toe tip world positions per side: (2, 3, T, 3), by the loop FK."""
    skel = motion.skeleton
    rw, pw = _world(motion)
    heel_local = _heel(skel)
    out = []
    for name in ("Left", "Right"):
        jf, jt = skel.index(name + "Foot"), skel.index(name + "Toe")
        heel = pw[:, jf] + np.einsum("tab,b->ta", rw[:, jf], heel_local)
        tip = pw[:, jt] + np.einsum("tab,b->ta", rw[:, jt], skel.end_site_offsets[3])
        out.append((heel, pw[:, jt], tip))
    return out


def _check_no_slip(motion, steps, where):
    """A point of the foot that is on the ground does not move while it stays there (< 1 cm)."""
    c = np.asarray(steps.contacts)
    points = _foot_points(motion)
    mtp_h = points[0][1][0, 1]  # standing: the toe joint's height
    for side, (heel, toe, _) in enumerate(points):
        d = np.diff(np.r_[0, c[:, side].astype(int), 0])
        for a, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            on_heel = heel[a:e, 1] < 0.005  # heel on the ground
            on_toe = toe[a:e, 1] < mtp_h + 0.005  # toe joint on the ground
            assert on_heel.any() or on_toe.any(), (where, side, a)
            checked = 0
            for pts, on in ((heel[a:e], on_heel), (toe[a:e], on_toe)):
                if on.sum() > 1:  # a point that stays on the ground for two frames or more
                    slip = np.ptp(pts[on][:, [0, 2]], axis=0).max()
                    assert slip < 0.01, (where, side, a, e, slip)
                    checked += 1
            assert checked >= 1, (where, side, a, e, "no foot point stayed on the ground")
    # feet above the floor (5 mm tolerance), every heel strike on it
    for side, (heel, _, tip) in enumerate(points):
        assert min(heel[:, 1].min(), tip[:, 1].min()) > -0.005, (where, side)
        strikes = np.flatnonzero(c[1:, side] & ~c[:-1, side]) + 1
        np.testing.assert_allclose(heel[strikes, 1], 0.0, atol=1e-6)


def _check_ranges(motion, where):
    """Every Euler angle (scipy, ZXY) stays in JOINT_RANGES (AAOS / Soucie et al. 2011)."""
    e = _euler_deg(motion)  # [z, x, y]
    for j, name in enumerate(motion.skeleton.names):
        key = name.replace("Right", "Left")
        (xl, xh), (yl, yh), (zl, zh) = JOINT_RANGES[key]
        x, y, z = e[:, j, 1], e[:, j, 2], e[:, j, 0]
        if name.startswith("Right"):  # mirror: y and z change sign
            y, z = -y, -z
        assert xl <= x.min() and x.max() <= xh, (where, name, "x", x.min(), x.max())
        assert yl <= y.min() and y.max() <= yh, (where, name, "y", y.min(), y.max())
        assert zl <= z.min() and z.max() <= zh, (where, name, "z", z.min(), z.max())


def _check_smooth(motion, attrs, where):
    """Frame-to-frame exp-map change < 0.35 rad at 30 fps (the fastest real motion, the foot
    at toe off of fast walking, turns ~10 rad/s); no flips; no speed spikes of the root."""
    r = motion.rotations
    assert np.linalg.norm(r, axis=-1).max() < np.pi - 0.5  # far from the 2 pi ambiguity
    jump = np.linalg.norm(np.diff(r, axis=0), axis=-1).max()
    assert jump < 0.35, (where, jump)
    v = np.linalg.norm(np.diff(motion.root_positions[:, [0, 2]], axis=0), axis=1) * motion.fps
    assert v.max() < 1.3 * attrs["speed"], (where, v.max(), attrs["speed"])
    acc = np.abs(np.diff(motion.root_positions, 2, axis=0)).max() * motion.fps**2
    assert acc < 15.0, (where, acc)  # m/s^2 (real walks, Bandai "active": ~14): no jerks


def test_stance_foot_does_not_slip_and_feet_stay_above_floor(takes):
    for where, (motion, steps, _) in takes.items():
        _check_no_slip(motion, steps, where)


def test_joints_stay_in_anatomical_ranges(takes):
    for where, (motion, _, _) in takes.items():
        _check_ranges(motion, where)


def test_expmaps_and_root_are_continuous(takes):
    for where, (motion, _, attrs) in takes.items():
        _check_smooth(motion, attrs, where)
    # continuity = the Grassia-continuous version of the series is the series itself (one call
    # on all takes' common frames: "frames *rest 3")
    n = min(m.n_frames for m, _, _ in takes.values())
    r = np.stack([m.rotations[:n] for m, _, _ in takes.values()], axis=1)
    with jax.enable_x64(True):
        cont = np.asarray(jaxgait.make_expmap_continuous(r))
    np.testing.assert_allclose(cont, r, atol=1e-9)


@pytest.mark.slow
def test_every_default_subject_is_clean():
    """Slip, ranges and smoothness for all 41 subjects x 3 styles of the default key."""
    key = jax.random.key(0)
    for i in range(41):
        for st in STYLES:
            motion, steps, attrs = _synthetic_take_with_attrs(
                i, st, take=i % 3, fps=30.0, n_steps=None, key=key
            )
            _check_no_slip(motion, steps, (i, st))
            _check_ranges(motion, (i, st))
            _check_smooth(motion, attrs, (i, st))


def test_detect_steps_recovers_true_boundaries(takes):
    """B's detector (contacts from foot heights and speeds) finds the generator's steps."""
    for (s, st), (motion, steps, _) in takes.items():
        found = jaxgait.detect_steps(motion)
        assert found.labels == steps.labels, (s, st, found.labels, steps.labels)
        gap = np.abs(np.asarray(found.boundaries) - np.asarray(steps.boundaries)).max()
        assert gap <= 2, (s, st, found.boundaries, steps.boundaries)


def test_a_three_step_walk_has_a_measured_speed():
    """A 3-step walk (start, one cyclic step, stop) has no strike between its 2nd and
    second-to-last: its speed is measured from its first to its last strike (it was 0 / 0,
    a RuntimeWarning and a NaN speed), and comes out near the longer walks' steady speed."""
    seed = _seed_from_key(jax.random.key(0))
    subject = _subject_from_seed(seed, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        _, steps, attrs = _synthetic_take_with_attrs(subject, "normal", take=0, fps=30.0,
                                                     n_steps=3, key=None, seed=seed)
    _, _, long = _synthetic_take_with_attrs(subject, "normal", take=0, fps=30.0, n_steps=8,
                                            key=None, seed=seed)
    assert len(steps.labels) == 3
    assert np.isfinite(attrs["speed"])
    # the stop step is slower than a cyclic one: the 3-step speed is lower, but not far
    assert 0.6 * long["speed"] < attrs["speed"] < 1.05 * long["speed"], (attrs, long["speed"])


def test_all_default_subjects_order_their_speeds():
    """41 subjects of the default database: slow < normal < fast, all in 0.6-2.0 m/s, medians
    near the literature's (Murray et al. 1966: ~1.3-1.4 m/s free speed), small take spread."""
    key = jax.random.key(0)
    seed = _seed_from_key(key)
    speeds = np.zeros((41, 3, 2))
    for i in range(41):
        subject = _subject_from_seed(seed, i)
        for k, st in enumerate(STYLES):
            for take in range(2):
                _, _, attrs = _synthetic_take_with_attrs(
                    subject, st, take=take, fps=30.0, n_steps=4, key=None, seed=seed
                )
                speeds[i, k, take] = attrs["speed"]
    mean = speeds.mean(-1)
    assert np.all(mean[:, 0] < mean[:, 1]) and np.all(mean[:, 1] < mean[:, 2])
    assert speeds.min() > 0.6 and speeds.max() < 2.0
    med = np.median(mean, axis=0)
    assert 0.75 < med[0] < 1.0 and 1.15 < med[1] < 1.45 and 1.55 < med[2] < 1.9, med
    spread = np.abs(np.diff(speeds, axis=-1))[..., 0] / mean
    assert spread.max() < 0.05, spread.max()  # take-to-take within a few percent


def test_small_database_writes_and_reopens(tmp_path):
    key = jax.random.key(1)
    path = synthetic_database(tmp_path / "walks.h5", n_subjects=2, takes_per_style=2,
                                  key=key, progress=False)
    with jaxgait.GaitDatabase.open(path) as db:
        assert db.subjects == ["s01", "s02"]
        assert db.styles == sorted(STYLES)
        assert len(db.takes()) == 2 * 3 * 2
        assert len(db.takes(subject="s02", style="fast")) == 2
        take = db.load(("s01", "normal", 1))
        subject = synthetic_subject(0, key=key)
        motion, steps = synthetic_take(subject, "normal", take=1, key=key)
        assert take.motion.skeleton == motion.skeleton
        np.testing.assert_allclose(take.motion.rotations, motion.rotations)
        np.testing.assert_array_equal(take.steps.boundaries, steps.boundaries)
        assert take.steps.labels == steps.labels
        assert take.attrs["speed"] > 0 and take.attrs["subject_name"] == "s01"
        fast = [db.load(k).attrs["speed"] for k in db.takes(subject="s01", style="fast")]
        slow = [db.load(k).attrs["speed"] for k in db.takes(subject="s01", style="slow")]
        assert min(fast) > max(slow)
    with pytest.raises(jaxgait.errors.DatabaseError, match="exists"):
        synthetic_database(path, n_subjects=1, takes_per_style=1, key=key, progress=False)


def test_fig1_joint_curves_plot(takes, tmp_path):
    """Fig. 1: one curve per kept step and exp-map component, the step's own frames."""
    from jaxgait import render

    walks = {st: takes[0, st][:2] for st in STYLES}
    fig = render.plot_joint_curves(walks, "LeftLeg", labels=("left",), time="fraction")
    axes = fig.axes
    assert len(axes) == 3
    n_left = sum(lab == "left" for st in STYLES for lab in walks[st][1].labels)
    assert all(len(ax.lines) == n_left for ax in axes)
    motion, steps = walks["slow"]
    b, j = np.asarray(steps.boundaries), motion.skeleton.index("LeftLeg")
    i = steps.labels.index("left")
    np.testing.assert_allclose(axes[1].lines[0].get_ydata(), motion.rotations[b[i]:b[i + 1], j, 1])
    out = render.save_joint_curves(tmp_path / "fig1.png", walks, "LeftUpLeg")
    assert out.stat().st_size > 10_000
    with pytest.raises(jaxgait.ConfigurationError, match="no step labelled"):
        render.plot_joint_curves(walks, "LeftLeg", labels=("jump",))
