"""Acceptance on real motion capture (issue 11 item 8): Bandai-Namco dataset-2 and CMU (iClone).

Each dataset is built, trained, adapted and synthesized ONCE (a module-scoped fixture that
returns plain measurements); the tests then check the measurements:

- Bandai-Namco, groups as in ``notebooks/paper_experiments.py`` (``BANDAI_GROUPS``), the first 3
  takes of each style, 5 EM iterations: synthesized speeds at the anchors within 10 % of the
  recorded medians, speed strictly increasing over interpolation and extrapolation, the stance
  foot of the synthesis is the lowest foot, steady step durations within 5 % of the training
  takes', the static features small and on one branch across the database.
- CMU walks retargeted to Character Creator (iClone): each take its own subject; the dummy root
  dropped (with a warning), cyclic steps only, each take's model walks at its recorded speed,
  and the BVH written for a walk reads back on the source rig.

Under pytest-xdist the tests of one module may land on both workers; so that each dataset is
still trained once, the fixture's measurements are computed by the first worker that needs them
(under a file lock in the run's shared temporary folder, the pattern of the pytest-xdist
documentation, "Making session-scoped fixtures execute only once") and read from JSON by the
other. Needs ``fcntl`` (POSIX), as the rest of the CI does.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import jaxgait
from jaxgait import foot_joints

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("JAXGAIT_SHARED_DATA", REPO.parent / "shared" / "data"))
BANDAI = SHARED / "bandai-namco-motiondataset" / "dataset-2"
CMU = SHARED / "cmu-iclone"

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not SHARED.is_dir(),
                       reason=f"real motion capture not found at {SHARED} (../shared/data is "
                              "absent; set JAXGAIT_SHARED_DATA to its folder)"),
]

sys.path.insert(0, str(REPO / "notebooks"))
from paper_experiments import BANDAI_GROUPS  # noqa: E402

TAKES_PER_STYLE = 3
EM_ITERATIONS = 5
N_STEPS = 8
INTERPS = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
TIE_M = 0.01  # the stance foot counts as wrong only when more than 1 cm above the other


# ----------------------------------------------------------------------------------- helpers
def _measured_once(tmp_path_factory, name: str, measure) -> dict:
    """``measure(folder) -> dict`` (JSON-able), computed once per test run across xdist workers."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return measure(tmp_path_factory.mktemp(name))
    shared = tmp_path_factory.getbasetemp().parent  # one folder per run, shared by the workers
    out = shared / f"{name}.json"
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if out.is_file():
            return json.loads(out.read_text())
        result = measure(tmp_path_factory.mktemp(name))
        out.write_text(json.dumps(result))
        return result


def _recorded_speeds(db_path) -> dict[tuple[str, str], list[float]]:
    speeds: dict[tuple[str, str], list[float]] = {}
    with jaxgait.GaitDatabase.open(db_path) as db:
        for k in db.takes():
            take = db.load(k)
            speeds.setdefault((k.subject, k.style), []).append(
                float(jaxgait.walking_speed(take.motion, take.steps)))
    return speeds


def _steady_take_durations(db_path) -> dict[str, float]:
    """Mean duration (frames) of the cyclic (``left``/``right``) steps of each subject x style's
    takes, the first and last step of each take left out (as ``walking_speed`` does)."""
    out: dict[tuple[str, str], list[int]] = {}
    with jaxgait.GaitDatabase.open(db_path) as db:
        for k in db.takes():
            steps = db.load(k).steps
            d = np.diff(np.asarray(steps.boundaries))
            keep = [int(d[i]) for i, lab in enumerate(steps.labels)
                    if lab in ("left", "right") and 0 < i < len(d) - 1]
            out.setdefault((k.subject, k.style), []).extend(keep)
    return {f"{s}/{st}": float(np.mean(v)) for (s, st), v in out.items()}


def stance_fraction(walk) -> float:
    """Fraction of frames in which the foot the synthesis treats as stance (the one that does
    not swing: ``walk.labels[i]`` names the swinging foot of frames ``[b_i, b_{i+1})``) is the
    lowest foot (min height of its ankle and toe); a frame counts as wrong only when the stance
    foot is more than ``TIE_M`` above the other (double support is a tie)."""
    skel = walk.motion.skeleton
    pos = walk.motion.positions()
    feet = foot_joints(skel.names, skel.parents, skel.end_site_parents)
    height = np.stack([pos[:, [i for i in (ankle, toe) if i is not None], 1].min(axis=1)
                       for ankle, toe, _ in feet], axis=1)  # (frames, 2): left, right
    stance = np.full(walk.motion.n_frames, -1)
    b = np.asarray(walk.boundaries)
    for i, label in enumerate(walk.labels):
        stance[b[i]:b[i + 1]] = 1 if label.endswith("left") else 0
    assert (stance >= 0).all(), "the step boundaries do not cover the walk"
    rows = np.arange(len(stance))
    wrong = height[rows, stance] > height[rows, 1 - stance] + TIE_M
    return float(1.0 - wrong.mean())


