"""The command line, through ``jaxgait.cli.main`` (and subprocesses for --help and pipes).

One tiny average model and bank (1 subject x 3 styles x 2 takes, 2 EM iterations) are trained
once per test session through the command line itself and shared by the pytest-xdist workers
(the first worker trains, the others wait on a file lock), so every other test is seconds.
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib.metadata
import importlib.util
import io
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import h5py
import jax
import numpy as np
import pytest

import jaxgait
from jaxgait.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).with_name("jaxgait")
# the synthetic walker without its arms: a --joints selection that keeps every kept joint's
# ancestors (Hips is the root, Spine and Neck carry the head)
NO_ARMS = ("Hips,Spine,Neck,Head,LeftUpLeg,LeftLeg,LeftFoot,LeftToe,"
           "RightUpLeg,RightLeg,RightFoot,RightToe")
FEET = "LeftFoot+LeftToe,RightFoot+RightToe"


def run(capsys, *argv) -> tuple[int, str, str]:
    """``main(argv)`` -> (exit status, stdout, stderr); argparse's SystemExit is an exit status."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, *needles):
    """The error is ONE line, the last one on stderr (after any progress lines)."""
    assert rc != 0
    lines = err.strip().splitlines()
    errors = [line for line in lines if ": error: " in line]
    assert len(errors) == 1 and errors[0] == lines[-1], f"not one error line: {err!r}"
    assert errors[0].startswith("jaxgait") and "Traceback" not in err, err
    for n in needles:
        assert n in errors[0], f"{n!r} not in {errors[0]!r}"


def assert_plain(text):
    """What a log file or pipe receives: no carriage-return bars, no escape codes."""
    assert "\r" not in text and "\x1b" not in text, repr(text[:400])


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "db.h5"
    jaxgait.synthetic_database(path, n_subjects=1, takes_per_style=2, key=jax.random.key(3),
                               progress=False)
    return path


