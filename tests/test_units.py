"""Length units of BVH files: inference from the body's size, explicit units, writing on the
source rig's joint frames.

Oracles: the synthetic walker (known in metres) written in each unit and read back without a
unit; the real walks in ../shared/data (known to be cm, hips ~0.85-1 m above the feet); a small
independent parser of the written files (offsets and Euler channels, compared as rotations by
scipy) for the source-frames check.
"""

from __future__ import annotations

import dataclasses
import math
import re

import jax
import numpy as np
import pytest
from conftest import SHARED_DATA
from scipy.spatial.transform import Rotation

import jaxgait
from jaxgait import BVHError, read_bvh, write_bvh
from jaxgait.errors import ConfigurationError
from jaxgait.internal import change_frames
from jaxgait.io.bvh import LENGTH_UNITS

UNITS = ["m", "cm", "mm", "in", "ft", "cmu"]


@pytest.fixture(scope="module")
def walker() -> jaxgait.Motion:
    motion, _ = jaxgait.synthetic_take(
        jaxgait.synthetic_subject(0, key=jax.random.key(0)), "normal", key=jax.random.key(1)
    )
    return motion


def _hips_height(motion, axis=1) -> np.ndarray:
    return motion.positions()[:, motion.skeleton.index("Hips"), axis]


@pytest.mark.parametrize("unit", UNITS)
def test_walker_unit_is_inferred_in_every_unit(unit, walker, tmp_path):
    path = tmp_path / f"walk_{unit}.bvh"
    write_bvh(path, walker, length_unit=unit)
    motion = read_bvh(path)
    assert motion.length_unit == f"{unit} (inferred)"
    assert motion.length_scale == LENGTH_UNITS[unit]
    np.testing.assert_allclose(_hips_height(motion), _hips_height(walker), rtol=1e-6)
    # write_bvh's default is the unit the motion was read in: the same numbers come back.
    again = tmp_path / "again.bvh"
    write_bvh(again, motion)
    _same_numbers(again, path)


def test_inches_with_a_small_skeleton_are_not_centimetres(walker, tmp_path):
    # ~70 units tall: the old rule (tree size below 1000 units -> cm) read it as 0.7 m tall.
    path = tmp_path / "walk_in.bvh"
    write_bvh(path, walker, length_unit="inch")
    extent = np.ptp(walker.positions()[:, :, 1], axis=1).max() / 0.0254
    assert 10 < extent < 1000
    motion = read_bvh(path)
    assert motion.length_unit == "in (inferred)"
    np.testing.assert_allclose(_hips_height(motion), _hips_height(walker), rtol=1e-6)
    assert 0.9 < float(np.median(_hips_height(motion))) < 1.1


def _z_up(motion: jaxgait.Motion) -> jaxgait.Motion:
    """The motion turned so that +Y (up) becomes +Z: R_X(90 deg) applied to the root."""
    turn = Rotation.from_euler("x", 90, degrees=True)
    rotations = motion.rotations.copy()
    rotations[:, 0] = (turn * Rotation.from_rotvec(rotations[:, 0])).as_rotvec()
    return dataclasses.replace(
        motion, root_positions=turn.apply(motion.root_positions), rotations=rotations
    )


@pytest.mark.parametrize("unit", ["cm", "in", "cmu"])
def test_z_up_file(unit, walker, tmp_path):
    z_up = _z_up(walker)
    np.testing.assert_allclose(_hips_height(z_up, axis=2), _hips_height(walker), atol=1e-12)
    path = tmp_path / "z_up.bvh"
    write_bvh(path, z_up, length_unit=unit)
    motion = read_bvh(path)
    assert motion.length_unit == f"{unit} (inferred)"
    assert motion.up_axis == "z"  # and read back Y up (tests/test_up_axis.py)
    np.testing.assert_allclose(_hips_height(motion), _hips_height(walker), rtol=1e-6)
    as_is = read_bvh(path, up_axis="y")
    np.testing.assert_allclose(_hips_height(as_is, axis=2), _hips_height(walker), rtol=1e-6)


def _t_pose(walker: jaxgait.Motion, n_frames: int) -> jaxgait.Motion:
    skel = walker.skeleton
    rotations = np.zeros((n_frames, skel.n_joints, 3))
    rotations[:, skel.index("LeftArm")] = [0.0, 0.0, np.pi / 2]  # arm from -Y to +X
    rotations[:, skel.index("RightArm")] = [0.0, 0.0, -np.pi / 2]
    root = np.tile([0.0, 0.99, 0.0], (n_frames, 1))
    return jaxgait.Motion(skel, walker.fps, root, rotations)


