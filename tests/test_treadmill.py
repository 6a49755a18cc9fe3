"""Walks recorded on a treadmill: the belt measured under the stance feet, and such takes stored
as the overground walk (``build_database(treadmill=...)``, ``jaxgait import --treadmill``).

Oracles: the synthetic walker, whose stance foot stands still by construction, put on a belt of
known velocity by ``tests/_rigs.on_treadmill`` (every world position moved by ``-v t``); the
overground walk it came from (its speed, its joints' heights and their horizontal travel,
which a turn about the vertical keeps); the real walks of ``../shared/data`` (recorded over
the floor; skipped with a reason when ../shared/data is absent).
"""

from __future__ import annotations

import dataclasses
import json
import math

import h5py
import jax
import numpy as np
import pytest
from _rigs import curved_walk, in_place, on_treadmill, start_mid_walk

import jaxgait
from jaxgait.cli import main
from jaxgait.errors import ConfigurationError


@pytest.fixture(scope="module")
def walk():
    motion, steps = jaxgait.synthetic_take(0, "normal", key=jax.random.key(4), n_steps=8)
    return start_mid_walk(motion, steps)


def _speed(motion) -> float:
    d = motion.root_positions[-1] - motion.root_positions[0]
    return math.hypot(d[0], d[2]) * motion.fps / (motion.n_frames - 1)


def _travel(motion) -> tuple[np.ndarray, np.ndarray]:
    """Joint heights and horizontal distances from the first frame's root: what a turn about
    the vertical and a shift of the start keep."""
    pos = motion.positions()
    start = motion.root_positions[0] * np.array([1.0, 0.0, 1.0])
    return pos[..., 1], np.linalg.norm((pos - start)[..., [0, 2]], axis=-1)


def test_an_overground_walk_has_no_belt(walk):
    assert np.abs(jaxgait.treadmill_belt(walk)).max() < 1e-9  # the stance foot stands
    assert not jaxgait.is_treadmill_walk(walk)
    same = jaxgait.from_treadmill(walk)
    np.testing.assert_allclose(same.root_positions, walk.root_positions, atol=1e-12)


def test_a_walk_in_a_circle_is_not_a_treadmill_walk():
    """A walk that comes back to where it started (net displacement ~0) still travels."""
    motion, _ = jaxgait.synthetic_take(0, "normal", key=jax.random.key(4), n_steps=12)
    loop = curved_walk(motion, turn_per_metre=2 * np.pi / 5.0)  # a 5 m circle
    assert _speed(loop) < 0.2  # net displacement over the take's duration: nearly none
    assert np.hypot(*jaxgait.treadmill_belt(loop)) < 0.05
    assert not jaxgait.is_treadmill_walk(loop)
    # even with stance feet creeping at 0.6 m/s: its path, not its net displacement, counts
    assert not jaxgait.is_treadmill_walk(loop, belt=[0.0, -0.6])


@pytest.mark.parametrize("heading", [0.0, 30.0, -120.0])
def test_the_belt_is_measured_and_taken_out(walk, heading):
    belt_walk = on_treadmill(walk, heading_deg=heading, drift=0.0)
    speed = _speed(walk)
    along = np.array([np.sin(np.deg2rad(heading)), np.cos(np.deg2rad(heading))])
    np.testing.assert_allclose(jaxgait.treadmill_belt(belt_walk), -speed * along, atol=1e-9)
    assert _speed(belt_walk) < 1e-9  # the root stays where it was
    assert jaxgait.is_treadmill_walk(belt_walk)
    back = jaxgait.from_treadmill(belt_walk)
    heights, travel = _travel(back)
    want_h, want_t = _travel(walk)
    np.testing.assert_allclose(heights, want_h, atol=1e-9)
    # the walker holds its stance foot on a heel/toe rocker, the rebuild a soft minimum of
    # heel, toe and tip (as tests/test_root.py: a few mm per hand-over)
    assert np.abs(travel - want_t).max() < 0.01  # over 3.7 m
    assert jaxgait.walking_speed(back) == pytest.approx(jaxgait.walking_speed(walk), rel=3e-3)


def test_a_belt_of_varying_speed_is_followed(walk):
    """The belt's speed varies (everything moves 8 cm back and forth along it): the stance
    feet, not a constant belt, say how far the walk went."""
    varying = on_treadmill(walk, drift=0.08)
    belt = jaxgait.treadmill_belt(varying)
    assert np.hypot(*belt) == pytest.approx(_speed(walk), rel=0.01)  # the median belt
    back = jaxgait.from_treadmill(varying)
    _, travel = _travel(back)
    _, want = _travel(walk)
    assert np.abs(travel - want).max() < 0.01  # of 3.7 m
    assert jaxgait.walking_speed(back) == pytest.approx(jaxgait.walking_speed(walk), rel=3e-3)
    t = np.arange(walk.n_frames) / walk.fps
    constant = dataclasses.replace(  # the constant belt's walk keeps the belt's variation
        varying, root_positions=varying.root_positions - np.outer(t, [belt[0], 0.0, belt[1]]))
    assert np.abs(_travel(constant)[1] - want).max() > 0.05