@pytest.fixture(scope="session")
def models(tmp_path_factory, worker_id):
    """(database, average, bank, stderr of train + adapt): trained once for all workers."""
    base = tmp_path_factory.getbasetemp()
    shared = (base.parent if worker_id != "master" else base) / "cli-models"
    shared.mkdir(exist_ok=True)
    db, avg, bank, log = (shared / n for n in ("db.h5", "avg.h5", "bank.h5", "log.json"))
    with open(shared / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not log.exists():
            jaxgait.synthetic_database(db, n_subjects=1, takes_per_style=2,
                                       key=jax.random.key(3), progress=False, overwrite=True)
            streams = {}
            for name, argv in (
                ("train", ["train", db, "--out", avg, "--iterations", "2",
                           "--joints", NO_ARMS, "--feet", FEET, "--overwrite"]),
                ("adapt", ["adapt", db, "--average", avg, "--out", bank, "--feet", FEET,
                           "--overwrite"]),
            ):
                out, err = io.StringIO(), io.StringIO()
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    rc = main([str(a) for a in argv])
                assert rc == 0, err.getvalue()
                streams[name] = {"out": out.getvalue(), "err": err.getvalue()}
            log.write_text(json.dumps(streams))
    return db, avg, bank, json.loads(log.read_text())


@pytest.fixture(scope="module")
def bvh_folder(tmp_path_factory):
    """Two synthetic takes as BVH (slow in metres, fast in centimetres) and a broken file."""
    folder = tmp_path_factory.mktemp("bvh")
    subject = jaxgait.synthetic_subject(0, key=jax.random.key(1))
    for style, unit in (("slow", "m"), ("fast", "cm")):
        motion, _ = jaxgait.synthetic_take(subject, style, take=0, key=jax.random.key(2))
        jaxgait.write_bvh(folder / f"{style}.bvh", motion, length_unit=unit)
    (folder / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    (folder / "good.csv").write_text("file,subject,style\nslow.bvh,anna,slow\nfast.bvh,anna,fast\n")
    (folder / "takes.csv").write_text((folder / "good.csv").read_text()
                                      + "broken.bvh,anna,normal\n")
    return folder


# ------------------------------------------------------------------------------ no model needed
def test_help_version_and_quiet_flags(capsys):
    for cmd in ([], ["demo"], ["import"], ["train"], ["adapt"], ["synth"], ["info"]):
        rc, out, _ = run(capsys, *cmd, "--help")
        assert rc == 0 and "usage: jaxgait" in out
        if cmd:
            assert "--quiet" in out
        if cmd and cmd[0] in ("demo", "import", "train", "adapt", "synth"):
            assert "--overwrite" in out, cmd
    rc, out, _ = run(capsys, "synth", "--help")
    assert "MP4" not in out and "mp4" not in out  # not advertised: the render extra has no ffmpeg
    rc, out, _ = run(capsys, "--version")
    assert rc == 0 and out.strip() == f"jaxgait {importlib.metadata.version('jaxgait')}"


def test_a_closed_pipe_ends_quietly(tmp_path, monkeypatch, capsys):
    """``jaxgait info walk.bvh | head -1``: the reader goes away; no traceback, exit 141."""
    motion, _ = jaxgait.synthetic_take(0, "normal", key=jax.random.key(0))
    path = tmp_path / "walk.bvh"
    jaxgait.write_bvh(path, motion)

    class ClosedPipe(io.StringIO):
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["info", str(path)]) == 141
    assert capsys.readouterr().err == ""


def test_cli_module_is_light():
    """cli.py alone (without the package __init__) imports neither jax nor numpy to --help."""
    code = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('cli_alone', "
        f"{str(ROOT / 'jaxgait/cli.py')!r})\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "m.build_parser().format_help()\n"
        "heavy = [n for n in ('jax', 'numpy', 'h5py', 'equinox', 'jaxgait') if n in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_help_imports_no_jax():
    """``jaxgait --help`` (and a usage error) answers without importing JAX, which is what keeps
    it fast; the time itself (under 0.5 s) is measured by benchmarks/bench_cli.py against
    ``python -c pass``, not asserted here (timings in tests flake under load)."""
    code = ("import sys\nfrom jaxgait.cli import main\n"
            "for argv in (['--help'], ['synth', '--help'], ['synth']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "print('JAX', 'jax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert "usage: jaxgait" in out.stdout, out.stdout + out.stderr
    assert out.stdout.strip().splitlines()[-1] == "JAX False", out.stdout[-500:]
    # the console script answers too
    res = subprocess.run([str(SCRIPT), "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "usage: jaxgait" in res.stdout


def test_commands_use_a_persistent_compilation_cache(tmp_path):
    """A command run points JAX's persistent compilation cache at $XDG_CACHE_HOME/jaxgait/xla
    (set before jax is imported, so it holds for the whole run), keeps a JAX_COMPILATION_CACHE_DIR
    of the user's, and JAXGAIT_COMPILATION_CACHE=0 turns it off. Oracle: jax.config in a fresh
    process after the CLI's setup, and compiled programs written into the folder."""
    code = ("import os\nfrom jaxgait import cli\ncli._use_compilation_cache()\n"
            "import jax, jax.numpy as jnp\n"
            "f = jax.jit(lambda x: jnp.linalg.norm(jnp.cumsum(x * 2.0)))\n"
            "f(jnp.ones(5)).block_until_ready()\n"
            "print('DIR', jax.config.jax_compilation_cache_dir)")
    base = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    base["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # cache even this tiny program

    def run_with(**env):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=120, env={**base, **env})
        assert out.returncode == 0, out.stderr[-2000:]
        return out.stdout.strip().splitlines()[-1].removeprefix("DIR ")

    expected = tmp_path / "cache" / "jaxgait" / "xla"
    assert run_with(XDG_CACHE_HOME=str(tmp_path / "cache")) == str(expected)
    assert expected.is_dir() and any(expected.iterdir())  # the program was written there
    assert run_with(XDG_CACHE_HOME=str(tmp_path / "cache"),
                    JAX_COMPILATION_CACHE_DIR=str(tmp_path / "mine")) == str(tmp_path / "mine")
    assert run_with(XDG_CACHE_HOME=str(tmp_path / "off"), JAXGAIT_COMPILATION_CACHE="0") == "None"
    assert not (tmp_path / "off").exists()


@pytest.mark.parametrize("argv, needles", [
    (["synth"], ["required", "--out"]),
    (["synth", "m.h5", "--out", "w.bvh", "--steps", "1"], ["--steps", "at least 2"]),
    (["synth", "m.h5", "--out", "w.bvh", "--length-unit", "furlong"], ["furlong", "cm"]),
    (["import", "f", "--mapping", "m.csv", "--out", "o.h5", "--feet", "LeftFoot"],
     ["--feet", "LeftFoot,RightFoot"]),
    (["import", "f", "--mapping", "m.csv", "--out", "o.h5", "--length-unit", "-3"],
     ["positive"]),
    (["import", "f", "--mapping", "m.csv", "--out", "o.h5", "--up-axis", "w"],
     ["--up-axis", "'w'", "y, z, x"]),
    (["synth", "m.h5", "--out", "w.bvh", "--interp", "nan"], ["--interp", "finite", "'nan'"]),
    (["synth", "m.h5", "--out", "w.bvh", "--speed", "-1"], ["--speed", "positive"]),
    (["import", "f", "--mapping", "m.csv", "--out", "o.h5", "--fps", "0"],
     ["--fps", "positive"]),
    (["train", "db.h5", "--out", "a.h5", "--joints", ","], ["--joints"]),
    (["train", "db.h5", "--out", "a.h5", "--iterations", "0"], ["at least 1"]),
    ([], ["COMMAND"]),
])
def test_argument_errors_are_one_line(argv, needles, capsys):
    rc, _, err = run(capsys, *argv)
    assert rc == 2
    assert_one_line_error(rc, err, *needles)


def test_file_errors_are_one_line(tiny_db, tmp_path, capsys):
    missing = tmp_path / "missing.h5"
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something-else"
    exists = tmp_path / "exists.h5"
    exists.write_text("x")
    cases = [
        (["info", missing], ["no such file"]),
        (["info", junk], ["neither a BVH file nor an HDF5 file"]),
        (["info", other], ["neither a jaxgait database nor a model"]),
        (["train", missing, "--out", tmp_path / "a.h5"], ["missing.h5", "no such"]),
        (["train", tiny_db, "--out", exists], ["exists already", "--overwrite"]),
        (["train", tiny_db, "--out", tmp_path / "a.h5", "--style", "jog"],
         ["no takes of style 'jog'", "styles: fast, normal, slow", "subjects: s01"]),
        (["train", tiny_db, "--out", tmp_path / "a.h5", "--joints", "Hips,Tail"],
         ["Tail"]),
        (["adapt", tiny_db, "--average", missing, "--out", tmp_path / "b.h5"], ["no such"]),
        (["synth", missing, "--out", tmp_path / "w.bvh"], ["no such model file"]),
        (["synth", tiny_db, "--out", tmp_path / "w.bvh", "--gif", tmp_path / "w.png"],
         [".gif"]),
        (["synth", tiny_db, "--out", tmp_path / "w.bvh", "--seed", "3"], ["--sample"]),
        (["import", tmp_path / "nofolder", "--mapping", missing, "--out", exists],
         ["no such folder"]),
        (["import", tmp_path, "--mapping", missing, "--out", tmp_path / "o.h5"],
         ["no such mapping file"]),
        (["demo", "--out", exists], ["is a file"]),
    ]
    from jaxgait.render import mp4_writer

    if mp4_writer() is None:
        cases.append((["synth", tiny_db, "--out", tmp_path / "w.bvh", "--gif",
                       tmp_path / "w.mp4"], ["imageio-ffmpeg"]))
    for argv, needles in cases:
        rc, _, err = run(capsys, *argv)
        assert rc == 1, (argv, err)
        assert_one_line_error(rc, err, *needles)
    # an earlier demo's outputs are not replaced without --overwrite
    demo = tmp_path / "demo"
    demo.mkdir()
    (demo / "summary.json").write_text("{}")
    rc, _, err = run(capsys, "demo", "--small", "--out", demo)
    assert_one_line_error(rc, err, "summary.json", "--overwrite")


def test_train_style_default(tiny_db, tmp_path, capsys):
    """No --style: 'normal'; a database without it and several styles: an error listing them;
    a database of one style: that style (said on stderr)."""
    def subset(path, styles):
        with jaxgait.GaitDatabase.open(tiny_db) as src, \
                jaxgait.GaitDatabase.create(path) as dst:
            for k in src.takes():
                if k.style in styles:
                    t = src.load(k)
                    dst.add_take(t.motion, t.steps, subject=k.subject, style=k.style, take=k.take)
        return path

    two = subset(tmp_path / "two.h5", ("slow", "fast"))
    rc, _, err = run(capsys, "train", two, "--out", tmp_path / "a.h5")
    assert_one_line_error(rc, err, "no 'normal' takes", "--style", "styles: fast, slow",
                          "subjects: s01")
    one = subset(tmp_path / "one.h5", ("fast",))
    rc, out, err = run(capsys, "train", one, "--out", tmp_path / "a.h5", "--iterations", "1")
    assert rc == 0, err
    assert "one style, 'fast': training on it" in err and "fast takes" in out
    assert_plain(err)
    assert jaxgait.load_model_metadata(tmp_path / "a.h5")["training"]["style"] == "fast"


def test_import_reports_each_failure_once(bvh_folder, tmp_path, capsys):
    out = tmp_path / "imported.h5"
    rc, stdout, err = run(capsys, "import", bvh_folder, "--mapping", bvh_folder / "takes.csv",
                          "--out", out)
    assert rc == 1
    both = stdout + err
    assert len([line for line in both.splitlines() if "broken.bvh" in line]) == 1, both
    assert not [line for line in both.splitlines() if line.lstrip().startswith("(")]  # no repr
    assert f"{bvh_folder / 'broken.bvh'}, line 3: the file ends" in err  # path: reason
    assert err.strip().splitlines()[-1] == (
        f"jaxgait import: error: 1 of 3 files could not be used (2 takes stored in {out})")
    assert_plain(err)
    with jaxgait.GaitDatabase.open(out) as db:
        assert db.styles == ["fast", "slow"] and db.subjects == ["anna"]
        take = db.load(db.takes(style="slow")[0])
        assert take.steps.labels[0].startswith("start_") and take.steps.n_steps >= 4
        slow_root = take.motion.root_positions
    # no silent overwrite; --overwrite replaces
    rc, _, err = run(capsys, "import", bvh_folder, "--mapping", bvh_folder / "good.csv",
                     "--out", out)
    assert_one_line_error(rc, err, "exists already", "--overwrite")
    rc, stdout, err = run(capsys, "import", bvh_folder, "--mapping", bvh_folder / "good.csv",
                          "--out", out, "--overwrite", "--feet", "LeftFoot,RightFoot")
    assert rc == 0 and "2 takes" in stdout, err
    # --length-unit: the metre file read as metres gives the same take; read as cm, 1/100
    rc, _, err = run(capsys, "import", bvh_folder, "--mapping", bvh_folder / "good.csv",
                     "--out", out, "--overwrite", "--length-unit", "m", "-q")
    assert rc == 0 and err == "", err
    with jaxgait.GaitDatabase.open(out) as db:
        np.testing.assert_allclose(db.load(db.takes(style="slow")[0]).motion.root_positions,
                                   slow_root, atol=1e-6)
    (bvh_folder / "slow_only.csv").write_text("file,subject,style\nslow.bvh,anna,slow\n")
    rc, _, err = run(capsys, "import", bvh_folder, "--mapping", bvh_folder / "slow_only.csv",
                     "--out", out, "--overwrite", "--length-unit", "0.01")
    if rc == 0:  # a 1.8 cm walker may still be segmented: then it is stored 100x smaller
        with jaxgait.GaitDatabase.open(out) as db:
            np.testing.assert_allclose(db.load(db.takes()[0]).motion.root_positions,
                                       slow_root / 100, atol=1e-6)
    else:
        assert "slow.bvh: " in err
    # a foot that the rig does not have: every file fails, named once each
    # and nothing replaces the database that is there (it is not overwritten by an empty one)
    with jaxgait.GaitDatabase.open(out) as db:
        before = db.takes()
    assert before
    rc, _, err = run(capsys, "import", bvh_folder, "--mapping", bvh_folder / "good.csv",
                     "--out", out, "--overwrite", "--feet", "Paw_L,RightFoot")
    assert_one_line_error(rc, err, "none of the 2 files could be used", "nothing written",
                          "kept as it was")
    assert err.count("Paw_L") >= 2
    with jaxgait.GaitDatabase.open(out) as db:
        assert db.takes() == before
    bad = tmp_path / "bad.csv"
    bad.write_text("path,who\nx.bvh,anna\n")
    rc, _, err = run(capsys, "import", bvh_folder, "--mapping", bad, "--out", out, "--overwrite")
    assert_one_line_error(rc, err, "file,subject,style")


def test_import_mapping_as_spreadsheets_write_it(bvh_folder, tmp_path, capsys):
    """A mapping saved by a spreadsheet (byte-order mark, CRLF, spaces around cells, capital
    header names, blank lines) imports; its mistakes name the mapping and the line they are on
    (counting blank lines), and a mapping that is not UTF-8 says so."""
    out = tmp_path / "db.h5"
    mapping = tmp_path / "m.csv"
    mapping.write_bytes(b"\xef\xbb\xbfFile , Subject,STYLE\r\n\r\n slow.bvh , anna , slow\r\n"
                        b"fast.bvh,anna,fast\r\n\r\n")
    rc, stdout, err = run(capsys, "import", bvh_folder, "--mapping", mapping, "--out", out)
    assert rc == 0 and "2 takes" in stdout, err
    with jaxgait.GaitDatabase.open(out) as db:
        assert db.subjects == ["anna"] and db.styles == ["fast", "slow"]
    cases = [
        (b"file,subject,style\n\n\n\nslow.bvh,,slow\n", ["m.csv, line 5", "empty"]),
        (b"file,subject,style\nslow.bvh,anna,slow\nfast.bvh,anna\n",
         ["m.csv, line 3", "2 values", "3 columns"]),
        (b"file,subject,style\nslow.bvh,anna,slow\n\nslow.bvh,bob,slow\n",
         ["m.csv, line 4", "slow.bvh is listed already on line 2"]),
        (b"file,subject,style\nslow.bvh,\xe9va,slow\n", ["m.csv", "not UTF-8", "UTF-8 CSV"]),
        (b"file;subject;style\nslow.bvh;anna;slow\n", ["file,subject,style"]),
    ]
    for data, needles in cases:
        mapping.write_bytes(data)
        rc, _, err = run(capsys, "import", bvh_folder, "--mapping", mapping, "--out",
                         tmp_path / "never.h5")
        assert rc == 1, (data, err)
        assert_one_line_error(rc, err, *needles)
        assert not (tmp_path / "never.h5").exists()


def test_import_through_a_pipe_prints_plain_lines(bvh_folder, tmp_path):
    """stderr a pipe (a log): stage lines, no tqdm bar, no carriage return or escape code."""
    out = subprocess.run(
        [str(SCRIPT), "import", str(bvh_folder), "--mapping", str(bvh_folder / "good.csv"),
         "--out", str(tmp_path / "p.h5")],
        capture_output=True, text=True, timeout=120, env={**os.environ, "TERM": "xterm"})
    assert out.returncode == 0, out.stderr
    assert "importing 2 BVH files" in out.stderr
    assert_plain(out.stderr)
    assert "it/s" not in out.stderr


def test_info_bvh(bvh_folder, capsys):
    rc, out, err = run(capsys, "info", bvh_folder / "fast.bvh")
    assert rc == 0, err
    motion = jaxgait.read_bvh(bvh_folder / "fast.bvh")
    steps = jaxgait.detect_steps(motion)
    assert f"{motion.n_frames} frames at {motion.fps:g} fps" in out
    assert f"({motion.n_frames / motion.fps:.2f} s)" in out
    assert f"joints  : {motion.skeleton.n_joints} (Hips, " in out
    assert f"length  : {motion.length_unit}" in out and "cm" in out
    assert "up axis : +Y (inferred from the body)" in out
    assert "feet    : left LeftFoot+LeftToe, right RightFoot+RightToe" in out
    assert f"steps   : {steps.n_steps} (start_" in out
    assert f"speed   : {jaxgait.walking_speed(motion, steps):.2f} m/s" in out
    rc, out, _ = run(capsys, "info", bvh_folder / "fast.bvh", "--length-unit", "cm")
    assert rc == 0 and "0.01 m per file unit" in out
    rc, _, err = run(capsys, "info", bvh_folder / "broken.bvh")
    assert_one_line_error(rc, err, "broken.bvh")


def test_info_database(tiny_db, capsys):
    rc, out, err = run(capsys, "info", tiny_db)
    assert rc == 0, err
    with jaxgait.GaitDatabase.open(tiny_db) as db:
        takes = list(db)
    frames = sum(t.motion.n_frames for t in takes)
    steps = sum(t.steps.n_steps for t in takes)
    assert "6 takes, 1 subjects, 3 styles" in out
    assert "styles   : fast, normal, slow" in out
    assert f"frames   : {frames} in all" in out and "fps      : 30" in out
    assert f"steps    : {steps} in all" in out and "length   : m" in out
    assert "up axis  : Y in the files (stored Y up)" in out
    assert "start_left" in out and "stop_right" in out
    table = out[out.index("takes per subject x style"):].splitlines()
    assert table[1].split() == ["subject", "fast", "normal", "slow"]
    assert table[2].split() == ["s01", "2", "2", "2"]


# ------------------------------------------------------------------------------ with models
def test_train_and_adapt_flags(models, capsys):
    db, avg, bank, streams = models
    assert_plain(streams["train"]["err"] + streams["adapt"]["err"])
    assert "EM iteration 1" in streams["train"]["err"]
    assert "adapting the average model to 3 groups" in streams["adapt"]["err"]
    assert "adapted 3/3 groups" in streams["adapt"]["err"]  # progress from inside the program
    average = jaxgait.load_model(avg)
    assert average.joint_names == tuple(NO_ARMS.split(","))  # --joints
    assert average.feet == (("LeftFoot", "LeftToe"), ("RightFoot", "RightToe"))  # --feet
    rc, out, err = run(capsys, "info", avg)
    assert rc == 0, err
    for field in ("one model", "joints        : 12 (Hips,", "fps           : 30",
                  "5 states each", "trained steps : start_left", "max_duration  : ",
                  "feet          : left LeftFoot+LeftToe", "stride_scale  : ",
                  f"jaxgait       : {importlib.metadata.version('jaxgait')}",
                  "training      : command=train", "style=normal", "max_iterations=2",
                  "length_unit=m", "up_axis=y"):
        assert field in out, (field, out)
    rc, out, err = run(capsys, "info", bank)
    assert rc == 0, err
    assert "a bank of 3 models" in out
    assert "keys          : 3 (subject x style): s01/fast, s01/normal, s01/slow" in out
    assert "command=adapt" in out and "joints        : 12" in out
    # the bank is not an average model; other feet than the model's are refused
    rc, _, err = run(capsys, "adapt", db, "--average", bank, "--out", bank.with_name("x.h5"))
    assert_one_line_error(rc, err, "found a bank of 3 models")
    rc, _, err = run(capsys, "adapt", db, "--average", avg, "--out", bank.with_name("x.h5"),
                     "--feet", "LeftToe,RightToe")
    assert_one_line_error(rc, err, "LeftFoot+LeftToe", "jaxgait train --feet")


def test_synth_interp_quiet_and_units(models, tmp_path, capsys):
    _, _, bank, _ = models
    speeds = {}
    for t in (0.0, 0.5, 1.0):
        p = tmp_path / f"w{t}.bvh"
        rc, out, err = run(capsys, "synth", bank, "--subject", "s01", "--interp", t,
                           "--steps", 6, "--out", p)
        assert rc == 0, err
        assert_plain(err)
        assert "synthesizing 6 steps" in err and f"wrote {p}" in out
        m = jaxgait.read_bvh(p)
        assert m.skeleton.n_joints == 12
        speeds[t] = jaxgait.walking_speed(m, jaxgait.detect_steps(m))
    assert speeds[0.0] < speeds[0.5] < speeds[1.0]
    # -q: only the result; --overwrite; --length-unit cm writes 100x the numbers
    p = tmp_path / "w0.5.bvh"
    rc, out, err = run(capsys, "synth", bank, "--subject", "s01", "--steps", 6, "--out", p, "-q")
    assert_one_line_error(rc, err, "exists already")
    cm = tmp_path / "cm.bvh"
    rc, out, err = run(capsys, "-q", "synth", bank, "--subject", "s01", "--steps", 6,
                       "--out", cm, "--length-unit", "cm")
    assert rc == 0 and err == "" and f"wrote {cm}" in out
    rc, out, err = run(capsys, "synth", bank, "--subject", "s01", "--steps", 6, "--out", p,
                       "--overwrite", "--quiet")
    assert rc == 0 and err == ""
    a, b = jaxgait.read_bvh(p, length_unit="m"), jaxgait.read_bvh(cm, length_unit="m")
    np.testing.assert_allclose(b.root_positions, 100 * a.root_positions, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(jaxgait.read_bvh(cm).root_positions, a.root_positions,
                               rtol=1e-5, atol=1e-7)  # inferred back as cm
    rc, _, err = run(capsys, "synth", bank, "--subject", "nobody", "--out", tmp_path / "n.bvh")
    assert_one_line_error(rc, err, "has no subject 'nobody'", "subjects: s01")
    assert "slow" not in err  # the style of a subject that is not there is not the problem
    rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--style-a", "brisk",
                     "--out", tmp_path / "n.bvh")
    assert_one_line_error(rc, err, "no model for subject 's01', style 'brisk'",
                          "styles of 's01': fast, normal, slow")
    rc, _, err = run(capsys, "synth", bank, "--out", tmp_path / "n.bvh")
    assert_one_line_error(rc, err, "--subject", "subjects: s01")


def test_z_up_files_import_and_walks_write_back_z_up(models, tmp_path, capsys):
    from _rigs import up_axis, write_rig_bvh

    subject = jaxgait.synthetic_subject(0, key=jax.random.key(1))
    motion, _ = jaxgait.synthetic_take(subject, "slow", take=0, key=jax.random.key(2))
    path = write_rig_bvh(tmp_path / "zup.bvh", up_axis(motion, "z"), "cm")
    rc, out, err = run(capsys, "info", path)
    assert rc == 0, err
    assert "up axis : +Z (inferred from the body), read as Y up" in out
    assert "steps   : " in out and "speed   : " in out
    (tmp_path / "m.csv").write_text("file,subject,style\nzup.bvh,anna,slow\n")
    rc, out, err = run(capsys, "import", tmp_path, "--mapping", tmp_path / "m.csv",
                       "--out", tmp_path / "db.h5")
    assert rc == 0, err
    rc, out, err = run(capsys, "info", tmp_path / "db.h5")
    assert "up axis  : Z in the files (stored Y up)" in out and "length   : cm (inferred)" in out
    # a bank whose training data was cm and Z up: synth writes its BVH in cm, Z up, by default
    _, _, bank, _ = models
    meta = jaxgait.load_model_metadata(bank)
    meta["training"]["average_training"].update(length_unit="cm", up_axis="z")
    zbank = jaxgait.save_model(tmp_path / "zbank.h5", jaxgait.load_model(bank), metadata=meta)
    for name, extra in (("z.bvh", []), ("y.bvh", ["--up-axis", "y", "--length-unit", "m"])):
        rc, out, err = run(capsys, "synth", zbank, "--subject", "s01", "--steps", 6,
                           "--out", tmp_path / name, *extra)
        assert rc == 0, err
    z = jaxgait.read_bvh(tmp_path / "z.bvh", up_axis="y", length_unit="cm")
    y = jaxgait.read_bvh(tmp_path / "y.bvh", up_axis="y", length_unit="m")
    np.testing.assert_allclose(z.root_positions[:, 2], y.root_positions[:, 1], atol=1e-6)
    np.testing.assert_allclose(z.root_positions[:, 1], -y.root_positions[:, 2], atol=1e-6)
    assert jaxgait.read_bvh(tmp_path / "z.bvh").up_axis == "z"


def test_synth_user_mistakes_are_one_line(models, tmp_path, capsys):
    db, avg, bank, _ = models
    rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--out",
                     tmp_path / "no_such_folder" / "w.bvh")
    assert_one_line_error(rc, err, "no_such_folder", "does not exist")
    rc, _, err = run(capsys, "train", db, "--out", tmp_path / "nowhere" / "a.h5")
    assert_one_line_error(rc, err, "nowhere", "does not exist")
    assert not (tmp_path / "nowhere").exists()
    rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--steps", 100000,
                     "--out", tmp_path / "long.bvh")
    assert_one_line_error(rc, err, "100000 steps", "GB", "fewer steps")
    rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--interp", "1e6",
                     "--out", tmp_path / "far.bvh")
    assert_one_line_error(rc, err, "non-finite poses", "interp")
    assert not (tmp_path / "far.bvh").exists() and not (tmp_path / "long.bvh").exists()


def test_library_warnings_print_as_one_line(tmp_path, capsys):
    """A warning raised inside a command reaches stderr as one 'warning:' line, without the
    source file and code line Python's default format adds."""
    from jaxgait import cli

    def warns(args):
        import warnings

        warnings.warn("first line\nsecond line", UserWarning, stacklevel=1)
        return 0

    parser = cli.build_parser()
    args = parser.parse_args(["info", str(tmp_path)])
    args.func = warns
    original = cli.build_parser
    try:
        cli.build_parser = lambda: type("P", (), {"parse_args": lambda self, argv: args})()
        rc = cli.main(["info", str(tmp_path)])
    finally:
        cli.build_parser = original
    err = capsys.readouterr().err
    assert rc == 0
    assert err.strip().splitlines() == ["jaxgait: warning: first line; second line"], err


def test_synth_sample_seed(models, tmp_path, capsys):
    _, _, bank, _ = models
    texts = {}
    for name, extra in (("mean", []), ("s1", ["--sample", "--seed", 1]),
                        ("s1b", ["--sample", "--seed", 1]), ("s2", ["--sample", "--seed", 2])):
        p = tmp_path / f"{name}.bvh"
        rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--steps", 6, "--out", p,
                         *extra)
        assert rc == 0, err
        texts[name] = p.read_text()
    assert texts["s1"] == texts["s1b"]  # the same seed, the same walk
    assert texts["s1"] != texts["s2"] and texts["s1"] != texts["mean"]
    assert "sampled, seed 2" in err


def test_synth_contacts(models, tmp_path, capsys):
    """--contacts on corrects the poses (a different walk than off, both valid BVH files whose
    poses read back); auto is off or on, whichever the walk needs."""
    _, _, bank, _ = models
    texts = {}
    for mode in ("off", "on", "auto"):
        p = tmp_path / f"{mode}.bvh"
        rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--steps", 4, "--interp", 2,
                         "--out", p, "--contacts", mode)
        assert rc == 0, err
        texts[mode] = p.read_text()
        assert jaxgait.read_bvh(p).n_frames > 0
    assert texts["on"] != texts["off"]
    assert texts["auto"] in (texts["on"], texts["off"])


def test_synth_first_foot(models, tmp_path, capsys):
    """--first-foot right: the right foot is the first to leave the floor (read back from the
    BVH file's own joints), the left one with the default."""
    _, _, bank, _ = models
    first = {}
    for foot in ("left", "right"):
        p = tmp_path / f"{foot}.bvh"
        extra = () if foot == "left" else ("--first-foot", "right")
        rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--steps", 4, "--out", p,
                         *extra)
        assert rc == 0, err
        motion = jaxgait.read_bvh(p)
        skel = motion.skeleton
        ankles = [a for a, _, _ in jaxgait.foot_joints(skel.names, skel.parents,
                                                       skel.end_site_parents)]
        height = motion.positions()[:, ankles, 1]  # (frames, [left, right])
        lifted = height - height[0] > 0.05 * (height.max() - height.min())
        frames = [int(np.argmax(lifted[:, k])) if lifted[:, k].any() else 10**9 for k in (0, 1)]
        first[foot] = ("left", "right")[int(np.argmin(frames))]
    assert first == {"left": "left", "right": "right"}


