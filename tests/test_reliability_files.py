"""Reliability of model and database files: damage gives a jaxgait error, a kill loses nothing.

- Damaged files (truncated at many offsets, random bytes overwritten, wrong schema version,
  missing groups/datasets/attributes, wrong shapes, the other kind of jaxgait file): every case
  loads (then with the right shapes) or raises a :class:`jaxgait.JaxgaitError` (ModelFileError /
  DatabaseError) that names the file; never a raw h5py ``OSError``/``RuntimeError`` or ``KeyError``.
- A model whose joint count does not fit the takes it is used with: a jaxgait error.
- SIGKILL of a process in the middle of :func:`save_model`, at many moments: the file on disk is
  always one complete model that was saved (oracle: the model regenerated from the seed stored
  in its metadata, compared exactly).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from types import SimpleNamespace

import h5py
import jax
import numpy as np
import pytest

import jaxgait
from jaxgait import GaitDatabase
from jaxgait.io.model_file import load_model, load_model_metadata, save_model

N_TRUNCATIONS = 40
N_CORRUPTIONS = 150
N_KILLS = 8


def small_model(seed: int, *, joints=2, batch=(), big=False) -> jaxgait.GaitModel:
    """A valid model drawn from ``seed`` (regenerable: the SIGKILL oracle)."""
    rng = np.random.default_rng(seed)
    names = tuple(f"j{i}" for i in range(joints))
    parents = (-1,) + tuple(range(joints - 1))
    offsets = rng.normal(size=(joints, 3))
    if big:
        batch = (400,)
    sh = batch + (6, 5)
    f = 9 * joints
    f32 = np.float32  # what a subprocess without x64 stores, too
    return jaxgait.GaitModel(
        rng.uniform(3, 9, sh).astype(f32), rng.uniform(1, 4, sh).astype(f32),
        rng.normal(size=sh + (f,)).astype(f32), rng.uniform(0.1, 2, sh + (f,)).astype(f32),
        fps=30.0, offsets=np.broadcast_to(offsets, batch + (joints, 3)).astype(f32),
        end_site_offsets=np.zeros(batch + (0, 3), f32),
        joint_names=names, parents=parents, end_site_parents=(),
    )


def assert_models_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _expect_clean(fn, path, allowed, what):
    """fn() returns normally or raises ``allowed`` naming ``path``; anything else fails."""
    try:
        return fn()
    except allowed as e:
        assert str(path) in str(e), f"{what}: message does not name the file: {e}"
        return e
    except Exception as e:  # noqa: BLE001 - the point of the test
        pytest.fail(f"{what}: raw {type(e).__name__}: {e}")


# ------------------------------------------------------------------------------- model files
def test_truncated_model_files(tmp_path):
    path = save_model(tmp_path / "m.h5", small_model(0, batch=(3,)))
    data = path.read_bytes()
    bad = tmp_path / "t.h5"
    cuts = np.unique(np.linspace(0, len(data) - 1, N_TRUNCATIONS).astype(int))
    for cut in cuts:
        bad.write_bytes(data[:cut])
        out = _expect_clean(lambda: load_model(bad), bad, jaxgait.ModelFileError, f"cut {cut}")
        assert isinstance(out, jaxgait.ModelFileError), f"a file cut at {cut} loaded"


def test_corrupted_model_files(tmp_path):
    """Random bytes overwritten: a clean error, or a model with the saved structure."""
    model = small_model(1, batch=(3,))
    path = save_model(tmp_path / "m.h5", model, metadata={"seed": 1})
    data = path.read_bytes()
    rng = np.random.default_rng(7)
    bad = tmp_path / "c.h5"
    outcomes = {"loaded": 0, "error": 0}
    for k in range(N_CORRUPTIONS):
        d = bytearray(data)
        for pos in rng.integers(0, len(d), 1 + k % 8):
            d[int(pos)] = int(rng.integers(256))
        bad.write_bytes(bytes(d))
        out = _expect_clean(lambda: load_model(bad), bad, jaxgait.ModelFileError, f"case {k}")
        if isinstance(out, jaxgait.GaitModel):
            outcomes["loaded"] += 1
            assert out.mean.shape == model.mean.shape and out.n_joints == model.n_joints
        else:
            outcomes["error"] += 1
        _expect_clean(lambda: load_model_metadata(bad), bad, jaxgait.ModelFileError,
                      f"metadata, case {k}")
    assert outcomes["error"] > 10 and outcomes["loaded"] > 10, outcomes


def _edit(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)


MODEL_DAMAGE = {
    "schema_version newer": lambda f: f.attrs.__setitem__("schema_version", 99),
    "schema_version 0": lambda f: f.attrs.__setitem__("schema_version", 0),
    "schema_version missing": lambda f: f.attrs.__delitem__("schema_version"),
    "schema_version a string": lambda f: f.attrs.__setitem__("schema_version", "one"),
    "format missing": lambda f: f.attrs.__delitem__("format"),
    "format wrong": lambda f: f.attrs.__setitem__("format", "jaxgait-database"),
    "/arrays missing": lambda f: f.__delitem__("arrays"),
    "/arrays/mean missing": lambda f: f.__delitem__("arrays/mean"),
    "/arrays/variance missing": lambda f: f.__delitem__("arrays/variance"),
    "/arrays/offsets missing": lambda f: f.__delitem__("arrays/offsets"),
    "/arrays a dataset": lambda f: (f.__delitem__("arrays"), f.create_dataset("arrays", data=1)),
    "mean wrong shape": lambda f: (f.__delitem__("arrays/mean"),
                                   f.create_dataset("arrays/mean", data=np.zeros((6, 5, 7)))),
    "variance wrong shape": lambda f: (f.__delitem__("arrays/variance"),
                                       f.create_dataset("arrays/variance", data=np.ones(3))),
    "duration_mean 1-d": lambda f: (f.__delitem__("arrays/duration_mean"),
                                    f.create_dataset("arrays/duration_mean", data=np.ones(30))),
    "mean of strings": lambda f: (f.__delitem__("arrays/mean"),
                                  f.create_dataset("arrays/mean", data=np.array([b"x"] * 3))),
    "offsets wrong joints": lambda f: (f.__delitem__("arrays/offsets"),
                                       f.create_dataset("arrays/offsets", data=np.zeros((5, 3)))),
    "joint_names missing": lambda f: f.attrs.__delitem__("joint_names"),
    "joint_names bad json": lambda f: f.attrs.__setitem__("joint_names", "[j0, "),
    "joint_names a number": lambda f: f.attrs.__setitem__("joint_names", "3"),
    "parents wrong length": lambda f: f.attrs.__setitem__("parents", "[-1, 0, 1]"),
    "parents cyclic": lambda f: f.attrs.__setitem__("parents", "[1, 0]"),
    "fps not a number": lambda f: f.attrs.__setitem__("fps", '"fast"'),
    "windows garbage": lambda f: f.attrs.__setitem__("windows", '"abc"'),
    "step_names wrong count": lambda f: f.attrs.__setitem__("step_names", '["a", "b"]'),
    "batch_shape bad json": lambda f: f.attrs.__setitem__("batch_shape", "[3"),
    "batch_shape wrong": lambda f: f.attrs.__setitem__("batch_shape", "[4]"),
    "/meta bad json": lambda f: f["meta"].attrs.__setitem__("seed", "{"),
}


@pytest.mark.parametrize("what", sorted(MODEL_DAMAGE))
def test_damaged_model_file(tmp_path, what):
    path = save_model(tmp_path / "m.h5", small_model(2), metadata={"seed": 2})
    _edit(path, MODEL_DAMAGE[what])
    out = _expect_clean(lambda: load_model(path), path, jaxgait.ModelFileError, what)
    meta = _expect_clean(lambda: load_model_metadata(path), path, jaxgait.ModelFileError, what)
    if what.startswith("schema_version n") or what == "schema_version 0":
        assert isinstance(out, jaxgait.SchemaVersionError)
    if what == "/meta bad json":
        assert isinstance(out, jaxgait.GaitModel) and isinstance(meta, jaxgait.ModelFileError)
    else:
        assert isinstance(out, jaxgait.ModelFileError), f"{what}: loaded {out!r}"


def test_wrong_kind_of_file(tmp_path):
    model_path = save_model(tmp_path / "m.h5", small_model(3))
    db_path = tmp_path / "db.h5"
    motion, steps = jaxgait.synthetic_take(0, "normal", n_steps=3, key=jax.random.key(0))
    with GaitDatabase.create(db_path) as db:
        db.add_take(motion, steps, subject="s", style="normal", take=0)
    text = tmp_path / "walk.bvh"
    text.write_text("HIERARCHY\n")
    for p in (db_path, text, tmp_path / "missing.h5", tmp_path):
        e = _expect_clean(lambda: load_model(p), p, jaxgait.ModelFileError, f"load_model({p})")
        assert isinstance(e, jaxgait.ModelFileError)
    for p in (model_path, text, tmp_path / "missing.h5", tmp_path):
        e = _expect_clean(lambda: GaitDatabase.open(p), p, jaxgait.DatabaseError, f"open({p})")
        assert isinstance(e, jaxgait.DatabaseError)


# --------------------------------------------------------------------------------- databases
@pytest.fixture(scope="module")
def database_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("db") / "db.h5"
    with GaitDatabase.create(path) as db:
        for i in range(2):
            motion, steps = jaxgait.synthetic_take(i, "normal", n_steps=3, key=jax.random.key(1))
            db.add_take(motion, steps, subject=f"s{i}", style="normal", take=0)
    return path.read_bytes()


def _read_everything(path):
    with GaitDatabase.open(path) as db:
        keys = db.takes()
        _ = db.subjects, db.styles, db.attrs
        return [db.load(k) for k in keys]


def test_truncated_and_corrupted_databases(tmp_path, database_bytes):
    bad = tmp_path / "bad.h5"
    data = database_bytes
    for cut in np.unique(np.linspace(0, len(data) - 1, N_TRUNCATIONS).astype(int)):
        bad.write_bytes(data[:cut])
        out = _expect_clean(lambda: _read_everything(bad), bad, jaxgait.DatabaseError,
                            f"cut {cut}")
        assert isinstance(out, jaxgait.DatabaseError)
    rng = np.random.default_rng(11)
    for k in range(N_CORRUPTIONS):
        d = bytearray(data)
        for pos in rng.integers(0, len(d), 1 + k % 8):
            d[int(pos)] = int(rng.integers(256))
        bad.write_bytes(bytes(d))
        out = _expect_clean(lambda: _read_everything(bad), bad, jaxgait.DatabaseError,
                            f"corruption {k}")
        if isinstance(out, list):  # the damage missed what is read: the takes are intact
            assert len(out) > 0
            for take in out:
                assert take.motion.rotations.shape[1:] == (18, 3)
        else:  # or it is refused, naming the file
            assert isinstance(out, jaxgait.DatabaseError)


DATABASE_DAMAGE = {
    "schema_version newer": lambda f: f.attrs.__setitem__("schema_version", 7),
    "schema_version missing": lambda f: f.attrs.__delitem__("schema_version"),
    "schema_version a string": lambda f: f.attrs.__setitem__("schema_version", "x"),
    "format wrong": lambda f: f.attrs.__setitem__("format", "jaxgait-model"),
    "/takes missing": lambda f: f.__delitem__("takes"),
    "rotations missing": lambda f: f.__delitem__("takes/s0/normal/0/rotations"),
    "skeleton missing": lambda f: f.__delitem__("takes/s0/normal/0/skeleton"),
    "fps missing": lambda f: f["takes/s0/normal/0"].attrs.__delitem__("fps"),
    "rotations wrong shape": lambda f: (
        f.__delitem__("takes/s0/normal/0/rotations"),
        f.create_dataset("takes/s0/normal/0/rotations", data=np.zeros((10, 4, 3)))),
    "root_positions wrong frames": lambda f: (
        f.__delitem__("takes/s0/normal/0/root_positions"),
        f.create_dataset("takes/s0/normal/0/root_positions", data=np.zeros((3, 3)))),
    "parents wrong": lambda f: (
        f.__delitem__("takes/s0/normal/0/skeleton/parents"),
        f.create_dataset("takes/s0/normal/0/skeleton/parents", data=np.arange(18))),
    "labels unknown": lambda f: (
        f.__delitem__("takes/s0/normal/0/labels"),
        f.create_dataset("takes/s0/normal/0/labels", data=np.array([b"hop"] * 3))),
    "take name not a number": lambda f: f.move("takes/s0/normal/0", "takes/s0/normal/zero"),
    "a take that is a dataset": lambda f: f.create_dataset("takes/s0/normal/5", data=1),
    "meta attribute bad json": lambda f: f["takes/s0/normal/0"].attrs.__setitem__("meta_x", "{"),
}


@pytest.mark.parametrize("what", sorted(DATABASE_DAMAGE))
def test_damaged_database(tmp_path, database_bytes, what):
    path = tmp_path / "db.h5"
    path.write_bytes(database_bytes)
    _edit(path, DATABASE_DAMAGE[what])
    out = _expect_clean(lambda: _read_everything(path), path, jaxgait.DatabaseError, what)
    if what.startswith("schema_version newer"):
        assert isinstance(out, jaxgait.SchemaVersionError)
    assert isinstance(out, jaxgait.DatabaseError), f"{what}: read {out!r}"


def test_unknown_step_label_and_wrong_joint_count_are_jaxgait_errors(tmp_path, database_bytes):
    """Database takes used with a model: unknown step names and a joint-count mismatch."""
    path = tmp_path / "db.h5"
    path.write_bytes(database_bytes)
    with GaitDatabase.open(path) as db:
        takes = [db.load(k) for k in db.takes()]
    from jaxgait import validate_training_takes

    model = small_model(4, joints=2)  # 2 joints; the database has 18
    with pytest.raises(jaxgait.TrainingDataError, match=r"s0/normal/0.*18 joints.*2 joints"):
        validate_training_takes(takes, n_states=5, model=model)
    # a take whose labels are not the model's step names (StepSegmentation and the database
    # refuse such labels; Take-like objects built by hand are checked by the validation)
    steps = SimpleNamespace(boundaries=takes[0].steps.boundaries,
                            labels=("hop",) * len(takes[0].steps.labels))
    bad = jaxgait.Take(takes[0].key, takes[0].motion, steps)
    with pytest.raises(jaxgait.TrainingDataError, match=r"s0/normal/0.*'hop'"):
        validate_training_takes([bad], n_states=5)


# ------------------------------------------------------------------------- SIGKILL mid-write
_SAVER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, sys.argv[3])
    from test_reliability_files import small_model
    from jaxgait.io.model_file import save_model
    models = [small_model(s, big=True) for s in (100, 101)]
    print("saving", flush=True)
    for i in range(100000):
        seed = 100 + i % 2
        save_model(sys.argv[1], models[i % 2], metadata={"seed": seed, "round": i})
    """
)


def test_sigkill_during_save_model_keeps_a_complete_model(tmp_path):
    """Kill a process looping over save_model at many moments: always a complete model."""
    path = tmp_path / "m.h5"
    save_model(path, small_model(99, big=True), metadata={"seed": 99})
    expected = {s: small_model(s, big=True) for s in (99, 100, 101)}
    tests_dir = str(jaxgait.__file__).rsplit("/jaxgait/", 1)[0] + "/tests"
    seen = set()
    for k in range(N_KILLS):
        proc = subprocess.Popen([sys.executable, "-c", _SAVER, str(path), str(k), tests_dir],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "saving"
        time.sleep(0.02 + 0.37 * ((k * 7) % N_KILLS) / N_KILLS)  # spread over the write cycle
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
        seed = load_model_metadata(path)["seed"]
        assert_models_equal(load_model(path), expected[seed])
        seen.add(seed)
    leftovers = [p for p in tmp_path.iterdir() if p.name != "m.h5"]
    assert all(p.name.startswith(".m.h5.") and p.suffix == ".tmp" for p in leftovers)
    assert seen & {100, 101}, "no save ever completed before a kill (writer too slow?)"