@pytest.mark.parametrize("unit", ["cm", "in", "ft"])
def test_t_pose_only_files(unit, walker, tmp_path):
    t_pose = _t_pose(walker, 1)
    p = t_pose.positions()[0]
    arms = p[walker.skeleton.index("LeftForeArm"), 0] - p[walker.skeleton.index("RightForeArm"), 0]
    assert arms > 1.0  # the arms really are out
    path = tmp_path / "t_pose.bvh"
    write_bvh(path, t_pose, length_unit=unit)
    motion = read_bvh(path)
    assert motion.n_frames == 1 and motion.length_unit == f"{unit} (inferred)"
    np.testing.assert_allclose(_hips_height(motion), 0.99, rtol=1e-6)
    # No frame at all: the rest pose (arms down) is measured.
    write_bvh(path, _t_pose(walker, 0), length_unit=unit)
    empty = read_bvh(path)
    assert empty.n_frames == 0 and empty.length_unit == f"{unit} (inferred)"
    np.testing.assert_allclose(empty.skeleton.offsets, walker.skeleton.offsets, rtol=1e-6,
                               atol=1e-12)


def test_explicit_units_and_numeric_scales(walker, tmp_path):
    inches = tmp_path / "in.bvh"
    write_bvh(inches, walker, length_unit="in")
    motion = read_bvh(inches, length_unit=0.0254)
    assert motion.length_unit == "0.0254 m/unit" and motion.length_scale == 0.0254
    np.testing.assert_allclose(_hips_height(motion), _hips_height(walker), rtol=1e-6)
    for name in ("IN", " Inch ", "in"):
        named = read_bvh(inches, length_unit=name)
        assert named.length_unit == "in" and named.length_scale == 0.0254
        np.testing.assert_allclose(named.positions(), motion.positions(), rtol=0, atol=1e-15)
    # The numeric scale round trips: written back in 0.0254 m per unit, the numbers are the same,
    # also when only the label survives (as after a database round trip).
    for m in (motion, dataclasses.replace(motion, length_scale=None)):
        out = tmp_path / "numeric.bvh"
        write_bvh(out, m)
        _same_numbers(out, inches)
    # Written in another unit than read: a number or a name, inferred again on reading.
    for unit, label in ((0.3048, "ft (inferred)"), ("mm", "mm (inferred)"),
                        ("CMU", "cmu (inferred)")):
        out = tmp_path / "other.bvh"
        write_bvh(out, motion, length_unit=unit)
        back = read_bvh(out)
        assert back.length_unit == label
        np.testing.assert_allclose(back.positions(), walker.positions(), rtol=1e-6, atol=1e-8)
    # A label nobody knows falls back to metres.
    write_bvh(tmp_path / "odd.bvh", dataclasses.replace(walker, length_unit="parsec?"))
    assert read_bvh(tmp_path / "odd.bvh").length_unit == "m (inferred)"


@pytest.mark.parametrize("bad", ["furlong", "", "0.0254", -1.0, 0, math.nan, math.inf, True])
def test_bad_units_are_configuration_errors(bad, walker, tmp_path):
    path = tmp_path / "walk.bvh"
    write_bvh(path, walker)
    with pytest.raises(ConfigurationError, match="length_unit"):
        read_bvh(path, length_unit=bad)
    with pytest.raises(ConfigurationError, match="length_unit"):
        write_bvh(tmp_path / "x.bvh", walker, length_unit=bad)


def test_bad_frames_is_a_configuration_error(walker, tmp_path):
    with pytest.raises(ConfigurationError, match="'source' or 'model'"):
        write_bvh(tmp_path / "x.bvh", walker, frames="world")


@pytest.mark.parametrize("metres_per_unit", [1e-5, 30.0])
def test_implausible_body_names_the_file(metres_per_unit, walker, tmp_path):
    path = tmp_path / "odd_scale.bvh"
    write_bvh(path, walker, length_unit=metres_per_unit)  # 1.8 m = 180000 or 0.06 units
    with pytest.raises(BVHError, match=r"odd_scale\.bvh.*cannot infer.*pass length_unit="):
        read_bvh(path)
    ok = read_bvh(path, length_unit=metres_per_unit)
    np.testing.assert_allclose(_hips_height(ok), _hips_height(walker), rtol=1e-6)


# ----------------------------------------------------------------------------------------------
# Real data: every file is in cm, and an adult's hips are 0.8-1.1 m above the feet.

_BANDAI = SHARED_DATA / "bandai-namco-motiondataset" / "dataset-2"
_CMU = SHARED_DATA / "cmu-iclone"