def test_synth_speed_and_gif(models, tmp_path, capsys):
    _, _, bank, _ = models
    walk = tmp_path / "walk.bvh"
    rc, out, err = run(capsys, "synth", bank, "--subject", "s01", "--speed", 50,
                       "--steps", 6, "--out", walk)
    assert_one_line_error(rc, err, "--speed 50 m/s cannot be reached", "reachable range is",
                          "interp -2 to 3")
    assert not walk.exists()
    lo, hi = (float(x) for x in err.split("reachable range is ")[1].split(" m/s")[0]
              .split(" to "))
    target = round(0.5 * (lo + hi), 2)
    gif = tmp_path / "walk.gif"
    rc, out, err = run(capsys, "synth", bank, "--subject", "s01", "--speed", target,
                       "--steps", 6, "--out", walk, "--gif", gif)
    assert rc == 0, err
    assert f"reaches {target:.2f} m/s" in out and f"wrote {gif}" in out
    assert "rendering" in err
    assert_plain(err)
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    m = jaxgait.read_bvh(walk)
    assert abs(jaxgait.walking_speed(m, jaxgait.detect_steps(m)) - target) < 0.1 * target


def _bvh_step_speeds(path) -> tuple[np.ndarray, tuple[str, ...]]:
    """Per-step speeds of a written walk, from the file alone: read back, steps detected on
    it, root chord between the detected boundaries over the step time (m/s)."""
    m = jaxgait.read_bvh(path)
    steps = jaxgait.detect_steps(m)
    b = np.asarray(steps.boundaries)
    d = np.diff(m.root_positions[np.minimum(b, m.n_frames - 1)], axis=0)
    return np.hypot(d[:, 0], d[:, 2]) * m.fps / np.diff(b), tuple(steps.labels)


