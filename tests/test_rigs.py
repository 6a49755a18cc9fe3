"""Oracles for the rig variants of tests/_rigs.py: same world positions, files readers read."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from _rigs import (
    CONVENTIONS,
    VARIANTS,
    bone_directions,
    bones_along_x,
    dummy_root,
    leg_points,
    rename,
    start_mid_walk,
    variant_database_entries,
    with_fingers,
    with_tpose,
    world_positions,
    write_rig_bvh,
    write_variant,
)

import jaxgait


@pytest.fixture(scope="module")
def take():
    return jaxgait.synthetic_take(1, "normal", key=jax.random.key(7), fps=30.0)


def _frames(name: str, n: int, steps) -> slice:
    """Which frames of the original take a variant's frames are (a T-pose frame is extra)."""
    if name == "tpose":
        return slice(0, n)
    if name in ("mid_walk", "all"):
        b = steps.boundaries
        return slice(int(b[2]), int(b[-2]) + 1)
    return slice(0, n)


def _variant_frames(name: str, motion) -> slice:
    return slice(1, None) if name in ("tpose", "bandai_rig", "all") else slice(0, None)


def _assert_same_points(got: dict, want: dict, atol: float):
    assert set(got) == set(want)
    for n in want:
        np.testing.assert_allclose(got[n], want[n], atol=atol, rtol=0, err_msg=n)


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_variant_keeps_world_positions_and_reads_back(name, take, tmp_path):
    motion, steps = take
    variant = VARIANTS[name](motion, steps)
    ref = {n: p[_frames(name, motion.n_frames, steps)] for n, p in leg_points(motion).items()}
    ours = {n: p[_variant_frames(name, variant)] for n, p in leg_points(variant).items()}
    _assert_same_points(ours, ref, 1e-9)
    # The library's forward kinematics agrees with ours on the variant.
    np.testing.assert_allclose(variant.positions(), world_positions(variant)[0], atol=1e-9)
    # Written by write_bvh and read back (9 significant digits).
    unit = variant.length_unit
    back = jaxgait.read_bvh(write_variant(tmp_path / f"{name}.bvh", variant),
                            length_unit="in" if unit == "in" else None)
    assert back.skeleton.names == variant.skeleton.names
    assert back.length_unit.split()[0] == unit
    _assert_same_points(leg_points(back), leg_points(variant), 1e-5)


def test_bones_along_x_puts_rest_bones_on_x_and_joints_near_half_turns(take):
    motion, _ = take
    for source in (motion, with_fingers(motion, seed=3)):
        v = bones_along_x(source, seed=0)
        d = bone_directions(v.skeleton)
        has_bone = [j for j in range(v.skeleton.n_joints)
                    if v.skeleton.children(j) or j in v.skeleton.end_site_parents]
        np.testing.assert_allclose(d[has_bone], np.tile([1.0, 0.0, 0.0], (len(has_bone), 1)),
                                   atol=1e-12)
        angles = np.linalg.norm(v.rotations, axis=-1)
        assert np.median(angles) > 2.5, np.median(angles)
        # The source rig had neither: bones along -Y, joint angles small.
        assert np.linalg.norm(source.rotations, axis=-1).max() < 2.5
        # Rotation vectors are continuous over time (no jump to the other side of pi).
        assert np.abs(np.diff(v.rotations, axis=0)).max() < 0.5
        # World joint frames differ (the rig changed), world positions do not.
        np.testing.assert_allclose(world_positions(v)[0], world_positions(source)[0], atol=1e-9)
        np.testing.assert_allclose(world_positions(v)[1], world_positions(source)[1], atol=1e-9)


def test_every_convention_is_found_by_the_library(take):
    """detect_steps finds the feet of every naming convention (by name) and cuts the take like
    the walker's own names."""
    motion, _ = take
    want = jaxgait.detect_steps(motion).boundaries
    for convention in CONVENTIONS:
        v = rename(with_fingers(dummy_root(motion)), convention)
        assert "LeftFoot" not in v.skeleton.names
        np.testing.assert_array_equal(jaxgait.detect_steps(v).boundaries, want, err_msg=convention)