def _real_files():
    bandai = sorted(_BANDAI.glob("*.bvh"))
    sample = [bandai[i] for i in np.linspace(0, len(bandai) - 1, 5).round().astype(int)]
    return sample + sorted(_CMU.glob("*.bvh")) if bandai else []


@pytest.mark.realdata
@pytest.mark.skipif(not (_BANDAI.is_dir() and _CMU.is_dir()),
                    reason=f"real motion capture not found under {SHARED_DATA}")
def test_real_files_infer_centimetres():
    files = _real_files()
    assert len(files) >= 9
    for path in files:
        motion = read_bvh(path)
        assert motion.length_unit == "cm (inferred)", path.name
        names = [n.lower() for n in motion.skeleton.names]
        hips = next(k for k, n in enumerate(names) if "hip" in n)
        feet = [k for k, n in enumerate(names) if "foot" in n or "toe" in n]
        assert len(feet) >= 2, path.name
        p = motion.positions()
        above = p[:, hips, 1] - p[:, feet, 1].min(axis=1)  # both rigs are Y-up
        assert 0.8 < float(np.median(above)) < 1.1, (path.name, float(np.median(above)))


# ----------------------------------------------------------------------------------------------
# write_bvh writes the source rig's joint frames.


def _offsets_and_channels(path):
    """All OFFSET numbers (hierarchy order) and the MOTION block, parsed independently."""
    text = path.read_text()
    head, motion = text.split("MOTION\n")
    offsets = [float(x) for line in re.findall(r"OFFSET ([^\n]*)", head) for x in line.split()]
    rows = motion.strip().splitlines()[2:]
    values = np.array([[float(x) for x in r.split()] for r in rows]).reshape(len(rows), -1)
    return offsets, values


def _same_numbers(path_a, path_b) -> None:
    """The two files hold the same lengths and channels (the root's OFFSET aside: read_bvh
    takes it from the first frame, and the root's position channels override it)."""
    off_a, val_a = _offsets_and_channels(path_a)
    off_b, val_b = _offsets_and_channels(path_b)
    np.testing.assert_allclose(off_a[3:], off_b[3:], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(val_a, val_b, rtol=1e-7, atol=1e-7)


def _file_rotations(values) -> Rotation:
    euler = values[:, 3:].reshape(-1, 3)  # every joint: Zrotation Xrotation Yrotation
    return Rotation.from_euler("ZXY", euler, degrees=True)


def test_write_bvh_writes_the_source_rig(walker, tmp_path):
    n = walker.skeleton.n_joints
    frames = Rotation.random(n, random_state=7).as_matrix()
    model = change_frames(walker, frames)
    assert not model.skeleton.is_source
    # Same world positions, different offsets and local rotations.
    np.testing.assert_allclose(model.positions(), walker.positions(), atol=1e-12)
    assert not np.allclose(model.skeleton.offsets, walker.skeleton.offsets, atol=1e-3)

    src, out, raw = tmp_path / "source.bvh", tmp_path / "out.bvh", tmp_path / "model.bvh"
    write_bvh(src, walker, length_unit="cm", precision=12)  # 12 digits: print round-off << 1e-6
    write_bvh(out, model, length_unit="cm", precision=12)
    off_src, val_src = _offsets_and_channels(src)
    off_out, val_out = _offsets_and_channels(out)
    np.testing.assert_allclose(off_out, off_src, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(val_out[:, :3], val_src[:, :3], rtol=1e-9, atol=1e-9)
    angle = np.degrees((_file_rotations(val_out).inv() * _file_rotations(val_src)).magnitude())
    assert angle.max() < 1e-6

    # frames="model" writes the re-expressed skeleton as it is.
    write_bvh(raw, model, length_unit="cm", frames="model", precision=12)
    off_raw, val_raw = _offsets_and_channels(raw)
    es = model.skeleton
    want = []
    for j in _depth_first(es):
        want += list(es.offsets[j] * 100)
        want += [x * 100 for p, o in zip(es.end_site_parents, es.end_site_offsets) if p == j
                 for x in o]
    np.testing.assert_allclose(off_raw, want, rtol=1e-9, atol=1e-9)
    assert not np.allclose(off_raw, off_src, atol=1e-3)
    back = read_bvh(raw)
    np.testing.assert_allclose(back.positions(), walker.positions(), atol=1e-9)
    model_r = Rotation.from_rotvec(model.rotations.reshape(-1, 3))
    back_r = Rotation.from_rotvec(back.rotations.reshape(-1, 3))
    assert np.degrees((model_r.inv() * back_r).magnitude()).max() < 1e-6


def _depth_first(skel) -> list[int]:
    order, todo = [], [0]
    while todo:
        j = todo.pop()
        order.append(j)
        todo += reversed(skel.children(j))
    return order