def test_an_in_place_export_is_walked_over_the_floor(walk):
    """Root held at one point on every frame: the stance foot slides back at the body's speed,
    which changes within each step."""
    held = in_place(walk)
    assert jaxgait.is_treadmill_walk(held)
    back = jaxgait.from_treadmill(held)
    assert jaxgait.walking_speed(back) == pytest.approx(jaxgait.walking_speed(walk), rel=3e-3)
    steps = jaxgait.detect_steps(back)
    want = jaxgait.detect_steps(walk)
    assert steps.labels == want.labels
    # the detector's contact thresholds see the last landing a frame apart
    assert np.abs(np.asarray(steps.boundaries) - want.boundaries).max() <= 1
    _, travel = _travel(back)
    assert np.abs(travel - _travel(walk)[1]).max() < 0.01


def test_step_detection_names_a_treadmill_walk(walk):
    with pytest.raises(jaxgait.TrainingDataError, match="treadmill walk: jaxgait.from_treadmill"):
        jaxgait.detect_steps(on_treadmill(walk, drift=0.0))


def test_from_treadmill_refuses_a_bad_belt(walk):
    for bad in ([1.0], [np.nan, 0.0], [[1.0, 2.0]]):
        with pytest.raises(jaxgait.ShapeError, match="belt"):
            jaxgait.from_treadmill(walk, bad)


def _entries(tmp_path, walk, n=2):
    entries = []
    for k in range(n):
        path = tmp_path / f"belt_{k}.bvh"
        jaxgait.write_bvh(path, on_treadmill(walk, heading_deg=20.0 * k, drift=0.0))
        entries.append((path, "anna", "normal"))
    return entries


def _belts(db_path):
    with h5py.File(db_path, "r") as f:
        out = []
        f.visititems(lambda name, obj: out.append(json.loads(obj.attrs["meta_treadmill_belt"]))
                     if "meta_treadmill_belt" in obj.attrs else None)
    return out


def test_build_database_stores_treadmill_takes_as_overground_walks(tmp_path, walk, capsys):
    entries = _entries(tmp_path, walk)
    report = jaxgait.build_database(tmp_path / "db.h5", entries, progress=False)
    assert report.failures == [] and len(report.stored) == 2
    assert [p for p, _ in report.treadmill] == [str(p) for p, _, _ in entries]
    for _, v in report.treadmill:
        assert v == pytest.approx(_speed(walk), rel=1e-6)
    assert "a treadmill or in-place walk (belt" in capsys.readouterr().out  # said, not silent
    assert len(_belts(tmp_path / "db.h5")) == 2
    with jaxgait.GaitDatabase.open(tmp_path / "db.h5") as db:
        for key in db.takes():
            take = db.load(key)
            assert jaxgait.walking_speed(take.motion, take.steps) == pytest.approx(
                jaxgait.walking_speed(walk), rel=0.01)
            assert len(take.steps.labels) >= 4
    # kept as recorded, the root never moves and no step is found: the takes cannot be used
    kept = jaxgait.build_database(tmp_path / "raw.h5", entries, treadmill=False, progress=False)
    assert kept.stored == [] and len(kept.failures) == 2 and kept.treadmill == []


def test_treadmill_true_moves_every_take_and_false_none(tmp_path, walk):
    ground = tmp_path / "ground.bvh"
    jaxgait.write_bvh(ground, walk)
    entries = [*_entries(tmp_path, walk, n=1), (ground, "anna", "fast")]
    forced = jaxgait.build_database(tmp_path / "on.h5", entries, treadmill=True, progress=False)
    assert [p for p, _ in forced.treadmill] == [str(p) for p, _, _ in entries]
    assert forced.treadmill[1][1] < 1e-6  # the overground take: no belt
    with jaxgait.GaitDatabase.open(tmp_path / "on.h5") as db:
        take = db.load(jaxgait.TakeKey("anna", "fast", 0))
    # rebuilt from its own stance feet, which stand: the same walk within a few mm
    assert _speed(take.motion) == pytest.approx(_speed(walk), rel=2e-3)
    off = jaxgait.build_database(tmp_path / "off.h5", entries, treadmill=np.False_,
                                 progress=False)
    assert off.treadmill == [] and len(off.stored) == 1  # the treadmill take has no step
    assert "no complete step" in off.failures[0][1] and "treadmill walk" in off.failures[0][1]


def test_overground_takes_are_left_alone(tmp_path, walk):
    ground = tmp_path / "ground.bvh"
    jaxgait.write_bvh(ground, walk)
    auto = jaxgait.build_database(tmp_path / "a.h5", [(ground, "anna", "normal")],
                                  progress=False)
    assert auto.treadmill == [] and _belts(tmp_path / "a.h5") == []
    with jaxgait.GaitDatabase.open(tmp_path / "a.h5") as db:
        stored = db.load(db.takes()[0]).motion
    np.testing.assert_allclose(_speed(stored), _speed(walk), rtol=1e-5)


