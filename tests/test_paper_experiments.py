"""notebooks/paper_experiments.py: its core on tiny settings yields a complete, finite table."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location(
        "paper_experiments", REPO / "notebooks" / "paper_experiments.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_mean_left_step_and_distance():
    pe = _script()
    rot = np.zeros((30, 2, 3))
    rot[10:20, 0, 0] = np.linspace(0.0, 1.0, 10)   # a left step of 10 frames: a ramp
    rot[20:30, 0, 0] = 5.0                         # a right step: ignored
    m = pe.mean_left_step(rot, [0, 10, 20, 30], ("start_right", "left", "right"))
    assert m.shape == (pe.RESAMPLE, 6)
    np.testing.assert_allclose(m[:, 0], np.linspace(0.0, 1.0, pe.RESAMPLE), atol=1e-12)
    assert pe.mean_left_step(rot, [0, 10, 30], ("start_right", "stop_left")) is None
    # RMS over all entries, in degrees: a constant offset of 0.1 rad on one of 6 channels
    shifted = m.copy()
    shifted[:, 3] += 0.1
    assert math.isclose(pe.rms_deg(m, shifted), math.degrees(0.1 / math.sqrt(6)), rel_tol=1e-12)
    assert math.isnan(pe.rms_deg(m, None))


def test_stance_ok_fraction():
    pe = _script()
    # joints 0, 1: left ankle + toe; 2, 3: right. Step 0 swings left (right is stance), step 1
    # swings right (left is stance).
    pos = np.zeros((10, 4, 3))
    pos[:, 0:2, 1] = 0.05          # left foot 5 cm up ...
    pos[5:, 0:2, 1] = 0.0          # ... until frame 5
    pos[:, 2:4, 1] = 0.0
    pos[7:, 2, 1] = 0.005          # right ankle 0.5 cm up but its toe on the ground
    pos[8:, 2:4, 1] = 0.02         # right foot 2 cm up from frame 8: left (stance) is lowest
    feet = ((0, 1), (2, 3))
    assert pe.stance_ok_fraction(pos, [0, 5, 10], ("left", "right"), feet) == 1.0
    # the same frames with the feet swapped: the stance foot is the high one in frames 0-4
    # (5 cm > 1 cm), and in frames 8-9 (2 cm); frames 5-7 are within the tolerance
    assert pe.stance_ok_fraction(pos, [0, 5, 10], ("start_right", "stop_left"), feet) == 0.3
    assert pe.stance_ok_fraction(pos, [0, 5, 10], ("left", "right"), feet, tolerance=0.06) == 1.0


def test_speed_styles_and_hips_offset(tmp_path):
    pe = _script()
    assert pe.speed_styles({"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0}) == {
        "a": "slow", "d": "fast", "b": "normal"}
    assert pe.speed_styles({"a": 1.0, "normal": 3.0, "c": 2.0, "d": 4.0}) == {
        "a": "slow", "d": "fast", "normal": "normal"}
    assert pe.speed_styles({"x": 1.2, "y": 0.8}) == {"y": "slow", "x": "fast"}
    assert pe.speed_styles({"x": 1.2}) == {}
    bvh = tmp_path / "a.bvh"
    bvh.write_text("HIERARCHY\nROOT joint_Root\n{\n  OFFSET 0 0 0\n  JOINT Hips\n  {\n"
                   "    OFFSET 0.83 94.04 -452.2\n  }\n}\nMOTION\nFrames: 0\n")
    assert pe.hips_offset(bvh) == "0.8,94.0,-452.2"


@pytest.mark.slow
def test_experiment_core_tiny(tmp_path):
    pe = _script()
    from jaxgait import synthetic_database

    db = synthetic_database(tmp_path / "db.h5", n_subjects=2, takes_per_style=1,
                            key=jax.random.key(1), progress=False)
    interps = (0.0, 1.0, 2.0)
    ex = pe.run_experiments(db, [("s01", "slow", "fast"), ("s02", "slow", "fast")],
                            interps=interps, n_steps=4, em_iterations=1, grid_points=5,
                            progress=False)
    assert len(ex.rows) == 2 * len(interps)
    for r in ex.rows:
        assert tuple(r) == pe.COLUMNS
        for k in pe.COLUMNS[2:]:
            assert np.isfinite(r[k]), (k, r)
    assert [(r["subject"], r["interp"]) for r in ex.rows] == [
        (s, t) for s in ("s01", "s02") for t in interps]
    for s in ("s01", "s02"):
        rs = {r["interp"]: r for r in ex.rows if r["subject"] == s}
        # the fast model walks faster with shorter steps than the slow one (data: slow < fast)
        assert rs[1.0]["speed"] > rs[0.0]["speed"]
        assert rs[1.0]["step_duration"] < rs[0.0]["step_duration"]
        # a walk synthesized from the slow model is closer to the recorded slow step than to
        # the recorded fast one, and vice versa
        assert rs[0.0]["dist_a_deg"] < rs[0.0]["dist_b_deg"]
        assert rs[1.0]["dist_b_deg"] < rs[1.0]["dist_a_deg"]
        # the walk's stance foot is (nearly always) the lowest foot at the anchors
        assert rs[0.0]["stance_ok_pct"] > 90 and rs[1.0]["stance_ok_pct"] > 90
    assert {a["style"] for a in ex.anchors} == {"slow", "fast"}
    assert [r["style"] for r in ex.individuality] == ["slow", "normal", "fast"]

    md = pe.write_results([ex], tmp_path / "results", command="test").read_text()
    summary = pe.summary_table(ex.rows).splitlines()
    assert len(summary) == 2 + len(interps) and all(line.count("|") == 10 for line in summary)
    full = pe.full_table(ex.rows).splitlines()
    assert len(full) == 2 + len(ex.rows) and all(line.count("|") == 12 for line in full)
    # synthesized speeds against the recorded medians of the anchors (synthetic data: close)
    for r in pe.speed_rows(ex):
        assert 0.8 < r["ratio_0"] < 1.25 and 0.8 < r["ratio_1"] < 1.25, r
        assert r["monotone"], r
    assert pe.speed_table(ex) in md
    assert pe.summary_table(ex.rows) in md and "n/a" not in md
    assert (tmp_path / "results" / "synthetic_speed_vs_interp.png").stat().st_size > 1000
