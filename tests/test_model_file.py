"""save_model / load_model: round trips, banks, schema checks, damaged files, atomic writes."""

from __future__ import annotations

import h5py
import jax
import numpy as np
import pytest

import jaxgait
from jaxgait.io import model_file
from jaxgait.io.model_file import load_model, load_model_metadata, save_model


def small_model(rng, *, joints=2, batch=(), dtype=np.float32) -> jaxgait.GaitModel:
    names = tuple(f"j{i}" for i in range(joints))
    parents = (-1,) + tuple(range(joints - 1))
    skel = jaxgait.Skeleton(names, parents, rng.normal(size=(joints, 3)), (joints - 1,),
                            rng.normal(size=(1, 3)))
    F = 9 * joints
    sh = batch + (6, 5)
    return jaxgait.GaitModel(
        (rng.uniform(3, 9, sh)).astype(dtype),
        (rng.uniform(1, 4, sh)).astype(dtype),
        rng.normal(size=sh + (F,)).astype(dtype),
        rng.uniform(0.1, 2, sh + (F,)).astype(dtype),
        fps=30.0,
        offsets=np.broadcast_to(skel.offsets, batch + skel.offsets.shape).astype(dtype),
        end_site_offsets=np.broadcast_to(skel.end_site_offsets, batch + (1, 3)).astype(dtype),
        joint_names=names, parents=parents, end_site_parents=(joints - 1,),
    )


def assert_same(a: jaxgait.GaitModel, b: jaxgait.GaitModel):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb  # static fields (names, parents, fps, windows) identical
    for x, y in zip(la, lb):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_round_trip_exact(tmp_path, rng, batch):
    m = small_model(rng, batch=batch)
    path = save_model(tmp_path / "m.h5", m, metadata={"keys": [["s1", "slow"]]})
    back = load_model(path)
    assert_same(m, back)
    assert back.batch_shape == batch
    assert back.mean.dtype == np.float32
    assert load_model_metadata(path) == {"keys": [["s1", "slow"]]}
    # one dataset per array leaf, read independently with h5py
    with h5py.File(path, "r") as f:
        assert set(f["arrays"]) == {"duration_mean", "duration_variance", "mean", "variance",
                                    "offsets", "end_site_offsets", "source_frames",
                                    "stride_scale"}
        np.testing.assert_array_equal(f["arrays/mean"][...], np.asarray(m.mean))
        assert int(f.attrs["schema_version"]) == model_file.MODEL_SCHEMA_VERSION


def test_bank_index_after_load(tmp_path, rng):
    bank = small_model(rng, batch=(4,))
    back = load_model(save_model(tmp_path / "b.h5", bank))
    assert_same(bank[2], back[2])
    assert back[2].skeleton == bank[2].skeleton


def test_newer_schema_refused(tmp_path, rng):
    path = save_model(tmp_path / "m.h5", small_model(rng))
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = model_file.MODEL_SCHEMA_VERSION + 1
    with pytest.raises(jaxgait.SchemaVersionError, match="newer"):
        load_model(path)


@pytest.mark.parametrize("version", [0, 1])
def test_older_schema_says_why(tmp_path, rng, version):
    path = save_model(tmp_path / "m.h5", small_model(rng))
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = version
    with pytest.raises(jaxgait.SchemaVersionError, match="cannot be converted. Retrain"):
        load_model(path)


def test_model_file_keeps_the_convention_and_records_the_version(tmp_path, rng):
    m = small_model(rng)
    frames = np.broadcast_to(np.eye(3), m.source_frames.shape).copy()
    frames[0] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    m = m.replace(source_frames=frames, stride_scale=1.07, max_duration=24,
                  trained_steps=("left", "right"), feet=(("j1",), ("j0",)))
    path = save_model(tmp_path / "m.h5", m)
    back = load_model(path)
    np.testing.assert_array_equal(np.asarray(back.source_frames), np.asarray(m.source_frames))
    assert float(back.stride_scale) == pytest.approx(1.07)
    assert (back.max_duration, back.trained_steps, back.feet) == (
        24, ("left", "right"), (("j1",), ("j0",)))
    with h5py.File(path, "r") as f:
        assert f.attrs["jaxgait_version"] == jaxgait.__version__


def test_not_a_model_and_missing(tmp_path):
    with pytest.raises(jaxgait.ModelFileError, match="no such"):
        load_model(tmp_path / "absent.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(jaxgait.ModelFileError, match="not a jaxgait model"):
        load_model(tmp_path / "other.h5")
    # a database given where a model is expected says what it is and what to do with it
    with jaxgait.GaitDatabase.create(tmp_path / "db.h5"):
        pass
    with pytest.raises(jaxgait.ModelFileError, match="it is a gait database") as info:
        load_model(tmp_path / "db.h5")
    assert "jaxgait train" in str(info.value)


def test_truncated_file(tmp_path, rng):
    path = save_model(tmp_path / "m.h5", small_model(rng))
    data = path.read_bytes()
    (tmp_path / "t.h5").write_bytes(data[: len(data) // 3])
    with pytest.raises(jaxgait.ModelFileError):
        load_model(tmp_path / "t.h5")


def test_missing_dataset_and_group(tmp_path, rng):
    path = save_model(tmp_path / "m.h5", small_model(rng))
    with h5py.File(path, "a") as f:
        del f["arrays/variance"]
    with pytest.raises(jaxgait.ModelFileError, match="arrays/variance"):
        load_model(path)
    with h5py.File(path, "a") as f:
        del f["arrays"]
    with pytest.raises(jaxgait.ModelFileError, match="/arrays group"):
        load_model(path)


def test_wrong_shape(tmp_path, rng):
    path = save_model(tmp_path / "m.h5", small_model(rng))
    with h5py.File(path, "a") as f:
        del f["arrays/mean"]
        f["arrays/mean"] = np.zeros((6, 5, 7), np.float32)
    with pytest.raises(jaxgait.ModelFileError, match="do not form a GaitModel"):
        load_model(path)


def test_atomic_write_keeps_old_file(tmp_path, rng, monkeypatch):
    m1, m2 = small_model(rng), small_model(rng)
    path = save_model(tmp_path / "m.h5", m1)

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(h5py.Group, "create_dataset", boom)
    with pytest.raises(RuntimeError):
        save_model(path, m2)
    monkeypatch.undo()
    assert_same(load_model(path), m1)  # the old model survived
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.h5"]  # no temp file left


def test_bad_metadata_and_type(tmp_path, rng):
    with pytest.raises(jaxgait.ModelFileError, match="json"):
        save_model(tmp_path / "m.h5", small_model(rng), metadata={"x": object()})
    with pytest.raises(jaxgait.ModelFileError, match="GaitModel"):
        save_model(tmp_path / "m.h5", {"mean": 1})