@pytest.mark.parametrize("layout", [
    dict(rotation_order="ZXY"),
    dict(rotation_order="XYZ", translations="all"),
    dict(rotation_order="YXZ", newline="\r\n"),
    dict(rotation_order="ZYX", static_root=True),
])
def test_independent_writer_layouts_read_back(layout, take, tmp_path):
    motion, steps = take
    variant = VARIANTS["cc_rig"](motion, steps)
    path = write_rig_bvh(tmp_path / "rig.bvh", variant, **layout)
    back = jaxgait.read_bvh(path)
    assert back.length_unit == "cm (inferred)"
    if layout.get("static_root"):  # the static RL_BoneRoot is folded away by the reader
        assert back.skeleton.names == variant.skeleton.names[1:]
    else:
        assert back.skeleton.names == variant.skeleton.names
    _assert_same_points(leg_points(back), leg_points(variant), 1e-5)


def test_written_files_match_bvhio(take, tmp_path):
    bvhio = pytest.importorskip("bvhio", reason="bvhio (the dev extra) is the independent reader "
                                "these files are checked against")
    motion, steps = take
    for name in ("bandai_rig", "cc_rig", "all"):
        variant = VARIANTS[name](motion, steps).slice(0, 8)
        for path in (write_variant(tmp_path / f"{name}.bvh", variant),
                     write_rig_bvh(tmp_path / f"{name}_xyz.bvh", variant, rotation_order="XYZ",
                                   translations="all")):
            root = bvhio.readAsHierarchy(str(path))
            joints = [j for j, _, _ in root.layout()]  # file order; bvhio cuts names at spaces
            theirs = np.zeros((variant.n_frames, len(joints), 3))
            for t in range(variant.n_frames):
                root.loadPose(t)
                for k, j in enumerate(joints):
                    theirs[t, k] = tuple(j.PositionWorld)
            ours = jaxgait.read_bvh(path, length_unit=variant.length_unit).positions()
            m_per_unit = {"m": 1.0, "cm": 0.01, "mm": 0.001}[variant.length_unit]
            # bvhio computes in float32: ~1e-7 relative of a walk of a few metres.
            np.testing.assert_allclose(theirs * m_per_unit, ours, atol=2e-5, err_msg=str(path))


def test_tpose_file_starts_at_rest_and_mid_walk_files_walk(take, tmp_path):
    motion, steps = take
    rig = bones_along_x(motion, seed=0)
    back = jaxgait.read_bvh(write_variant(tmp_path / "t.bvh", with_tpose(rig)))
    np.testing.assert_allclose(back.rotations[0], 0.0, atol=1e-9)
    assert np.linalg.norm(back.rotations[1], axis=-1).max() > 2.5  # the walk itself is not
    # the rest pose of the rig: its joints where the offsets put them.
    pos = back.positions()[0]
    np.testing.assert_allclose(pos[1] - pos[0], rig.skeleton.offsets[1], atol=1e-9)

    def speeds(m):
        root = m.positions()[:, 0]
        return np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=-1) * m.fps

    mid = jaxgait.read_bvh(write_variant(tmp_path / "mid.bvh", start_mid_walk(motion, steps)))
    v = speeds(mid)
    assert v[:3].min() > 0.5 and v[-3:].min() > 0.5, (v[:3], v[-3:])
    whole = speeds(motion)  # the synthetic take itself stands at both ends
    assert whole[:3].max() < 0.05 and whole[-3:].max() < 0.05


@pytest.mark.parametrize("name", [
    "cc_rig",
    "mid_walk",
    "bandai_rig",  # a rest-pose first frame with the feet off the floor (jaxgait.walk_span)
])
def test_variant_database_entries_build_a_database(name, tmp_path):
    entries = variant_database_entries(tmp_path / "bvh", name, subjects=2,
                                       styles=("slow", "fast"), takes=1)
    assert [(s, st) for _, s, st in entries] == [
        ("s00", "slow"), ("s00", "fast"), ("s01", "slow"), ("s01", "fast")]
    assert all(p.is_file() for p, _, _ in entries)
    report = jaxgait.build_database(tmp_path / "db.h5", entries, progress=False)
    assert not report.failures, str(report)
    assert len(report.stored) == len(entries)
