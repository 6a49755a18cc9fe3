"""GaitDatabase: round trip, filters, schema checks, atomic writes (SIGKILL mid-write)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

import jaxgait
from jaxgait import StepSegmentation
from jaxgait.io.database import GaitDatabase, TakeKey


def _take(rng, frames=24, joints=3):
    skel = jaxgait.Skeleton(
        [f"j{i}" for i in range(joints)], [-1] + list(range(joints - 1)),
        rng.normal(size=(joints, 3)), (joints - 1,), rng.normal(size=(1, 3)),
    )
    motion = jaxgait.Motion(skel, 30.0, rng.normal(size=(frames, 3)),
                            rng.normal(size=(frames, joints, 3)))
    steps = StepSegmentation(np.array([0, 9, frames]), ("start_left", "stop_right"),
                             rng.random((frames, 2)) > 0.5)
    return motion, steps


def test_round_trip_and_filters(tmp_path, rng):
    path = tmp_path / "db.h5"
    stored = {}
    with GaitDatabase.create(path, attrs={"origin": "test"}) as db:
        for subject in ("s01", "s02"):
            for style in ("slow", "fast"):
                for take in range(2):
                    m, s = _take(rng)
                    db.add_take(m, s, subject=subject, style=style, take=take,
                                attrs={"speed": float(rng.random())})
                    stored[(subject, style, take)] = (m, s)
        assert not path.exists()  # nothing visible until the block ends
    with GaitDatabase.open(path) as db:
        assert len(db) == 8
        assert db.subjects == ["s01", "s02"] and db.styles == ["fast", "slow"]
        assert db.attrs == {"origin": "test"}
        assert db.takes(subject="s02", style="slow") == [
            TakeKey("s02", "slow", 0), TakeKey("s02", "slow", 1)]
        for key in db.takes():
            take = db.load(key)
            m, s = stored[tuple(key)]
            np.testing.assert_array_equal(take.motion.rotations, m.rotations)
            np.testing.assert_array_equal(take.motion.root_positions, m.root_positions)
            assert take.motion.skeleton == m.skeleton and take.motion.fps == m.fps
            np.testing.assert_array_equal(take.steps.boundaries, s.boundaries)
            np.testing.assert_array_equal(take.steps.contacts, s.contacts)
            assert take.steps.labels == s.labels and "speed" in take.attrs


def test_update_appends_and_abandoned_write_keeps_old(tmp_path, rng):
    path = tmp_path / "db.h5"
    with GaitDatabase.create(path) as db:
        db.add_take(*_take(rng), subject="a", style="x", take=0)
    with GaitDatabase.update(path) as db:
        db.add_take(*_take(rng), subject="b", style="x", take=0)
    with pytest.raises(RuntimeError):
        with GaitDatabase.update(path) as db:
            db.add_take(*_take(rng), subject="c", style="x", take=0)
            raise RuntimeError("crash in the middle")
    with GaitDatabase.open(path) as db:
        assert db.subjects == ["a", "b"]
    assert sorted(os.listdir(tmp_path)) == ["db.h5"]  # no temporary file left behind


def test_bad_files_give_clear_errors(tmp_path, rng):
    with pytest.raises(jaxgait.DatabaseError, match="no such database"):
        GaitDatabase.open(tmp_path / "missing.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(jaxgait.DatabaseError, match="not a readable HDF5"):
        GaitDatabase.open(junk)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(jaxgait.DatabaseError, match="not a jaxgait database"):
        GaitDatabase.open(other)
    newer = tmp_path / "newer.h5"
    with GaitDatabase.create(newer) as db:
        db.add_take(*_take(rng), subject="a", style="x", take=0)
    with h5py.File(newer, "r+") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(jaxgait.SchemaVersionError, match="schema version 99"):
        GaitDatabase.open(newer)
    path = tmp_path / "db.h5"
    with GaitDatabase.create(path) as db:
        db.add_take(*_take(rng), subject="a", style="x", take=0)
        with pytest.raises(jaxgait.DatabaseError, match="exists already"):
            db.add_take(*_take(rng), subject="a", style="x", take=0)
        with pytest.raises(jaxgait.DatabaseError, match="subject"):
            db.add_take(*_take(rng), subject="a/b", style="x", take=1)
    with pytest.raises(jaxgait.DatabaseError, match="exists already"):
        GaitDatabase.create(path)
    with h5py.File(path, "r+") as f:
        del f["takes/a/x/0/rotations"]
    with GaitDatabase.open(path) as db:
        with pytest.raises(jaxgait.DatabaseError, match="missing field"):
            db.load(("a", "x", 0))
        with pytest.raises(jaxgait.DatabaseError, match="not in the database"):
            db.load(("zz", "x", 0))


_WRITER = textwrap.dedent(
    """
    import sys, numpy as np, jaxgait
    from jaxgait import StepSegmentation
    from jaxgait.io.database import GaitDatabase
    rng = np.random.default_rng(int(sys.argv[2]))
    skel = jaxgait.Skeleton(["a", "b"], [-1, 0], np.ones((2, 3)))
    with GaitDatabase.update(sys.argv[1]) as db:
        print("writing", flush=True)
        for i in range(100000):
            m = jaxgait.Motion(skel, 30.0, rng.normal(size=(200, 3)), rng.normal(size=(200, 2, 3)))
            s = StepSegmentation(np.array([0, 100, 200]), ("start_left", "stop_right"),
                                 np.zeros((200, 2), bool))
            db.add_take(m, s, subject="new", style="x", take=i)
    """
)


def test_sigkill_mid_write_leaves_previous_file_complete(tmp_path, rng):
    path = tmp_path / "db.h5"
    with GaitDatabase.create(path) as db:
        db.add_take(*_take(rng), subject="old", style="x", take=0)
    before = path.read_bytes()
    for i, delay in enumerate((0.05, 0.3, 0.8)):
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path), str(i)],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "writing"
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert path.read_bytes() == before
        with GaitDatabase.open(path) as db:
            assert db.takes() == [TakeKey("old", "x", 0)]
            db.load(db.takes()[0])


@pytest.mark.realdata
def test_build_database_from_real_files_reports_failures(tmp_path, bandai_dir, capsys):
    from jaxgait import build_database, detect_steps, normalize_heading, read_bvh

    d2 = bandai_dir / "dataset-2"
    good = [d2 / "dataset-2_walk_normal_001.bvh", d2 / "dataset-2_walk_active_001.bvh",
            d2 / "dataset-2_walk_normal_002.bvh"]
    broken = tmp_path / "broken.bvh"
    broken.write_bytes(good[0].read_bytes()[:20000])
    entries = [(good[0], "s1", "normal"), (broken, "s1", "normal"), (good[1], "s1", "fast"),
               (tmp_path / "missing.bvh", "s2", "slow"), (good[2], "s1", "normal")]
    out = tmp_path / "real.h5"
    report = build_database(out, entries, progress=False)
    assert [p for p, _ in report.failures] == [str(broken), str(tmp_path / "missing.bvh")]
    assert "broken.bvh, line" in report.failures[0][1]
    assert "broken.bvh" in capsys.readouterr().out  # printed, not silently dropped
    with GaitDatabase.open(out) as db:
        assert db.takes() == [TakeKey("s1", "fast", 0), TakeKey("s1", "normal", 0),
                              TakeKey("s1", "normal", 1)]
        take = db.load(TakeKey("s1", "normal", 1))
    # Stored = read -> normalise -> detect, independently recomputed here.
    motion = normalize_heading(read_bvh(good[2]))
    np.testing.assert_allclose(take.motion.root_positions, motion.root_positions, atol=1e-12)
    np.testing.assert_array_equal(take.steps.boundaries, detect_steps(motion).boundaries)
    assert take.steps.labels == detect_steps(motion).labels
    assert take.motion.length_unit == "cm (inferred)"
    # Walks along +Z from the origin (normal_002 walks towards -Z in the file).
    raw = read_bvh(good[2]).root_positions
    assert raw[-1, 2] - raw[0, 2] < -5.0
    end = take.motion.root_positions[-1]
    assert end[2] > 8.0 and abs(end[0]) < 1e-9
    np.testing.assert_allclose(take.motion.root_positions[0, [0, 2]], 0.0, atol=1e-12)


def test_build_database_checks_entries_and_options_before_reading(tmp_path):
    """Caller mistakes are refused once, up front, naming the entry or option; no file is
    read and nothing is written."""
    from jaxgait import ConfigurationError, DatabaseError, build_database

    good = tmp_path / "a.bvh"  # never read: every call below fails before
    out = tmp_path / "db.h5"
    for entries, needles in [
        ([(good, "s01")], ["entry 0", "(bvh_path, subject, style)"]),
        ("abc", ["single str"]),
        ([(good, "s01", "slow"), (good, None, "slow")], ["entry 1", "subject", "None"]),
        ([(good, "s01", " ")], ["entry 0", "style"]),
        ([(good, "s01", "slow"), (tmp_path / "." / "a.bvh", "s02", "fast")],
         ["entry 1", "file of entry 0", "list each take once"]),
        ([], ["no entries"]),
    ]:
        with pytest.raises(DatabaseError) as info:
            build_database(out, entries, progress=False)
        for n in needles:
            assert n in str(info.value), (n, str(info.value))
    for options, needle in [({"length_unit": "furlong"}, "furlong"), ({"fps": -5}, "fps=-5"),
                            ({"up_axis": "w"}, "up_axis='w'")]:
        with pytest.raises(ConfigurationError, match=needle):
            build_database(out, [(good, "s01", "slow")], progress=False, **options)
    folder = tmp_path / "adir"
    folder.mkdir()
    with pytest.raises(DatabaseError, match="is a folder"):
        build_database(folder, [(good, "s01", "slow")], progress=False, overwrite=True)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["adir"]


def test_build_database_that_stores_nothing_writes_nothing(tmp_path, rng, capsys):
    """When no file can be used the report says so and an existing database stays as it was
    (byte for byte), instead of being replaced by an empty one."""
    from jaxgait import build_database

    out = tmp_path / "db.h5"
    with GaitDatabase.create(out) as db:
        db.add_take(*_take(rng), subject="s01", style="normal", take=0)
    before = out.read_bytes()
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n")
    report = build_database(out, [(broken, "s02", "slow"), (tmp_path / "missing.bvh", "s02",
                                                             "fast")],
                            overwrite=True, progress=False)
    assert not report.written and report.stored == [] and len(report.failures) == 2
    assert "nothing written" in str(report) and "nothing written" in capsys.readouterr().out
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.bvh", "db.h5"]  # no temp
    fresh = tmp_path / "fresh.h5"
    assert not build_database(fresh, [(broken, "s02", "slow")], progress=False).written
    assert not fresh.exists()


def test_load_with_a_malformed_key_is_a_caller_error(tmp_path, rng):
    out = tmp_path / "db.h5"
    with GaitDatabase.create(out) as db:
        db.add_take(*_take(rng), subject="s01", style="normal", take=0)
    with GaitDatabase.open(out) as db:
        for key in [("s01",), ("s01", "normal", "x"), None]:
            with pytest.raises(jaxgait.DatabaseError, match="a take key is") as info:
                db.load(key)
            assert "damaged" not in str(info.value)
        assert db.load(("s01", "normal", 0)).motion.n_frames == 24