def _steady_durations(walk) -> float:
    return float(np.diff(np.asarray(walk.boundaries))[1:-1].mean())


# ------------------------------------------------------------------------------ Bandai-Namco
def _measure_bandai(folder: Path) -> dict:
    from jaxgait.internal import as_training_takes as _as_training_takes

    entries = []
    for group, styles in BANDAI_GROUPS.items():
        for style, as_style in styles.items():
            files = sorted(BANDAI.glob(f"dataset-2_walk_{style}_*.bvh"))[:TAKES_PER_STYLE]
            entries += [(f, group, as_style) for f in files]
    db_path = folder / "bandai.h5"
    report = jaxgait.build_database(db_path, entries, overwrite=True, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the joint-set note and "no start steps" (expected)
        average, bank, keys = jaxgait.train_gait_models(
            db_path, average_style="normal", em_iterations=EM_ITERATIONS, sat_iterations=0,
            group_chunk=1, progress=False)
        pairs = {}
        for group, styles in BANDAI_GROUPS.items():
            lo = "slow" if "slow" in styles.values() else "normal"
            a = jaxgait.select_model(bank, keys, group, lo)
            b = jaxgait.select_model(bank, keys, group, "fast")
            rows = []
            for t in INTERPS:
                walk = jaxgait.synthesize(jaxgait.interpolate(a, b, t), n_steps=N_STEPS)
                fixed = jaxgait.synthesize(jaxgait.interpolate(a, b, t), n_steps=N_STEPS,
                                           contacts="auto")
                rows.append({"t": t, "speed": float(walk.speed),
                             "stance": stance_fraction(walk),
                             "duration": _steady_durations(walk),
                             "speed_contacts": float(fixed.speed),
                             "stance_contacts": stance_fraction(fixed)})
            pairs[group] = {"lo": lo, "rows": rows}
        anchors = {}
        for subject, style in keys:
            walk = jaxgait.synthesize(jaxgait.select_model(bank, keys, subject, style),
                                           n_steps=N_STEPS)
            anchors[f"{subject}/{style}"] = _steady_durations(walk)
        takes, _, _ = _as_training_takes(db_path)
    static = [np.asarray(t.static, np.float64).reshape(len(t.static), -1, 3) for t in takes]
    norms = np.concatenate([np.linalg.norm(s, axis=-1) for s in static])  # (frames, joints)
    # one branch: no frame-to-frame jump of a joint's feature anywhere near 2 pi (a branch
    # switch moves the vector by about 2 pi - 2 |r|, i.e. > 2.8 rad for |r| < 1.7)
    jump = max(float(np.linalg.norm(np.diff(s, axis=0), axis=-1).max()) for s in static)
    return {
        "stored": len(report.stored), "failures": [str(f) for f in report.failures],
        "entries": len(entries),
        "recorded": {f"{s}/{st}": v for (s, st), v in _recorded_speeds(db_path).items()},
        "take_durations": _steady_take_durations(db_path),
        "pairs": pairs, "anchor_durations": anchors,
        "frac_below_2_5": float((norms < 2.5).mean(axis=0).min()),
        "max_norm": float(norms.max()),
        "max_jump": jump,
    }


@pytest.fixture(scope="module")
def bandai(tmp_path_factory):
    if not BANDAI.is_dir():
        pytest.skip(f"Bandai-Namco dataset-2 not found at {BANDAI}")
    return _measured_once(tmp_path_factory, "realdata_bandai", _measure_bandai)


def test_bandai_builds_every_take(bandai):
    assert bandai["failures"] == []
    assert bandai["stored"] == bandai["entries"] == 21


@pytest.mark.parametrize("group", list(BANDAI_GROUPS))
def test_bandai_anchor_speeds_match_recordings(bandai, group):
    pair = bandai["pairs"][group]
    by_t = {r["t"]: r["speed"] for r in pair["rows"]}
    for t, style in ((0.0, pair["lo"]), (1.0, "fast")):
        recorded = float(np.median(bandai["recorded"][f"{group}/{style}"]))
        assert abs(by_t[t] / recorded - 1) < 0.10, (group, style, by_t[t], recorded)


@pytest.mark.parametrize("group", list(BANDAI_GROUPS))
def test_bandai_speed_increases_along_interpolation(bandai, group):
    speeds = [r["speed"] for r in bandai["pairs"][group]["rows"]]
    assert np.all(np.diff(speeds) > 0), speeds


# Measured (2026-12-15, fractions per interp -1 .. 2): groupA 0.507 0.603 1.0 1.0 0.975 0.904
# 0.784, groupB 0.98 0.979 0.985 1.0 1.0 1.0 1.0, groupC 0.992 1.0 1.0 1.0 1.0 1.0 0.993;
# 2026-12-24 (reference pose on flat feet): groupA 0.535 0.596 1.0 1.0 0.966 0.877 0.736.
# groupA's extrapolations (slow -> fast, far apart) put the stance foot above the swinging one:
# reported to the lead, kept as strict xfails so that a fix of the default path shows up; the
# opt-in contact correction fixes them all (test_bandai_stance_foot_is_lowest_with_contacts).
_STANCE_XFAIL = pytest.mark.xfail(strict=True, reason=(
    "groupA extrapolated beyond its anchors, default synthesis (contacts=False): the stance foot "
    "is the lowest in only 54-88 % of frames (contacts='auto': 97-100 % from -1 to 2)"))
STANCE_CASES = [
    pytest.param(g, t, marks=_STANCE_XFAIL if g == "groupA" and not 0 <= t <= 1 else ())
    for g in BANDAI_GROUPS for t in INTERPS
]


@pytest.mark.parametrize(("group", "t"), STANCE_CASES)
def test_bandai_stance_foot_is_lowest(bandai, group, t):
    row = next(r for r in bandai["pairs"][group]["rows"] if r["t"] == t)
    assert row["stance"] >= 0.95, (group, t, row["stance"])


@pytest.mark.parametrize("group", list(BANDAI_GROUPS))
@pytest.mark.parametrize("t", INTERPS)
def test_bandai_stance_foot_is_lowest_with_contacts(bandai, group, t):
    # synthesize(contacts="auto"): the correction of jaxgait.internal.enforce_contacts where
    # the plain walk's stance foot is more than 1 cm above the other, with a 10x (then 100x)
    # larger penalty weight where the first correction leaves it so (measured 2026-12-24:
    # groupA -1 .. 2: 0.97 1.0 1.0 1.0 1.0 1.0 1.0, groupB and groupC 1.0; with the one weight
    # 1e6, groupA at 2 was 0.87)
    row = next(r for r in bandai["pairs"][group]["rows"] if r["t"] == t)
    assert row["stance_contacts"] >= 0.95, (group, t, row["stance_contacts"])


@pytest.mark.parametrize("group", list(BANDAI_GROUPS))
def test_bandai_speed_increases_with_contacts(bandai, group):
    pair = bandai["pairs"][group]
    speeds = [r["speed_contacts"] for r in pair["rows"]]
    assert np.all(np.diff(speeds) > 0), speeds
    by_t = {r["t"]: r["speed_contacts"] for r in pair["rows"]}
    for t, style in ((0.0, pair["lo"]), (1.0, "fast")):
        recorded = float(np.median(bandai["recorded"][f"{group}/{style}"]))
        assert abs(by_t[t] / recorded - 1) < 0.10, (group, style, by_t[t], recorded)


def test_bandai_anchor_durations_match_training_takes(bandai):
    ratios = {k: d / bandai["take_durations"][k] for k, d in bandai["anchor_durations"].items()}
    assert len(ratios) == 7
    bad = {k: round(r, 3) for k, r in ratios.items() if abs(r - 1) >= 0.05}
    assert not bad, bad


def test_bandai_static_features_small_and_on_one_branch(bandai):
    assert bandai["frac_below_2_5"] >= 0.999
    assert bandai["max_norm"] < np.pi


def test_bandai_static_features_never_switch_branch(bandai):
    # principal logs of norm < 1.7 rad (above) jump by > 2.8 rad when they switch branch; the
    # largest real frame-to-frame change at 30 fps is 0.57 rad (measured 2026-12-15)
    assert bandai["max_jump"] < 1.5


# ------------------------------------------------------------------------------ CMU (iClone)
def _measure_cmu(folder: Path) -> dict:
    entries = [(f, f.stem.replace("_", "-"), "walk") for f in sorted(CMU.glob("*.bvh"))]
    db_path = folder / "cmu.h5"
    report = jaxgait.build_database(db_path, entries, overwrite=True, progress=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        average, bank, keys = jaxgait.train_gait_models(
            db_path, average_style="walk", em_iterations=EM_ITERATIONS, sat_iterations=0,
            group_chunk=1, progress=False)
    recorded = {s: v[0] for (s, _), v in _recorded_speeds(db_path).items()}
    from jaxgait.internal import as_training_takes as _as_training_takes

    takes, _, _ = _as_training_takes(db_path)
    walks = {}
    for subject, style in keys:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no start steps": expected, checked below
            model = jaxgait.select_model(bank, keys, subject, style)
            walk = jaxgait.synthesize(model, n_steps=N_STEPS)
            fixed = jaxgait.synthesize(model, n_steps=N_STEPS, contacts="auto")
        path = folder / f"{subject}.bvh"
        jaxgait.write_bvh(path, walk.motion)
        back = jaxgait.read_bvh(path)
        same_shape = back.positions().shape == walk.motion.positions().shape
        walks[subject] = {
            "speed": float(walk.speed), "recorded": recorded[subject],
            "speed_contacts": float(fixed.speed),
            "names": list(back.skeleton.names),
            "position_error": float(np.abs(back.positions() - walk.motion.positions()).max())
            if same_shape else float("inf"),
        }
    return {
        "entries": len(entries), "stored": len(report.stored),
        "failures": [str(f) for f in report.failures],
        "warnings": [str(w.message) for w in caught],
        "n_joints": int(average.n_joints), "names": list(average.joint_names),
        "trained_steps": list(average.trained_steps), "walks": walks,
        "heel_above_sole": [_mid_stance_heel_above_sole(average, t) for t in takes],
    }


def _mid_stance_heel_above_sole(model, take) -> float:
    """Median over a training take's mid-stance frames (middle third of each step, the
    standing foot) of the virtual heel's height above the foot's lowest toe point, metres."""
    from jaxgait.internal import foot_points

    feet = foot_joints(model.joint_names, model.parents, model.end_site_parents, feet=model.feet)
    rot = np.asarray(take.static).reshape(take.n_frames, -1, 3)
    pts = np.asarray(foot_points(model.parents, model.offsets, model.end_site_parents,
                                 model.end_site_offsets, rot, feet))[..., 1]
    b = np.asarray(take.boundaries)
    out = []
    for i, label in enumerate(take.labels):
        stand = 1 if model.step_names[int(label)].endswith("left") else 0
        n = b[i + 1] - b[i]
        mid = slice(b[i] + n // 3, b[i] + 2 * n // 3)
        out.append(pts[mid, stand, 0] - pts[mid, stand, 1:].min(axis=-1))
    return float(np.median(np.concatenate(out)))


@pytest.fixture(scope="module")
def cmu(tmp_path_factory):
    if not CMU.is_dir():
        pytest.skip(f"CMU (iClone) walks not found at {CMU}")
    return _measured_once(tmp_path_factory, "realdata_cmu", _measure_cmu)


def test_cmu_pipeline_runs(cmu):
    assert cmu["failures"] == []
    assert cmu["stored"] == cmu["entries"] == len(cmu["walks"]) >= 4


def test_cmu_drops_dummy_root_with_a_warning(cmu):
    assert cmu["n_joints"] == 24
    assert "RL_BoneRoot" not in cmu["names"]
    assert any("RL_BoneRoot" in w and "left out" in w for w in cmu["warnings"]), cmu["warnings"]


def test_cmu_trains_cyclic_steps_only(cmu):
    assert tuple(cmu["trained_steps"]) == ("left", "right")


def test_cmu_walks_at_recorded_speed(cmu):
    ratios = {s: w["speed"] / w["recorded"] for s, w in cmu["walks"].items()}
    bad = {s: round(r, 3) for s, r in ratios.items() if abs(r - 1) >= 0.10}
    assert not bad, bad


def test_cmu_walks_at_recorded_speed_with_contacts(cmu):
    # the contact correction meets no defect of the recordings: before the reference pose stood
    # on flat feet the virtual heel sank 4 cm into the floor at mid-stance, the landing foot
    # looked lower than the stance foot at the end of every step, and "auto" moved p05 by +19 %
    ratios = {s: w["speed_contacts"] / w["recorded"] for s, w in cmu["walks"].items()}
    bad = {s: round(r, 3) for s, r in ratios.items() if abs(r - 1) >= 0.10}
    assert not bad, bad


def test_cmu_virtual_heel_is_level_with_the_toes_at_mid_stance(cmu):
    # geometric oracle: a foot at mid-stance stands flat, heel and toes on the floor (the
    # trained convention's rest pose on flat feet; with the mean pose: -43 mm on 005-01)
    heights = np.asarray(cmu["heel_above_sole"])
    assert np.all(np.abs(heights) < 0.015), heights


def test_cmu_bvh_round_trip_on_source_rig(cmu):
    for subject, w in cmu["walks"].items():
        assert w["names"] == cmu["names"], subject
        assert w["position_error"] < 1e-4, (subject, w["position_error"])
