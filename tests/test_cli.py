"""The command line: every subcommand on a tiny synthetic database, errors, --help."""

from __future__ import annotations

import subprocess
import sys

import jax
import numpy as np
import pytest

import jaxgait
from jaxgait.cli import main


@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "db.h5"
    jaxgait.synthetic_database(path, n_subjects=2, takes_per_style=2, key=jax.random.key(3),
                               progress=False)
    return path


def test_help_everywhere():
    for cmd in ([], ["demo"], ["import"], ["train"], ["adapt"], ["synth"], ["info"]):
        out = subprocess.run([sys.executable, "-m", "jaxgait", *cmd, "--help"],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        assert "usage: jaxgait" in out.stdout


def test_bad_arguments_exit_nonzero(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["synth"])  # missing model and --out
    assert e.value.code == 2
    assert main(["info", str(tmp_path / "missing.h5")]) == 1
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    assert main(["info", str(junk)]) == 1
    assert "not an HDF5 file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["synth", str(junk), "--out", "x.bvh", "--steps", "1"])
    assert e.value.code == 2


def test_train_adapt_synth_info(tiny_db, tmp_path, capsys):
    avg = tmp_path / "avg.h5"
    bank = tmp_path / "bank.h5"
    assert main(["train", str(tiny_db), "--out", str(avg), "--iterations", "3"]) == 0
    assert main(["adapt", str(tiny_db), "--average", str(avg), "--out", str(bank)]) == 0
    assert main(["info", str(bank)]) == 0
    out = capsys.readouterr().out
    assert "a bank of (6,) models" in out and "s01/fast" in out
    assert main(["info", str(tiny_db)]) == 0
    assert "12 takes" in capsys.readouterr().out

    walk = tmp_path / "walk.bvh"
    assert main(["synth", str(bank), "--subject", "s01", "--interp", "0.5", "--steps", "6",
                 "--out", str(walk)]) == 0
    motion = jaxgait.read_bvh(walk)
    assert motion.skeleton.n_joints == 18 and motion.n_frames > 60
    # interp 0.5 between slow and fast: a speed between the two models' own walks.
    speeds = {}
    for t in (0.0, 0.5, 1.0):
        p = tmp_path / f"w{t}.bvh"
        assert main(["synth", str(bank), "--subject", "s01", "--interp", str(t), "--steps", "6",
                     "--out", str(p)]) == 0
        m = jaxgait.read_bvh(p)
        speeds[t] = jaxgait.walking_speed(m, jaxgait.detect_steps(m))
    assert speeds[0.0] < speeds[0.5] < speeds[1.0]

    assert main(["synth", str(bank), "--subject", "nobody", "--out", str(walk)]) == 1
    assert "no model for subject 'nobody'" in capsys.readouterr().err
    assert main(["synth", str(bank), "--out", str(walk)]) == 1
    assert "--subject" in capsys.readouterr().err


def test_import_folder_with_mapping(tmp_path, capsys):
    folder = tmp_path / "bvh"
    folder.mkdir()
    subject = jaxgait.synthetic_subject(0, key=jax.random.key(1))
    rows = ["file,subject,style"]
    for style in ("slow", "fast"):
        motion, _ = jaxgait.synthetic_take(subject, style, take=0, key=jax.random.key(2))
        jaxgait.write_bvh(folder / f"{style}.bvh", motion)
        rows.append(f"{style}.bvh,anna,{style}")
    (folder / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    rows.append("broken.bvh,anna,normal")
    mapping = tmp_path / "takes.csv"
    mapping.write_text("\n".join(rows) + "\n")
    out = tmp_path / "imported.h5"
    assert main(["import", str(folder), "--mapping", str(mapping), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "1 file(s) could not be used" in text and "broken.bvh" in text
    with jaxgait.GaitDatabase.open(out) as db:
        assert db.styles == ["fast", "slow"] and db.subjects == ["anna"]
        take = db.load(db.takes(style="slow")[0])
        assert take.steps.labels[0].startswith("start_") and take.steps.n_steps >= 4
        assert np.all(np.isfinite(take.motion.rotations))
    bad = tmp_path / "bad.csv"
    bad.write_text("path,who\nx.bvh,anna\n")
    assert main(["import", str(folder), "--mapping", str(bad), "--out", str(out)]) == 1
    assert "file,subject,style" in capsys.readouterr().err
