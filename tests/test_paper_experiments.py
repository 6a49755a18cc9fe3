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


@pytest.mark.slow
def test_experiment_core_tiny(tmp_path):
    pe = _script()
    from jaxgait._synthetic import synthetic_database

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
    assert {a["style"] for a in ex.anchors} == {"slow", "fast"}
    assert [r["style"] for r in ex.individuality] == ["slow", "normal", "fast"]

    md = pe.write_results([ex], tmp_path / "results", command="test").read_text()
    summary = pe.summary_table(ex.rows).splitlines()
    assert len(summary) == 2 + len(interps) and all(line.count("|") == 9 for line in summary)
    full = pe.full_table(ex.rows).splitlines()
    assert len(full) == 2 + len(ex.rows) and all(line.count("|") == 11 for line in full)
    assert pe.summary_table(ex.rows) in md and "n/a" not in md
    assert (tmp_path / "results" / "synthetic_speed_vs_interp.png").stat().st_size > 1000
