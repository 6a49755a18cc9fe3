"""BVH reading and writing, against bvhio (an independent reader) and a scipy FK of raw channels."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from _bandai_cache import read_cached
from conftest import BANDAI
from scipy.spatial.transform import Rotation

from jaxgait import BVHError, read_bvh, write_bvh
from jaxgait.errors import ConfigurationError


def bvhio_world_positions(path) -> dict[str, np.ndarray]:
    """World joint positions (file units) per joint name, by bvhio (skips the calling test,
    and only it, when bvhio is not installed: the scipy-FK tests need no bvhio)."""
    bvhio = pytest.importorskip("bvhio", reason="bvhio (the independent BVH reader) is not "
                                "installed; pip install -e '.[dev]'")
    root = bvhio.readAsHierarchy(str(path))
    joints = [j for j, _, _ in root.layout()]
    n_frames = root.getKeyframeRange()[1] + 1
    out = np.zeros((n_frames, len(joints), 3))
    for t in range(n_frames):
        root.loadPose(t)
        for k, j in enumerate(joints):
            out[t, k] = tuple(j.PositionWorld)
    return {j.Name: out[:, k] for k, j in enumerate(joints)}


def _positions_by_name(motion) -> dict[str, np.ndarray]:
    p = motion.positions()
    return {n: p[:, k] for k, n in enumerate(motion.skeleton.names)}


ALL_FILES = sorted(BANDAI.glob("*/*.bvh")) if BANDAI.is_dir() else []


@pytest.mark.slow  # 100 files x bvhio: ~50 s of CPU
@pytest.mark.realdata
@pytest.mark.parametrize("path", ALL_FILES, ids=[p.name for p in ALL_FILES])
def test_real_file_matches_bvhio_and_round_trips(path, tmp_path, bandai_dir):
    motion = read_cached(path)
    assert motion.length_unit == "cm (inferred)"
    assert motion.fps == 30.0
    ours = _positions_by_name(motion)
    ref = bvhio_world_positions(path)
    # The dummy joint_Root (no other children) is folded into Hips, which becomes the root.
    assert set(ref) - set(ours) == {"joint_Root"}
    assert motion.skeleton.names[0] == "Hips"
    worst = max(np.max(np.abs(ours[n] - ref[n] / 100.0)) for n in ours)
    assert worst < 1e-4, f"{path.name}: max |ours - bvhio| = {worst:.2e} m"
    # Exponential maps continuous over time (no 2 pi jumps): frame-to-frame change < 1 rad.
    assert np.max(np.linalg.norm(np.diff(motion.rotations, axis=0), axis=-1)) < 1.0
    # write -> read reproduces world positions.
    out = tmp_path / "copy.bvh"
    write_bvh(out, motion)
    back = read_bvh(out)
    assert back.skeleton.names == motion.skeleton.names
    np.testing.assert_allclose(back.positions(), motion.positions(), atol=1e-5, rtol=0)
    assert back.length_unit == "cm (inferred)"


@pytest.mark.realdata
def test_written_file_opens_in_bvhio(tmp_path, bandai_dir):
    motion = read_bvh(bandai_dir / "dataset-1" / "dataset-1_walk_normal_002.bvh")
    out = tmp_path / "w.bvh"
    write_bvh(out, motion, length_unit="m")
    ref = bvhio_world_positions(out)
    ours = _positions_by_name(motion)
    assert set(ref) == set(ours)
    for n in ours:
        np.testing.assert_allclose(ref[n], ours[n], atol=1e-5)


def test_reading_is_fast_for_big_files(tmp_path):
    # 5000 frames x 40 channels: must be parsed by numpy, not token by token.
    spec = _chain_spec(13)
    rng = np.random.default_rng(0)
    values = _random_values(spec, 5000, rng)
    path = tmp_path / "big.bvh"
    path.write_text(_bvh_text(spec, values))
    read_bvh(path)  # compile once
    t0 = time.perf_counter()
    motion = read_bvh(path)
    assert time.perf_counter() - t0 < 3.0
    assert motion.n_frames == 5000


# ----------------------------------------------------------------------------------------------
# Synthetic files: a spec is a list of (name, parent, offset, channels, end_site_offset or None).


def _chain_spec(n):
    spec = [("root", -1, [0.0, 0.0, 0.0], ["Xposition", "Yposition", "Zposition",
                                            "Zrotation", "Xrotation", "Yrotation"], None)]
    for j in range(1, n):
        spec.append((f"j{j}", j - 1, [0.0, 10.0, 1.0], ["Zrotation", "Xrotation", "Yrotation"],
                     [0.0, 5.0, 0.0] if j == n - 1 else None))
    return spec


def _tree_spec(rng):
    """Branching tree, mixed 3/6/1/0 channels, all six rotation orders, constant non-root
    position channels, End Sites on leaves (and one on an inner joint)."""
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
    spec = []
    parents = [-1, 0, 1, 2, 1, 0, 5, 6, 0, 8]  # depth-first order, as in a file
    for j, p in enumerate(parents):
        order = orders[j % 6]
        rot = [f"{a}rotation" for a in order]
        if j == 0:
            chans = ["Yposition", "Xposition", "Zposition"] + rot  # positions in odd order too
        elif j == 3:
            chans = rot[:1]  # a single rotation channel
        elif j == 6:
            chans = []  # no channels at all
        elif j in (2, 5):
            chans = ["Xposition", "Yposition", "Zposition"] + rot
        else:
            chans = rot
        is_leaf = j not in parents[1:]
        end = list(rng.normal(size=3) * 5) if (is_leaf or j == 5) else None
        spec.append((f"joint {j}" if j == 8 else f"J{j}", p, list(rng.normal(size=3) * 20),
                     chans, end))
    return spec


def _random_values(spec, n_frames, rng):
    cols = []
    for name, p, offset, chans, _ in spec:
        for c in chans:
            if c.endswith("position"):
                axis = "XYZ".index(c[0])
                if p < 0:
                    cols.append(offset[axis] + np.cumsum(rng.normal(size=n_frames)))
                else:  # constant, and different from the OFFSET: the channel value wins
                    cols.append(np.full(n_frames, offset[axis] + 1.5))
            else:
                cols.append(rng.uniform(-170, 170, size=n_frames))
    return np.stack(cols, axis=1) if cols else np.zeros((n_frames, 0))


def _bvh_text(spec, values, *, newline="\n", indent="\t", frame_time="0.0333333"):
    children = {j: [c for c, s in enumerate(spec) if s[1] == j] for j in range(len(spec))}
    out = ["HIERARCHY"]

    def emit(j, depth):
        name, p, offset, chans, end = spec[j]
        ind = indent * depth
        out.append(f"{ind}{'ROOT' if p < 0 else 'JOINT'} {name}")
        out.append(f"{ind}{{")
        out.append(f"{ind}{indent}OFFSET {' '.join(repr(float(x)) for x in offset)}")
        out.append(f"{ind}{indent}CHANNELS {len(chans)} {' '.join(chans)}")
        if end is not None:
            out.append(f"{ind}{indent}End Site")
            out.append(f"{ind}{indent}{{")
            out.append(f"{ind}{indent}{indent}OFFSET {' '.join(repr(float(x)) for x in end)}")
            out.append(f"{ind}{indent}}}")
        for c in children[j]:
            emit(c, depth + 1)
        out.append(f"{ind}}}")

    emit(0, 0)
    out += ["MOTION", f"Frames: {values.shape[0]}", f"Frame Time: {frame_time}"]
    out += [" ".join(repr(float(v)) for v in row) for row in values]
    return newline.join(out) + newline


def _scipy_fk(spec, values):
    """World positions (file units) straight from the channels: p = p_par + R_par t, R = R_par L."""
    n_frames = values.shape[0]
    pos, rot = {}, {}
    col = 0
    for j, (name, p, offset, chans, _) in enumerate(spec):
        t = np.tile(np.asarray(offset, float), (n_frames, 1))
        order, angles = "", []
        for c in chans:
            if c.endswith("position"):
                t[:, "XYZ".index(c[0])] = values[:, col]
            else:
                order += c[0]
                angles.append(values[:, col])
            col += 1
        if order:
            local = Rotation.from_euler(order, np.stack(angles, 1), degrees=True).as_matrix()
        else:
            local = np.tile(np.eye(3), (n_frames, 1, 1))
        if p < 0:
            pos[j], rot[j] = t, local
        else:
            pos[j] = pos[p] + np.einsum("tab,tb->ta", rot[p], t)
            rot[j] = rot[p] @ local
    return {spec[j][0]: pos[j] for j in pos}


@pytest.mark.parametrize("style", ["lf_tabs", "crlf_spaces", "cr_mixed"])
def test_synthetic_tree_matches_scipy(style, tmp_path, rng):
    spec = _tree_spec(rng)
    values = _random_values(spec, 17, rng)
    newline, indent = {"lf_tabs": ("\n", "\t"), "crlf_spaces": ("\r\n", "  "),
                       "cr_mixed": ("\r", " \t")}[style]
    path = tmp_path / f"{style}.bvh"
    path.write_bytes(_bvh_text(spec, values, newline=newline, indent=indent).encode())
    motion = read_bvh(path, length_unit="cm")
    assert motion.length_unit == "cm"
    ref = _scipy_fk(spec, values)
    ours = _positions_by_name(motion)
    assert set(ours) == set(ref)
    for n in ref:
        np.testing.assert_allclose(ours[n], ref[n] / 100.0, atol=1e-10)
    # End Sites are kept (with their parents) and converted to metres.
    want = sorted((s[0], tuple(np.round(np.asarray(s[4]) / 100, 12))) for s in spec if s[4])
    got = sorted(
        (motion.skeleton.names[p], tuple(np.round(o, 12)))
        for p, o in zip(motion.skeleton.end_site_parents, motion.skeleton.end_site_offsets)
    )
    assert got == want
    # Round trip through write_bvh (3-channel ZXY joints, 6-channel root).
    out = tmp_path / "back.bvh"
    write_bvh(out, motion)
    back = read_bvh(out, length_unit="cm")
    pb = _positions_by_name(back)
    for n in ref:
        np.testing.assert_allclose(pb[n], ours[n], atol=1e-7)


def test_synthetic_tree_matches_bvhio(tmp_path, rng):
    """bvhio (float32) reads the synthetic tree as the scipy FK does (it cuts names at the
    first space, so only the tab-indented LF file is compared)."""
    spec = _tree_spec(rng)
    values = _random_values(spec, 17, rng)
    path = tmp_path / "lf_tabs.bvh"
    path.write_bytes(_bvh_text(spec, values, newline="\n", indent="\t").encode())
    ref = _scipy_fk(spec, values)
    theirs = bvhio_world_positions(path)
    for n in ref:
        np.testing.assert_allclose(theirs[n.split()[0]], ref[n], atol=1e-3)


def test_moving_dummy_root_is_folded_and_moving_inner_joint_rejected(tmp_path, rng):
    # A dummy root moving and rotating, with a child whose position channels also move.
    spec = [
        ("dummy", -1, [0.0, 0.0, 0.0], ["Xposition", "Yposition", "Zposition",
                                         "Yrotation", "Xrotation", "Zrotation"], None),
        ("Hips", 0, [0.0, 90.0, 0.0], ["Xposition", "Yposition", "Zposition",
                                        "Zrotation", "Xrotation", "Yrotation"], None),
        ("Leg", 1, [10.0, -40.0, 0.0], ["Zrotation", "Xrotation", "Yrotation"], [0, -40.0, 0]),
    ]
    values = _random_values(spec, 11, rng)
    hips_cols = slice(6, 9)
    values[:, hips_cols] += rng.normal(size=(11, 3))  # Hips translation varies
    path = tmp_path / "dummy.bvh"
    path.write_text(_bvh_text(spec, values))
    motion = read_bvh(path, length_unit="cm")  # a 1 m toy: its unit is not inferable
    assert motion.skeleton.names == ("Hips", "Leg")
    ref = _scipy_fk(spec, values)
    ours = _positions_by_name(motion)
    for n in ("Hips", "Leg"):
        np.testing.assert_allclose(ours[n], ref[n] / 100.0, atol=1e-10)
    # Give the moving joint's parent a second child (a prop, itself moving): the body is the
    # moving joint with the larger subtree; the prop is left out, with a warning naming it.
    spec.append(("Leg2", 2, [0.0, -40.0, 0.0], ["Zrotation", "Xrotation", "Yrotation"], None))
    spec.append(("Prop", 0, [5.0, 5.0, 5.0], ["Xposition", "Yposition", "Zposition",
                                               "Zrotation", "Xrotation", "Yrotation"], [0, 1, 0]))
    values = _random_values(spec, 11, rng)
    values[:, hips_cols] += rng.normal(size=(11, 3))
    values[:, 18:21] += rng.normal(size=(11, 3))  # the prop moves too
    path.write_text(_bvh_text(spec, values))
    with pytest.warns(UserWarning, match=r"dummy\.bvh: joint 'Hips' moves and becomes the root; "
                                         r"the joints beside it, \['Prop'\], are left out"):
        motion = read_bvh(path, length_unit="cm")
    assert motion.skeleton.names == ("Hips", "Leg", "Leg2")
    ref = _scipy_fk(spec, values)
    ours = _positions_by_name(motion)
    for n in ("Hips", "Leg", "Leg2"):
        np.testing.assert_allclose(ours[n], ref[n] / 100.0, atol=1e-10)
    # A joint moving below the moving one cannot be represented.
    spec[2] = ("Leg", 1, [10.0, -40.0, 0.0], ["Xposition", "Yposition", "Zposition",
                                               "Zrotation", "Xrotation", "Yrotation"], None)
    values = _random_values(spec, 11, rng)
    values[:, hips_cols] += rng.normal(size=(11, 3))
    values[:, 12:15] += rng.normal(size=(11, 3))  # Leg slides
    path.write_text(_bvh_text(spec, values))
    with pytest.raises(BVHError, match=r"dummy\.bvh, line \d+: joint 'Leg' has position "
                                       r"channels that change over time, below the moving "
                                       r"joint 'Hips'"):
        read_bvh(path)


def test_length_unit_inferred_or_given(tmp_path, rng):
    # The unit is inferred from the body's size (tests/test_units.py): a chain of 4 bones of
    # ~40 units + a 20 unit End Site, bent by at most 10 degrees per joint: ~180 units tall.
    spec = [(n, p, [4 * x for x in off], ch, end and [4 * x for x in end])
            for n, p, off, ch, end in _chain_spec(5)]
    values = _random_values(spec, 3, rng)
    values[:, 3:] *= 10 / 170
    path = tmp_path / "u.bvh"
    path.write_text(_bvh_text(spec, values))
    cm = read_bvh(path)
    assert cm.length_unit == "cm (inferred)"
    m = read_bvh(path, length_unit="m")
    assert m.length_unit == "m"
    np.testing.assert_allclose(m.positions(), 100 * cm.positions(), rtol=1e-12)
    mm = read_bvh(path, length_unit="MM")
    np.testing.assert_allclose(mm.positions(), cm.positions() / 10, rtol=1e-12)
    with pytest.raises(ConfigurationError, match="furlong"):
        read_bvh(path, length_unit="furlong")
    # The same skeleton written in metres is inferred as metres.
    write_bvh(tmp_path / "m.bvh", cm, length_unit="m")
    again = read_bvh(tmp_path / "m.bvh")
    assert again.length_unit == "m (inferred)"
    np.testing.assert_allclose(again.positions(), cm.positions(), atol=1e-9)


def test_expmaps_continuous_through_a_double_spin(tmp_path):
    spec = _chain_spec(3)
    n = 90
    values = np.zeros((n, 3 + 3 + 3 + 3))
    values[:, 5] = np.linspace(0, 720, n)  # root Yrotation: two full turns
    values[:, 6] = 30 * np.sin(np.linspace(0, 6, n))
    path = tmp_path / "spin.bvh"
    path.write_text(_bvh_text(spec, values))
    motion = read_bvh(path)
    steps = np.linalg.norm(np.diff(motion.rotations[:, 0], axis=0), axis=-1)
    assert steps.max() < 0.2  # 720 deg / 89 frames = 0.14 rad per frame
    np.testing.assert_allclose(motion.rotations[-1, 0, 1], np.deg2rad(720), atol=1e-9)


# ----------------------------------------------------------------------------------------------
# Malformed input: a BVHError naming the file and the line, never IndexError, never a hang.


def _good_text(rng, n_frames=4):
    spec = _chain_spec(3)
    return _bvh_text(spec, _random_values(spec, n_frames, rng))


def _expect_error(tmp_path, text, line, match):
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(BVHError, match=match) as info:
        read_bvh(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}, line {line}:"), msg
    assert info.value.line == line
    return msg


def test_truncated_files(tmp_path, rng):
    text = _good_text(rng)
    lines = text.splitlines()
    # Cut inside the hierarchy (after line 10) ...
    _expect_error(tmp_path, "\n".join(lines[:10]) + "\n", 10, "ends inside the HIERARCHY")
    # ... in the middle of a number list (OFFSET with 2 numbers at the end of the file) ...
    _expect_error(tmp_path, "\n".join(lines[:3]) + "\n\tOFFSET 1 2", 4, "ends inside")
    # ... and in the frames.
    motion_line = lines.index("MOTION") + 1
    _expect_error(tmp_path, "\n".join(lines[:-2]) + "\n", len(lines) - 2, "truncated")
    _expect_error(tmp_path, "\n".join(lines[:motion_line]) + "\n", motion_line, "Frames")
    # A partly written last line has the wrong number of values.
    _expect_error(tmp_path, text[: text.rindex(" ")], len(lines), "has 11 values")


def test_missing_motion_and_empty_file(tmp_path, rng):
    lines = _good_text(rng).splitlines()
    hierarchy = lines[: lines.index("MOTION")]
    _expect_error(tmp_path, "\n".join(hierarchy) + "\n", len(hierarchy), "no MOTION section")
    _expect_error(tmp_path, "", 1, "expecting 'HIERARCHY'")
    _expect_error(tmp_path, "hello\n", 1, "expected 'HIERARCHY'")


def test_wrong_channel_counts(tmp_path, rng):
    text = _good_text(rng)
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if "CHANNELS 3" in ln)
    bad = lines.copy()
    bad[k] = bad[k].replace("CHANNELS 3", "CHANNELS 4")
    _expect_error(tmp_path, "\n".join(bad), k + 1, "CHANNELS 4 is followed by 3")
    bad[k] = lines[k].replace("CHANNELS 3", "CHANNELS 2")
    _expect_error(tmp_path, "\n".join(bad), k + 1, "more than 2 channel names")
    bad[k] = lines[k].replace("CHANNELS 3", "CHANNELS 9")
    _expect_error(tmp_path, "\n".join(bad), k + 1, "0 to 6")
    bad[k] = lines[k].replace("Xrotation", "Wrotation")
    msg = _expect_error(tmp_path, "\n".join(bad), k + 1, "Wrotation")
    assert "unknown channel 'Wrotation'" in msg, msg
    # A frame line with one value too many.
    frame = lines.index("MOTION") + 4
    bad = lines.copy()
    bad[frame - 1] += " 1.0"
    _expect_error(tmp_path, "\n".join(bad), frame, "frame 1 has 13 values .* 12 channels")


@pytest.mark.parametrize("token", ["abc", "1.0.0", "nan", "inf", "-Infinity", "1,5", "1e300",
                                   "-2e9"])
def test_non_numeric_and_non_finite_values(token, tmp_path, rng):
    lines = _good_text(rng).splitlines()
    frame = lines.index("MOTION") + 6  # third frame
    parts = lines[frame - 1].split()
    parts[4] = token
    lines[frame - 1] = " ".join(parts)
    _expect_error(tmp_path, "\n".join(lines), frame, rf"frame 3.*{re.escape(token)}")


def test_bad_offsets_and_structure(tmp_path, rng):
    lines = _good_text(rng).splitlines()
    k = next(i for i, ln in enumerate(lines) if "OFFSET" in ln and i > 3)
    bad = lines.copy()
    bad[k] = "\tOFFSET 1 x 2"
    _expect_error(tmp_path, "\n".join(bad), k + 1, "OFFSET needs 3 numbers")
    bad[k] = "\tOFFSET 1 nan 2"
    _expect_error(tmp_path, "\n".join(bad), k + 1, "not finite")
    bad = lines.copy()
    bad.insert(k, "\tBANANA")
    _expect_error(tmp_path, "\n".join(bad), k + 1, "unexpected 'BANANA'")
    for dt in ("0", "1e-320", "100"):  # no frame rate; an infinite one (1 / 1e-320); 0.01 fps
        bad = lines.copy()
        bad[lines.index("MOTION") + 2] = f"Frame Time: {dt}"
        msg = _expect_error(tmp_path, "\n".join(bad), lines.index("MOTION") + 3, "Frame Time")
        assert "0.1 to 100000 fps" in msg, msg


def test_frame_count_mismatch_and_huge_claims(tmp_path, rng):
    lines = _good_text(rng).splitlines()
    at = lines.index("MOTION") + 1  # "Frames:" line (index)
    more = lines.copy()
    more[at] = "Frames: 3"
    _expect_error(tmp_path, "\n".join(more), at + 1, "mismatch.*Frames: 3 but 4")
    huge = lines.copy()
    huge[at] = "Frames: 999999999999"
    t0 = time.perf_counter()
    _expect_error(tmp_path, "\n".join(huge), len(lines), "999999999999 but only 4")
    assert time.perf_counter() - t0 < 1.0
    neg = lines.copy()
    neg[at] = "Frames: -2"
    _expect_error(tmp_path, "\n".join(neg), at + 1, "Frames: N")


def test_real_file_truncated_mid_number(tmp_path, bandai_dir):
    src = (bandai_dir / "dataset-2" / "dataset-2_walk_active_001.bvh").read_bytes()
    path = tmp_path / "cut.bvh"
    path.write_bytes(src[: len(src) // 2])
    with pytest.raises(BVHError, match=r"cut\.bvh, line \d+: ") as info:
        read_bvh(path)
    assert info.value.line is not None and info.value.line > 100


def test_bvh_error_is_value_error():
    assert issubclass(BVHError, ValueError)


def test_zero_frames_and_jittered_constant_channels(tmp_path, rng):
    spec = _chain_spec(3)
    path = tmp_path / "empty.bvh"
    path.write_text(_bvh_text(spec, np.zeros((0, 12))))
    empty = read_bvh(path)
    assert empty.n_frames == 0 and empty.skeleton.n_joints == 3
    write_bvh(tmp_path / "empty2.bvh", empty)
    assert read_bvh(tmp_path / "empty2.bvh").n_frames == 0
    # Non-root position channels that differ only by print round-off are an offset.
    spec = [spec[0], ("j1", 0, [0.0, 10.0, 1.0], ["Xposition", "Yposition", "Zposition",
                                                   "Zrotation", "Xrotation", "Yrotation"], None)]
    values = _random_values(spec, 6, rng)
    values[:, 6:9] = [3.0, 10.0, 1.0] + rng.uniform(-1e-6, 1e-6, size=(6, 3))
    path.write_text(_bvh_text(spec, values))
    motion = read_bvh(path, length_unit="m")
    np.testing.assert_allclose(motion.skeleton.offsets[1], [3.0, 10.0, 1.0], atol=2e-6)


def test_six_channels_on_every_joint_with_exporter_round_off(tmp_path, rng):
    """Exporters that write position channels on every joint compute them from world transforms
    in float32: jitter of 1e-5 of the bones' length is an offset; a joint that really slides
    (1 % of a bone) is still refused, naming the joint and the line."""
    spec = _chain_spec(4)
    six = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    spec = [spec[0]] + [(n, p, off, six, es) for n, p, off, _, es in spec[1:]]
    values = _random_values(spec, 8, rng)
    col = 6
    for _, _, off, _, _ in spec[1:]:
        length = np.linalg.norm(off)
        values[:, col:col + 3] = np.asarray(off) + rng.uniform(-1e-5, 1e-5, (8, 3)) * length
        col += 6
    path = tmp_path / "six.bvh"
    path.write_text(_bvh_text(spec, values))
    motion = read_bvh(path, length_unit="m")
    clean = values.copy()
    col = 6
    for _, _, off, _, _ in spec[1:]:
        clean[:, col:col + 3] = off
        col += 6
    (tmp_path / "clean.bvh").write_text(_bvh_text(spec, clean))
    ref = read_bvh(tmp_path / "clean.bvh", length_unit="m")
    scale = max(np.linalg.norm(o) for _, _, o, _, _ in spec[1:])
    np.testing.assert_allclose(motion.positions(), ref.positions(), atol=1e-4 * scale)
    for col in (12, 18):  # j2 and j3 slide (one sliding joint would be read as a dummy root)
        values[:, col:col + 3] = np.asarray(spec[2][2]) * (1 + 0.01 * np.sin(np.arange(8)))[:, None]
    path.write_text(_bvh_text(spec, values))
    with pytest.raises(BVHError, match=rf"six\.bvh, line \d+: joint '{spec[3][0]}' has position "
                                       rf"channels that change over time, below the moving "
                                       rf"joint '{spec[2][0]}'"):
        read_bvh(path, length_unit="m")