def _readme_profile_line() -> list[str]:
    """The README's ``jaxgait synth ... --speed-profile`` command line, as written."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("## Command line", 1)[1].split("```text\n", 1)[1].split("```", 1)[0]
    lines = [line for line in block.splitlines()
             if line.startswith("jaxgait synth") and "--speed-profile" in line]
    assert len(lines) == 1, lines
    return shlex.split(lines[0].split("   ")[0])  # the command, before the column of comments


def test_synth_speed_profile_follows_its_targets(models, tmp_path, capsys, monkeypatch):
    """--speed-profile FROM:TO (a ramp over --steps) and V1,V2,... (one per step): every steady
    step of the written BVH walks within 5 % of its target (the bar fit_speed_profile meets,
    tests/test_profile.py), measured on the file with its own detected steps. The ramp is the
    README's command line, run as written (in a folder where bank.h5 is the test bank)."""
    _, _, bank, _ = models
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bank.h5").symlink_to(bank)
    argv = _readme_profile_line()
    assert argv[:2] == ["jaxgait", "synth"]
    spec = argv[argv.index("--speed-profile") + 1]
    ramp = tmp_path / argv[argv.index("--out") + 1]
    rc, out, err = run(capsys, *argv[1:])
    assert rc == 0, err
    assert_plain(err)
    assert "fitting 8 per-step interps" in err and f"wrote {ramp.name}" in out
    targets = np.linspace(*map(float, spec.split(":")), 8)
    speeds, labels = _bvh_step_speeds(ramp)
    assert len(labels) == 8 and labels[0].startswith("start_") and labels[-1].startswith("stop_")
    np.testing.assert_allclose(speeds[1:-1], targets[1:-1], rtol=0.05)
    # the printed table's interps rise with the ramp
    interps = [float(line.rsplit("|", 1)[1]) for line in out.splitlines()
               if line.strip()[:1].isdigit()]
    assert len(interps) == 8 and np.all(np.diff(interps[1:-1]) > 0)

    # a walk that speeds up and slows down again, one target per step (its length: the steps)
    there_and_back = [0.9, 1.1, 1.3, 1.5, 1.5, 1.3, 1.1, 0.9]
    walk = tmp_path / "there_and_back.bvh"
    rc, out, err = run(capsys, "-q", "synth", bank, "--subject", "s01", "--speed-profile",
                       ",".join(map(str, there_and_back)), "--out", walk)
    assert rc == 0 and err == "", err
    speeds, labels = _bvh_step_speeds(walk)
    assert len(labels) == 8
    np.testing.assert_allclose(speeds[1:-1], there_and_back[1:-1], rtol=0.05)
    assert np.argmax(speeds[1:-1]) in (2, 3)  # fastest in the middle

    # out of reach: one line naming the flag and the reachable range, nothing written
    far = tmp_path / "far.bvh"
    rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--speed-profile", "30:40",
                     "--out", far)
    assert_one_line_error(rc, err, "--speed-profile 30:40", "outside what these models walk at",
                          "m/s")
    assert rc == 1 and not far.exists()
    # nothing replaced without --overwrite (refused before any work)
    rc, _, err = run(capsys, *argv[1:])
    assert_one_line_error(rc, err, "exists already", "--overwrite")