@pytest.mark.parametrize("bad", ["yes", 1.2, 1, 0, None, "on"])
def test_a_bad_treadmill_option_is_refused_before_any_file_is_read(tmp_path, bad):
    with pytest.raises(ConfigurationError, match="treadmill"):
        jaxgait.build_database(tmp_path / "db.h5", [(tmp_path / "missing.bvh", "a", "b")],
                               treadmill=bad, progress=False)
    assert not (tmp_path / "db.h5").exists()


def test_the_real_walks_are_not_treadmill_walks(bandai_dir):
    files = sorted((bandai_dir / "dataset-2").glob("*.bvh"))
    files = files[::4] + sorted((bandai_dir.parent / "cmu-iclone").glob("*.bvh"))
    assert len(files) >= 8
    for f in files:
        motion = jaxgait.normalize_heading(jaxgait.read_bvh(f))
        belt = float(np.hypot(*jaxgait.treadmill_belt(motion)))
        assert belt < 0.16, (f.name, belt)  # measured 0.00-0.10 m/s: the feet's own slip
        assert not jaxgait.is_treadmill_walk(motion), f.name


def test_real_walks_put_on_a_belt_come_back_at_their_speed(bandai_dir, tmp_path):
    """A real walk put on a belt (its root's mean velocity taken out) or exported in place (its
    root held at its first position) is stored at 0.92-0.99 x its recorded speed (measured
    2026-12-24 on 14 walks, both ways alike): the stance feet set the speed, and the recorded
    ones creep forward by 0.00-0.16 m/s (the slip that GaitModel.stride_scale makes up for)."""
    files = sorted((bandai_dir.parent / "cmu-iclone").glob("*.bvh"))[:2] + sorted(
        (bandai_dir / "dataset-2").glob("*.bvh"))[::20]
    assert len(files) >= 3
    for f in files:
        motion = jaxgait.read_bvh(f)
        t = np.arange(motion.n_frames) / motion.fps
        root = np.array(motion.root_positions, dtype=np.float64)
        v = (root[-1] - root[0]) / t[-1]
        v[1] = 0.0
        belt = dataclasses.replace(motion, root_positions=root - np.outer(t, v))
        held = root.copy()
        held[:, [0, 2]] = root[0, [0, 2]]
        held = dataclasses.replace(motion, root_positions=held)
        speeds = []
        for name, m in (("ground", motion), ("belt", belt), ("held", held)):
            path = tmp_path / f"{name}_{f.name}"
            jaxgait.write_bvh(path, m)
            report = jaxgait.build_database(tmp_path / f"{name}.h5", [(path, "a", "w")],
                                            overwrite=True, progress=False)
            assert len(report.treadmill) == (name != "ground"), (f.name, report)
            with jaxgait.GaitDatabase.open(tmp_path / f"{name}.h5") as db:
                take = db.load(db.takes()[0])
            speeds.append(jaxgait.walking_speed(take.motion, take.steps))
        assert 0.9 < speeds[1] / speeds[0] < 1.01, (f.name, speeds)
        assert 0.9 < speeds[2] / speeds[0] < 1.01, (f.name, speeds)


def test_cli_import_treadmill(tmp_path, walk, capsys):
    entries = _entries(tmp_path, walk, n=1)
    mapping = tmp_path / "takes.csv"
    mapping.write_text("file,subject,style\n" + "".join(f"{p.name},anna,normal\n"
                                                         for p, _, _ in entries))
    rc = main(["import", str(tmp_path), "--mapping", str(mapping), "--out",
               str(tmp_path / "db.h5")])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "a treadmill or in-place walk (belt" in out + err and "--treadmill off" in out + err
    assert main(["info", str(tmp_path / "db.h5")]) == 0
    assert "treadmill: 1 takes recorded on a belt of" in capsys.readouterr().out
    assert main(["info", str(entries[0][0])]) == 0
    out = capsys.readouterr().out
    assert "a treadmill or in-place walk" in out and "not detected" not in out
    speed = float(out.split("speed   : ")[1].split(" m/s")[0])
    assert speed == pytest.approx(jaxgait.walking_speed(walk), abs=0.02)
    rc = main(["import", str(tmp_path), "--mapping", str(mapping), "--out",
               str(tmp_path / "off.h5"), "--treadmill", "off"])
    out, err = capsys.readouterr()
    assert rc == 1 and "no complete step" in err
    with pytest.raises(SystemExit) as e:
        main(["import", str(tmp_path), "--mapping", str(mapping), "--out",
              str(tmp_path / "x.h5"), "--treadmill", "fast"])
    assert e.value.code == 2
    assert "--treadmill" in capsys.readouterr().err
