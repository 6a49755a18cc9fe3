"""The whole pipeline is rig-independent (issue 11 item 6).

The synthetic walker's takes are written through rig variants (``tests/_rigs.py``: other joint
frames, names, units, frame rates, extra joints, a rest-pose first frame, takes cut mid-walk),
then built, trained, adapted and synthesized exactly as the unmodified walker's. Every subject x
style model must walk at the same speed (within 3 %) as the walker's own model. Small sizes:
2 subjects x ("normal", "fast") x 2 takes, 3 EM iterations, no SAT; several variants share one
database (one rig) so that the module trains a handful of times.
"""

from __future__ import annotations

import warnings

import jax
import numpy as np
import pytest
from _rigs import (
    bones_along_x,
    dummy_root,
    on_treadmill,
    rename,
    scaled,
    start_mid_walk,
    variant_database_entries,
    with_fingers,
    with_tpose,
)

import jaxgait

SUBJECTS = 2
STYLES = ("normal", "fast")
TAKES = 2
EM_ITERATIONS = 6  # 3 left the 60 fps models 3.9 % apart (EM not yet converged there)
N_STEPS = 8
SPEED_TOLERANCE = 0.03


def _pipeline(folder, variant, *, fps=30.0, length_unit=None):
    """build -> train -> adapt -> synthesize; returns (average model, {(subject, style): speed},
    the stored takes' length units, the build report)."""
    entries = variant_database_entries(folder, variant, subjects=SUBJECTS, styles=STYLES,
                                       takes=TAKES, fps=fps, key=jax.random.key(0))
    db_path = folder / "db.h5"
    report = jaxgait.build_database(db_path, entries, length_unit=length_unit, overwrite=True,
                                    progress=False)
    assert not report.failures, report.failures
    with jaxgait.GaitDatabase.open(db_path) as db:
        units = {db.load(k).motion.length_unit for k in db.takes()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # joint-set notes, "no start steps" (checked below)
        average, bank, keys = jaxgait.train_gait_models(
            db_path, average_style="normal", em_iterations=EM_ITERATIONS, sat_iterations=0,
            group_chunk=1, progress=False)
        speeds = {k: float(jaxgait.synthesize(jaxgait.select_model(bank, keys, *k),
                                                   n_steps=N_STEPS).speed) for k in keys}
    return average, speeds, units, report


def x_bones_bandai_cm(m, s):
    """Bones along local X (joints near 180 degrees), Bandai-Namco names, centimetres, and a
    rest-pose first frame (this rig's rest pose is a T-pose far from the walk, as in the
    Bandai-Namco files)."""
    return scaled(rename(with_tpose(bones_along_x(m, seed=1)), "bandai"), "cm")


def cc_rig_mm(m, s):
    """Character Creator names, a dummy root (RL_BoneRoot), fingers, twist bones, a prop, mm
    (written at 60 fps)."""
    return scaled(rename(dummy_root(with_fingers(m, seed=2)), "cc"), "mm")


def tpose_first(m, s):
    """A rest-pose first frame on the walker's own rig (every rotation zero: a pose nearer the
    walk than the X-bones rig's T-pose, a smaller jump for the step detector to find)."""
    return with_tpose(m)


def mid_walk(m, s):
    """The takes start and end mid-walk: no start or stop steps."""
    return start_mid_walk(m, s)


def treadmill_mid_walk(m, s):
    """Steady walking on a treadmill (the root stays in place, swaying 1 cm along the belt: a
    sway changes the walk's speed over the ground by its own velocity; the belt runs at 30
    degrees from the lab's Z axis): stored as the overground walk."""
    return on_treadmill(start_mid_walk(m, s), drift=0.01)


def bip_in(m, s):
    """3ds Max Biped names, inches (written at 120 fps)."""
    return scaled(rename(m, "bip"), "in")


CASES = {
    "x_bones_bandai_cm_tpose": dict(variant=x_bones_bandai_cm),
    "cc_rig_60fps_mm": dict(variant=cc_rig_mm, fps=60.0),
    "tpose_walker_rig": dict(variant=tpose_first),
    "mid_walk": dict(variant=mid_walk),
    "treadmill_mid_walk": dict(variant=treadmill_mid_walk),
    "bip_120fps_in": dict(variant=bip_in, fps=120.0),
}

@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    return _pipeline(tmp_path_factory.mktemp("walker"), lambda m, s: m)


@pytest.mark.parametrize("case", list(CASES))  # a rest-pose first frame: jaxgait.walk_span
def test_variant_walks_at_baseline_speed(baseline, tmp_path, case):
    _, base_speeds, _, base_report = baseline
    options = dict(CASES[case])
    average, speeds, units, report = _pipeline(tmp_path, **options)
    assert set(speeds) == set(base_speeds)
    ratios = {k: speeds[k] / base_speeds[k] for k in base_speeds}
    bad = {k: round(r, 4) for k, r in ratios.items() if abs(r - 1) > SPEED_TOLERANCE}
    assert not bad, (case, bad)
    if case in ("mid_walk", "treadmill_mid_walk"):
        assert average.trained_steps == ("left", "right")
    # treadmill="auto" finds exactly the treadmill takes (none of the walker's own)
    assert base_report.treadmill == []
    on_belt = len({p for p, _ in report.treadmill})
    assert on_belt == (len(report.stored) if case == "treadmill_mid_walk" else 0), report.treadmill
    assert all(0.5 < v < 2.5 for _, v in report.treadmill), report.treadmill
    if case == "bip_120fps_in":  # inferred from the body's size, no length_unit= given
        assert {u.split()[0] for u in units} == {"in"}, units


def test_baseline_trains_every_step_model(baseline):
    average, speeds, _, _ = baseline
    assert set(average.trained_steps) >= {"left", "right"}
    assert len(speeds) == SUBJECTS * len(STYLES)
    assert all(np.isfinite(v) and v > 0.5 for v in speeds.values()), speeds