@pytest.mark.parametrize("argv, needles, status", [
    (["--speed-profile", "0.8:x"], ["'x' is not a speed"], 2),
    (["--speed-profile", "0.8:1.2:1.6"], ["FROM:TO"], 2),
    (["--speed-profile", "1.0,-1.2,1.4"], ["positive"], 2),
    (["--speed-profile", "1.0,1.2"], ["at least 3 steps"], 2),
    (["--speed-profile", "1,1.2,1.4", "--steps", "5"], ["lists 3 speeds", "--steps is 5"], 1),
    (["--speed-profile", "0.9:1.5", "--steps", "2"], ["at least 3 steps"], 1),
    (["--speed-profile", "0.9:1.5", "--interp", "1"], ["drop --interp"], 1),
    (["--speed-profile", "0.9:1.5", "--speed", "1.2"], ["drop --speed"], 1),
    (["--speed-profile", "0.9:1.5", "--sample"], ["drop --sample"], 1),
    (["--speed-profile", "0.9:1.5", "--contacts", "on"], ["--contacts", "one interp"], 1),
    (["--interp", "1", "--contacts", "always"], ["--contacts", "invalid choice"], 2),
])
def test_synth_speed_profile_argument_errors(argv, needles, status, tiny_db, tmp_path, capsys):
    """Malformed or conflicting --speed-profile: one line naming the bad value, before any
    model is read (tiny_db is a database, not a model file: these fail earlier)."""
    rc, _, err = run(capsys, "synth", tiny_db, "--out", tmp_path / "w.bvh", *argv)
    assert rc == status, err
    assert_one_line_error(rc, err, *needles)


