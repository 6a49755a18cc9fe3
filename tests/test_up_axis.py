"""Up axis: BVH files stored Z-up (or along any signed axis) read Y-up, and are written back.

The oracle: a Y-up synthetic take turned into another world by scipy's rotation taking +Y to
that axis (``_rigs.up_axis``), written by the independent exporter ``_rigs.write_rig_bvh``.
Reading it must give back the Y-up world positions of the original (the inverse rotation is the
library's own table), the axis recorded; the database built from such files must hold the same
steps and speeds as the one built from the Y-up files.
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import numpy as np
import pytest
from _rigs import UP_ROTATIONS, up_axis, world_positions, write_rig_bvh
from scipy.spatial.transform import Rotation

import jaxgait
from jaxgait.errors import ConfigurationError

AXES = ("y", "z", "x", "-y", "-z", "-x")


@pytest.fixture(scope="module")
def take():
    subject = jaxgait.synthetic_subject(0, key=jax.random.key(5))
    motion, steps = jaxgait.synthetic_take(subject, "normal", take=0, key=jax.random.key(6))
    return motion, steps


@pytest.mark.parametrize("axis", AXES)
def test_read_infers_the_up_axis_and_returns_y_up(take, tmp_path, axis):
    motion, _ = take
    path = write_rig_bvh(tmp_path / f"{axis}.bvh", up_axis(motion, axis), "cm",
                         rotation_order="XYZ")
    read = jaxgait.read_bvh(path)
    assert read.up_axis == axis
    assert read.length_unit == "cm (inferred)"
    got, got_sites = world_positions(read)
    want, want_sites = world_positions(motion)
    np.testing.assert_allclose(got, want, atol=1e-6)
    np.testing.assert_allclose(got_sites, want_sites, atol=1e-6)
    # the file really is in that axis: read as it is, the hips are high along it
    raw = jaxgait.read_bvh(path, up_axis="y")
    assert raw.up_axis == "y"
    sign, k = (-1.0, "xyz".index(axis[1])) if axis.startswith("-") else (1.0, "xyz".index(axis))
    assert sign * raw.root_positions[:, k].mean() > 0.8


def test_write_goes_back_to_the_source_axis(take, tmp_path):
    motion, _ = take
    source = write_rig_bvh(tmp_path / "z.bvh", up_axis(motion, "z"), "m")
    read = jaxgait.read_bvh(source)
    jaxgait.write_bvh(tmp_path / "back.bvh", read)  # default: the axis it was read in
    back = jaxgait.read_bvh(tmp_path / "back.bvh", up_axis="y")
    original = jaxgait.read_bvh(source, up_axis="y")
    np.testing.assert_allclose(world_positions(back)[0], world_positions(original)[0], atol=1e-6)
    # asked for Y up, the file is Y up; asked for -X, the hips are high along -X
    jaxgait.write_bvh(tmp_path / "y.bvh", read, up_axis="y")
    y_up = jaxgait.read_bvh(tmp_path / "y.bvh", up_axis="y")
    np.testing.assert_allclose(world_positions(y_up)[0], world_positions(motion)[0], atol=1e-6)
    jaxgait.write_bvh(tmp_path / "mx.bvh", read, up_axis="-x")
    mx = jaxgait.read_bvh(tmp_path / "mx.bvh", up_axis="y")
    assert -mx.root_positions[:, 0].mean() > 0.8
    assert jaxgait.read_bvh(tmp_path / "mx.bvh").up_axis == "-x"


def test_database_from_z_up_files_matches_y_up(take, tmp_path):
    subject = jaxgait.synthetic_subject(1, key=jax.random.key(5))
    entries = {"y": [], "z": []}
    for style in ("slow", "fast"):
        motion, _ = jaxgait.synthetic_take(subject, style, take=0, key=jax.random.key(7))
        for axis in entries:
            path = write_rig_bvh(tmp_path / f"{style}_{axis}.bvh", up_axis(motion, axis), "cm")
            entries[axis].append((path, "s", style))
    found = {}
    for axis, ent in entries.items():
        report = jaxgait.build_database(tmp_path / f"{axis}.h5", ent, progress=False)
        assert not report.failures, report.failures
        with jaxgait.GaitDatabase.open(tmp_path / f"{axis}.h5") as db:
            found[axis] = [db.load(k) for k in db.takes()]
    for y, z in zip(found["y"], found["z"], strict=True):
        assert z.motion.up_axis == "z" and y.motion.up_axis == "y"
        assert z.steps.labels == y.steps.labels
        np.testing.assert_array_equal(z.steps.boundaries, y.steps.boundaries)
        np.testing.assert_allclose(jaxgait.walking_speed(z.motion, z.steps),
                                   jaxgait.walking_speed(y.motion, y.steps), rtol=1e-6)


def test_tilted_body_warns_and_keeps_y(take, tmp_path):
    motion, _ = take
    tilted = dataclasses.replace(motion)  # 45 degrees about X: no axis is clearly up
    q = Rotation.from_euler("x", 45, degrees=True).as_matrix()
    from _rigs import _continuous_rotvecs, _matrices

    rot = tilted.rotations.copy()
    rot[:, 0] = _continuous_rotvecs((q @ _matrices(rot[:, 0]))[:, None])[:, 0]
    tilted = dataclasses.replace(tilted, rotations=rot, root_positions=motion.root_positions @ q.T)
    path = write_rig_bvh(tmp_path / "tilted.bvh", tilted, "m")
    with pytest.warns(UserWarning, match=r"tilted\.bvh: cannot tell the up axis"):
        read = jaxgait.read_bvh(path)
    assert read.up_axis == "y"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jaxgait.read_bvh(path, up_axis="y").up_axis == "y"  # given: no warning


def test_bad_up_axis_is_named(take, tmp_path):
    motion, _ = take
    path = write_rig_bvh(tmp_path / "w.bvh", motion, "m")
    with pytest.raises(ConfigurationError, match=r"up_axis='w'.*y, z, x, -y, -z, -x"):
        jaxgait.read_bvh(path, up_axis="w")
    with pytest.raises(ConfigurationError, match="up_axis='up'"):
        jaxgait.write_bvh(tmp_path / "o.bvh", motion, up_axis="up")


def test_rotation_oracle_is_what_the_names_say():
    # the test's own table: +Y goes to the named axis
    for axis, r in UP_ROTATIONS.items():
        want = np.zeros(3)
        want["xyz".index(axis[-1])] = -1.0 if axis.startswith("-") else 1.0
        np.testing.assert_allclose(r.apply([0.0, 1.0, 0.0]), want, atol=1e-12)


@pytest.mark.parametrize("end_site", [True, False])
def test_a_body_without_feet_is_read_y_up_with_a_warning_that_says_why(tmp_path, end_site):
    """A root-only file (or one whose feet cannot be found) cannot tell its up axis: +Y is
    assumed and the warning says which of the two cases it is, never a made-up axis."""
    spine = ("JOINT Spine\n{\nOFFSET 0 0 10\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
             "End Site\n{\nOFFSET 0 0 10\n}\n}\n")
    body = spine if not end_site else "End Site\n{\nOFFSET 0 10 0\n}\n"
    n = 6 if end_site else 9
    text = ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\n"
            "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            f"{body}}}\nMOTION\nFrames: 2\nFrame Time: 0.0333\n"
            + "".join(" ".join(["90" if i == 1 else "0" for i in range(n)]) + "\n"
                      for _ in range(2)))
    path = tmp_path / "nofeet.bvh"
    path.write_text(text)
    with pytest.warns(UserWarning) as caught:
        m = jaxgait.read_bvh(path, length_unit="cm")
    assert m.up_axis == "y"
    said = " ".join(str(w.message) for w in caught)
    assert "nofeet.bvh" in said and "up_axis=" in said
    if end_site:  # one joint: every joint at one point
        assert "all lie at one point (1 joint)" in said and "largest along" not in said
    else:  # two joints along Z
        assert "largest along Z" in said