def test_synth_from_two_model_files(models, tmp_path, capsys):
    """MODEL --model-b B interpolates the two files: at --interp 1 the walk is B's, the same
    walk the bank gives for that subject and style; the speed range is the pair's."""
    _, _, bank, _ = models
    model = jaxgait.load_model(bank)
    keys = [tuple(k) for k in jaxgait.load_model_metadata(bank)["keys"]]
    a, b = tmp_path / "slow.h5", tmp_path / "fast.h5"
    jaxgait.save_model(a, model[keys.index(("s01", "slow"))])
    jaxgait.save_model(b, model[keys.index(("s01", "fast"))])
    walks = {}
    for name, argv in (("files", [a, "--model-b", b]), ("bank", [bank, "--subject", "s01"])):
        walks[name] = tmp_path / f"{name}.bvh"
        rc, _, err = run(capsys, "synth", *argv, "--interp", "1", "--steps", "4",
                         "--out", walks[name])
        assert rc == 0, err
    got, want = (jaxgait.read_bvh(walks[n]) for n in ("files", "bank"))
    np.testing.assert_allclose(got.rotations, want.rotations, atol=1e-6)
    np.testing.assert_allclose(got.root_positions, want.root_positions, atol=1e-6)
    # interp 0 of the files is the slow model: a different, slower walk
    rc, out, err = run(capsys, "synth", a, "--model-b", b, "--interp", "0", "--steps", "4",
                       "--out", tmp_path / "slow.bvh")
    assert rc == 0, err
    slow = jaxgait.read_bvh(tmp_path / "slow.bvh")
    assert jaxgait.walking_speed(slow, jaxgait.detect_steps(slow)) < jaxgait.walking_speed(
        got, jaxgait.detect_steps(got))
    rc, _, err = run(capsys, "synth", a, "--model-b", b, "--speed", "50", "--out",
                     tmp_path / "far.bvh")
    assert_one_line_error(rc, err, "cannot be reached with slow.h5 (interp 0) and fast.h5 "
                          "(interp 1)")
    rc, _, err = run(capsys, "synth", bank, "--subject", "s01", "--subject-b", "s01",
                     "--model-b", b, "--out", tmp_path / "x.bvh")
    assert_one_line_error(rc, err, "--subject-b", "no --model-b")


def test_speed_control_on_a_subject_with_one_style(models, tmp_path, capsys):
    """--speed-profile and --speed interpolate two models. A subject recorded at one speed
    only (as every CMU subject is) gets one line saying so and what to do instead (--subject-b:
    walk between two subjects), not a 'reachable speeds X to X m/s' range of a model
    interpolated with itself; nothing is written. Plain synthesis of that subject still walks
    its one model."""
    _, _, bank, _ = models
    model = jaxgait.load_model(bank)
    n = model.batch_shape[0]
    assert n >= 3, model.batch_shape
    out = tmp_path / "w.bvh"
    # every subject has one style: --subject-b is the way
    solo = tmp_path / "solo.h5"
    jaxgait.save_model(solo, model, metadata={"keys": [[f"p{i}", "walk"] for i in range(n)]})
    for flags in (["--speed-profile", "0.9:1.3"], ["--speed", "1.1"]):
        rc, _, err = run(capsys, "synth", solo, "--subject", "p1", *flags, "--out", out)
        assert_one_line_error(rc, err, flags[0], "interpolates two models",
                              "subject 'p1' has one style", "'walk'", "--subject-b")
        assert "reachable" not in err and "outside what" not in err
    # another subject has several: it is named
    mixed = tmp_path / "mixed.h5"
    keys = [["anna", "slow"], ["anna", "fast"]] + [[f"p{i}", "walk"] for i in range(2, n)]
    jaxgait.save_model(mixed, model, metadata={"keys": keys})
    rc, _, err = run(capsys, "synth", mixed, "--subject", "p2", "--speed-profile", "0.9:1.3",
                     "--out", out)
    assert_one_line_error(rc, err, "subject 'p2' has one style", "several styles (anna)",
                          "--subject-b")
    # a style asked for by name is never swapped for the subject's one style
    rc, _, err = run(capsys, "synth", mixed, "--subject", "p2", "--style-a", "brisk",
                     "--out", out)
    assert_one_line_error(rc, err, "no model for subject 'p2', style 'brisk'",
                          "styles of 'p2': walk")
    assert not out.exists()
    # the same style twice on a subject that has two
    rc, _, err = run(capsys, "synth", mixed, "--subject", "anna", "--style-a", "slow",
                     "--style-b", "slow", "--speed", "1.1", "--out", out)
    assert_one_line_error(rc, err, "--style-a and --style-b are both 'slow'", "fast, slow")
    # --subject-b: between two subjects of one style each (the speed range is theirs)
    rc, _, err = run(capsys, "synth", solo, "--subject", "p0", "--subject-b", "p2", "--speed",
                     "50", "--out", out)
    assert_one_line_error(rc, err, "cannot be reached with p0 walk (interp 0) and p2 walk "
                          "(interp 1)", "reachable range is")
    rc, _, err = run(capsys, "synth", solo, "--subject-b", "p2", "--out", out)
    assert_one_line_error(rc, err, "--subject-b", "--subject")
    assert not out.exists()
    # without speed control the one style is the walk
    rc, stdout, err = run(capsys, "synth", solo, "--subject", "p1", "--steps", "4",
                          "--out", out)
    assert rc == 0, err
    assert "p1 has one style, 'walk'" in stdout and f"wrote {out}" in stdout
    walk = jaxgait.read_bvh(out)
    assert walk.n_frames > 0


def test_progress_bars_need_no_ipywidgets():
    """In a notebook without ipywidgets, tqdm.auto warns 'IProgress not found' on import; the
    library's bars pick tqdm's text bar then and import nothing until a bar is made. Oracle:
    warnings raised in a fresh process that blocks ipywidgets and draws a bar."""
    code = ("import sys, warnings\nwarnings.simplefilter('error')\n"
            "sys.modules['ipywidgets'] = None  # not installed\n"
            "from jaxgait.internal import progress_bar\n"
            "assert 'tqdm' not in sys.modules\n"
            "import io\nbar = progress_bar(total=3, file=io.StringIO())\n"
            "bar.update(3); bar.close()\nprint(type(bar).__module__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "tqdm.std"


@pytest.mark.slow
def test_demo_small_runs_clean_and_walks_faster_with_interp(tmp_path):
    """``jaxgait demo --small`` as a user runs it (a subprocess; pictures off to save time): it
    exits 0, prints no warning about the library's own embedded data (issue 12 item 6: an
    18-group adaptation once ended one transform fit short of its test and warned), writes the
    models and walks it lists, and its walks speed up from each interp to the next, with the
    anchors (interp 0 and 1) within 10 % of the subject's recorded slow and fast speeds."""
    out = tmp_path / "demo"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-m", "jaxgait", "demo", "--small", "--no-render",
                           "--out", str(out)], capture_output=True, text=True, env=env,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "warning" not in proc.stderr.lower(), proc.stderr
    assert_plain(proc.stderr)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_models"] == 18
    speeds = [r["speed"] for r in summary["rows"]]
    assert np.all(np.diff(speeds) > 0), speeds
    by_t = {r["interp"]: r["speed"] for r in summary["rows"]}
    rec = summary["recorded_speed"]
    assert abs(by_t[0.0] / rec["slow"] - 1) < 0.10, (by_t, rec)
    assert abs(by_t[1.0] / rec["fast"] - 1) < 0.10, (by_t, rec)
    for name in ("average_model.h5", "adapted_models.h5", "synthetic_gait.h5"):
        assert (out / name).is_file(), name
    assert len(list((out / "walks").glob("*.bvh"))) == len(summary["rows"])
