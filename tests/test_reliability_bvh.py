"""Reliability of read_bvh on bad input: mutation tests and hypothesis property tests.

The contract checked for every case: :func:`jaxgait.read_bvh` either returns a Motion that is
right (finite arrays, as many frames as the file's ``Frames:`` line declares) or raises
:class:`jaxgait.BVHError` whose message names the file and a line of it. No other exception
type, every case within a wall-clock bound (``SIGALRM``), and a header claiming billions of
frames allocates nothing in proportion to the claim (``tracemalloc`` peak).

Bases: a synthetic walk written with :func:`jaxgait.write_bvh` (always available) and the first
frames of real Bandai-Namco takes (``bandai_dir``; skipped when the shared data is absent,
nothing is copied into the repository). Every random choice is seeded; hypothesis runs
derandomized, so the suite runs the same cases every time. The case counts are in the
module constants below (see /work/notes/reliability_readme.md).
"""

from __future__ import annotations

import contextlib
import re
import signal
import threading
import time
import tracemalloc
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import jaxgait
from jaxgait import BVHError, read_bvh

CASE_SECONDS = 20.0  # generous: the first read of a new shape compiles (~2 s on a loaded CPU)
N_TRUNCATIONS = 30
N_LINE_EDITS = 12  # deletions and, separately, duplications
N_NUMBER_EDITS = 4  # number positions per garbage token
GARBAGE = ("abc", "1.2.3", "nan", "NaN", "inf", "-inf", "1e400", "-1e400", "1e300", "0x1F",
           "1,5", "--1", "+", "\u0663", "")
HYPOTHESIS_VALID = 40
HYPOTHESIS_MUTATIONS = 300


# ---------------------------------------------------------------------------------- contract
class _CaseTimeout(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Interrupt the block after ``seconds`` (SIGALRM on the main thread, elapsed otherwise)."""
    start = time.perf_counter()
    main = threading.current_thread() is threading.main_thread() and hasattr(signal, "SIGALRM")
    if main:
        def on_alarm(signum, frame):
            raise _CaseTimeout

        old = signal.signal(signal.SIGALRM, on_alarm)
        signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        if main:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    assert time.perf_counter() - start < seconds, "case exceeded its time bound"


def _declared_frames(data: bytes) -> int | None:
    lines = data.decode("latin-1").splitlines()
    for ln in lines:
        m = re.fullmatch(r"\s*frames\s*:?\s*(\S+)\s*", ln, re.IGNORECASE)
        if m:
            try:
                return int(m.group(1))
            except ValueError:
                return None
    return None


def check_contract(path: Path, what: str) -> str:
    """Read ``path``; assert the contract; return "ok" or "error"."""
    data = path.read_bytes()
    n_lines = max(1, len(data.decode("latin-1").splitlines()))
    try:
        with _time_limit(CASE_SECONDS):
            motion = read_bvh(path, length_unit="cm")
    except _CaseTimeout:
        pytest.fail(f"{what}: read_bvh took more than {CASE_SECONDS} s")
    except BVHError as e:
        msg = str(e)
        assert str(path) in msg, f"{what}: BVHError does not name the file: {msg}"
        assert e.path is not None and e.line is not None, f"{what}: no line: {msg}"
        assert 1 <= e.line <= n_lines + 1, f"{what}: line {e.line} of {n_lines}: {msg}"
        assert f"line {e.line}" in msg
        return "error"
    except Exception as e:  # noqa: BLE001 - the point of the test
        pytest.fail(f"{what}: {type(e).__name__} instead of BVHError: {e}")
    assert isinstance(motion, jaxgait.Motion)
    assert np.all(np.isfinite(motion.rotations)), what
    assert np.all(np.isfinite(motion.root_positions)), what
    assert np.all(np.isfinite(motion.skeleton.offsets)), what
    assert np.isfinite(motion.fps) and motion.fps > 0, what
    assert motion.rotations.shape == (motion.n_frames, motion.skeleton.n_joints, 3)
    declared = _declared_frames(data)
    assert declared == motion.n_frames, f"{what}: {motion.n_frames} frames, file says {declared}"
    return "ok"


# ------------------------------------------------------------------------------------- bases
@pytest.fixture(scope="module")
def synthetic_base(tmp_path_factory) -> bytes:
    motion, _ = jaxgait.synthetic_take(0, "normal", n_steps=3, key=jax.random.key(3))
    path = tmp_path_factory.mktemp("bvh") / "synthetic.bvh"
    jaxgait.write_bvh(path, motion.slice(0, 40), length_unit="cm", precision=6)
    return path.read_bytes()


def _first_frames(data: bytes, n: int) -> bytes:
    """The file's header and its first ``n`` frames (Frames: line rewritten)."""
    lines = data.decode("latin-1").splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION")
    head = lines[: at + 1] + [f"Frames: {n}", lines[at + 2]]
    return ("\n".join(head + lines[at + 3 : at + 3 + n]) + "\n").encode("latin-1")


@pytest.fixture(scope="module")
def real_bases(bandai_dir) -> list[bytes]:
    files = sorted((bandai_dir / "dataset-2").glob("*walk*.bvh"))[:2]
    assert files, "no walks in the shared data"
    return [_first_frames(f.read_bytes(), 40) for f in files]


# --------------------------------------------------------------------------------- mutations
def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def _join(lines: list[bytes]) -> bytes:
    return b"\n".join(lines)


def _motion_line(lines: list[bytes]) -> int:
    return next(i for i, ln in enumerate(lines) if ln.strip().upper() == b"MOTION")


def mutations(base: bytes, seed: int) -> list[tuple[str, bytes]]:
    """Deterministic list of (description, mutated bytes) for one base file."""
    rng = np.random.default_rng(seed)
    lines = _lines(base)
    at = _motion_line(lines)
    out: list[tuple[str, bytes]] = []
    # truncations: random offsets plus the interesting places
    header_end = len(_join(lines[: at + 3]))
    cuts = set(rng.integers(0, len(base), N_TRUNCATIONS).tolist())
    cuts |= {0, 1, header_end - 1, header_end, header_end + 5, len(base) - 1}
    for c in sorted(cuts):
        out.append((f"truncate at byte {c}", base[:c]))
    # deleted and duplicated lines (half in the hierarchy, half in the motion)
    picks = np.concatenate([rng.integers(0, at + 3, N_LINE_EDITS // 2),
                            rng.integers(at + 3, len(lines), N_LINE_EDITS // 2)])
    for i in picks.tolist():
        out.append((f"delete line {i + 1}", _join(lines[:i] + lines[i + 1 :])))
        out.append((f"duplicate line {i + 1}", _join(lines[: i + 1] + lines[i:])))
    # numbers replaced by garbage, in OFFSETs and in frames
    number_at = [(i, k) for i, ln in enumerate(lines) for k, tok in enumerate(ln.split())
                 if re.fullmatch(rb"[-+0-9.eE]+", tok) and (i > at + 2 or b"OFFSET" in ln)]
    for g in GARBAGE:
        for j in rng.choice(len(number_at), N_NUMBER_EDITS, replace=False).tolist():
            i, k = number_at[j]
            toks = lines[i].split()
            toks[k] = g.encode("utf-8")
            new = lines[:i] + [b" ".join(toks)] + lines[i + 1 :]
            out.append((f"line {i + 1} token {k} -> {g!r}", _join(new)))
    # huge values everywhere in one frame / one OFFSET
    first = at + 3
    n_vals = len(lines[first].split())
    for v in (b"1e308", b"-1e308", b"1e30"):
        out.append((f"frame 1 all {v.decode()}", _join(
            lines[:first] + [b" ".join([v] * n_vals)] + lines[first + 1 :])))
    off = next(i for i, ln in enumerate(lines) if b"OFFSET" in ln)
    out.append(("root OFFSET 1e308", _join(lines[:off] + [b"OFFSET 1e308 1e308 1e308"]
                                           + lines[off + 1 :])))
    # wrong channel counts
    ch = [i for i, ln in enumerate(lines) if b"CHANNELS" in ln]
    for i in (ch[0], ch[len(ch) // 2], ch[-1]):
        toks = lines[i].split()
        n = int(toks[1])
        for count in (n - 1, n + 1, 0, 7, -1):
            out.append((f"line {i + 1} CHANNELS {count}", _join(
                lines[:i] + [b" ".join([b"CHANNELS", str(count).encode()] + toks[2:])]
                + lines[i + 1 :])))
        out.append((f"line {i + 1} channel name dropped", _join(
            lines[:i] + [b" ".join(toks[:-1])] + lines[i + 1 :])))
        out.append((f"line {i + 1} channel Wrotation", _join(
            lines[:i] + [b" ".join(toks[:-1] + [b"Wrotation"])] + lines[i + 1 :])))
    # frame count and frame time
    for frames in (b"0", b"-5", b"1e3", b"abc", b"", b"4000000000", b"99999999999999999999",
                   b"39", b"41"):
        out.append((f"Frames: {frames.decode()}", _join(
            lines[: at + 1] + [b"Frames: " + frames] + lines[at + 2 :])))
    out.append(("Frames: 0 and no data", _join(lines[: at + 1] + [b"Frames: 0", lines[at + 2]])))
    for ft in (b"-0.0333333", b"0", b"nan", b"inf", b"abc", b"1e-300", b"1e-320", b"1e300"):
        out.append((f"Frame Time: {ft.decode()}", _join(
            lines[: at + 2] + [b"Frame Time: " + ft] + lines[at + 3 :])))
    out.append(("no Frame Time line", _join(lines[: at + 2] + lines[at + 3 :])))
    # hierarchy damage: braces, keywords, cyclic-looking names
    opens = [i for i, ln in enumerate(lines[:at]) if ln.strip() == b"{"]
    closes = [i for i, ln in enumerate(lines[:at]) if ln.strip() == b"}"]
    out.append(("extra '}'", _join(lines[:closes[0]] + [b"}"] + lines[closes[0]:])))
    out.append(("missing last '}'", _join(lines[:closes[-1]] + lines[closes[-1] + 1 :])))
    out.append(("missing first '{'", _join(lines[:opens[0]] + lines[opens[0] + 1 :])))
    joints = [i for i, ln in enumerate(lines[:at]) if ln.strip().startswith(b"JOINT")]
    root_name = lines[0 if b"ROOT" in lines[0] else 1].split()[-1]
    i = joints[len(joints) // 2]
    out.append(("JOINT named like the ROOT (cycle-looking)", _join(
        lines[:i] + [b"JOINT " + root_name] + lines[i + 1 :])))
    out.append(("JOINT named like its parent", _join(
        lines[:i] + [lines[joints[len(joints) // 2 - 1]].replace(b"ROOT", b"JOINT")]
        + lines[i + 1 :])))
    out.append(("second ROOT", _join(lines[:at] + lines[1:at] + lines[at:])))
    out.append(("HIERARCHY missing", _join(lines[1:])))
    out.append(("MOTION missing", _join(lines[:at] + lines[at + 1 :])))
    out.append(("End Site with a JOINT", base.replace(b"End Site", b"End Site\n{\nJOINT x", 1)))
    out.append(("JOINT without a name", _join(
        lines[:i] + [b"JOINT"] + lines[i + 1 :])))
    # encodings and bytes
    out.append(("0xff 0xfe in a joint name", _join(
        lines[:i] + [lines[i] + b"\xff\xfe"] + lines[i + 1 :])))
    out.append(("0xff in a frame", _join(
        lines[:first] + [lines[first] + b" \xff"] + lines[first + 1 :])))
    out.append(("latin-1 joint name", _join(lines[:i] + [b"JOINT H\xfcfte"] + lines[i + 1 :])))
    out.append(("NUL byte", base[:50] + b"\x00" + base[50:]))
    out.append(("UTF-8 BOM", b"\xef\xbb\xbf" + base))
    out.append(("UTF-16", base.decode("latin-1").encode("utf-16")))
    out.append(("CRLF line ends", base.replace(b"\n", b"\r\n")))
    out.append(("CR line ends", base.replace(b"\n", b"\r")))
    out.append(("random bytes", rng.integers(0, 256, 2000, dtype=np.uint8).tobytes()))
    out.append(("empty file", b""))
    return out


def _run_cases(cases, tmp_path: Path) -> dict[str, int]:
    outcome = {"ok": 0, "error": 0}
    for n, (what, data) in enumerate(cases):
        path = tmp_path / f"case_{n:04d}.bvh"
        path.write_bytes(data)
        outcome[check_contract(path, what)] += 1
        path.unlink()
    return outcome


def test_mutations_of_a_synthetic_file(synthetic_base, tmp_path):
    cases = mutations(synthetic_base, seed=1)
    outcome = _run_cases(cases, tmp_path)
    # The unmutated file and the harmless mutations load; most mutations are errors.
    assert outcome["ok"] >= 8 and outcome["error"] >= len(cases) // 2, outcome


@pytest.mark.realdata
def test_mutations_of_real_files(real_bases, tmp_path):
    for k, base in enumerate(real_bases):
        cases = mutations(base, seed=10 + k)
        outcome = _run_cases(cases, tmp_path)
        assert outcome["ok"] >= 8 and outcome["error"] >= len(cases) // 2, outcome


def test_harmless_mutations_load_identically(synthetic_base, tmp_path):
    """Line ends, a BOM and extra blank lines change nothing (oracle: the unmutated read)."""
    ref_path = tmp_path / "ref.bvh"
    ref_path.write_bytes(synthetic_base)
    ref = read_bvh(ref_path, length_unit="cm")
    for what, data in [("crlf", synthetic_base.replace(b"\n", b"\r\n")),
                       ("cr", synthetic_base.replace(b"\n", b"\r")),
                       ("bom", b"\xef\xbb\xbf" + synthetic_base),
                       ("tabs", synthetic_base.replace(b" ", b"\t")),
                       ("blank lines", synthetic_base.replace(b"\n", b"\n\n"))]:
        p = tmp_path / f"{what.replace(' ', '_')}.bvh"
        p.write_bytes(data)
        m = read_bvh(p, length_unit="cm")
        np.testing.assert_array_equal(m.rotations, ref.rotations, err_msg=what)
        np.testing.assert_array_equal(m.root_positions, ref.root_positions, err_msg=what)
        assert m.skeleton == ref.skeleton


def test_one_latin1_line_leaves_the_utf8_names_alone(synthetic_base, tmp_path):
    """A file in UTF-8 with one Latin-1 byte elsewhere: the UTF-8 joint name reads as written
    and the Latin-1 one as Latin-1 (line by line, not the whole file as Latin-1), whatever the
    line ends (oracle: the names as encoded)."""
    lines = synthetic_base.split(b"\n")
    joints = [i for i, ln in enumerate(lines) if ln.strip().startswith(b"JOINT")]
    i, j = joints[0], joints[1]
    lines[i] = lines[i].split(b"JOINT")[0] + "JOINT Hüfte_ß".encode()
    lines[j] = lines[j].split(b"JOINT")[0] + "JOINT Knie_ü".encode("latin-1")
    data = b"\n".join(lines)
    for what, blob in [("lf", data), ("crlf", data.replace(b"\n", b"\r\n")),
                       ("cr", data.replace(b"\n", b"\r")), ("bom", b"\xef\xbb\xbf" + data)]:
        p = tmp_path / f"mixed_{what}.bvh"
        p.write_bytes(blob)
        names = read_bvh(p, length_unit="cm").skeleton.names
        assert "Hüfte_ß" in names and "Knie_ü" in names, (what, names)
        assert not any(n.startswith("\ufeff") for n in names)


# ------------------------------------------------------------------------------ pathological
def _chain_bvh(depth: int, frames: int = 2) -> bytes:
    parts = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0",
             "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for d in range(1, depth):
        parts += [f"JOINT j{d}", "{", "OFFSET 0 0.01 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    parts += ["End Site", "{", "OFFSET 0 0.01 0", "}"] + ["}"] * depth
    parts += ["MOTION", f"Frames: {frames}", "Frame Time: 0.04"]
    n = 6 + 3 * (depth - 1)
    parts += [" ".join(["1.5"] * n)] * frames
    return ("\n".join(parts) + "\n").encode()


def test_deeply_nested_hierarchy(tmp_path):
    """A 2000-joint chain loads (no recursion limit): the tree and angles read back exactly.

    (Not checked: ``Motion.positions()`` of such a chain, whose FK unrolls the skeleton depth
    at trace time and compiles for minutes at depth 2000; ordinary skeletons are < 30 deep.)
    """
    path = tmp_path / "deep.bvh"
    path.write_bytes(_chain_bvh(2000, frames=1))
    assert check_contract(path, "deep chain") == "ok"
    m = read_bvh(path, length_unit="cm")
    assert m.skeleton.parents == (-1,) + tuple(range(1999))
    np.testing.assert_allclose(m.skeleton.offsets[1:], [[0, 0.0001, 0]] * 1999, atol=1e-15)
    want = Rotation.from_euler("ZXY", [1.5] * 3, degrees=True).as_matrix()
    got = Rotation.from_rotvec(m.rotations[0]).as_matrix()
    np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), atol=1e-12)
    # unbalanced: the chain is never closed
    path.write_bytes(_chain_bvh(3000).replace(b"}\n}\nMOTION", b"MOTION"))
    assert check_contract(path, "deep chain, unclosed") == "error"


def test_billions_of_frames_claimed_allocates_nothing(synthetic_base, tmp_path):
    lines = _lines(synthetic_base)
    at = _motion_line(lines)
    for claim in (b"4000000000", b"9" * 30):
        path = tmp_path / "claims.bvh"
        path.write_bytes(_join(lines[: at + 1] + [b"Frames: " + claim] + lines[at + 2 :]))
        tracemalloc.start()
        try:
            with pytest.raises(BVHError, match=r"only 40 frame lines follow") as info:
                with _time_limit(CASE_SECONDS):
                    read_bvh(path, length_unit="cm")
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert str(path) in str(info.value)
        assert peak < 50 * len(synthetic_base) + (8 << 20), peak  # not ~ 4e9 x channels x 8 B


def test_many_frames_with_a_small_header_is_linear(tmp_path):
    """20000 frames of a 2-joint file read in bounded time and memory (no per-frame Python)."""
    path = tmp_path / "long.bvh"
    path.write_bytes(_chain_bvh(2, frames=20000))
    t0 = time.perf_counter()
    assert check_contract(path, "20000 frames") == "ok"
    assert time.perf_counter() - t0 < CASE_SECONDS


# ---------------------------------------------------------------------------------- property
_AXES = "XYZ"


@st.composite
def valid_bvh(draw):
    """A random valid BVH: tree, channel orders, offsets, angles, whitespace, line ends."""
    n_joints = draw(st.integers(1, 7))
    parents = [-1] + [draw(st.integers(0, j - 1)) for j in range(1, n_joints)]
    orders = [draw(st.permutations(_AXES)) for _ in range(n_joints)]
    root_pos = draw(st.booleans())
    n_frames = draw(st.integers(0, 4))
    finite = st.floats(-170, 170, allow_nan=False, width=32)
    offsets = draw(st.lists(st.tuples(finite, finite, finite), min_size=n_joints,
                            max_size=n_joints))
    angles = np.array(draw(st.lists(finite, min_size=n_frames * n_joints * 3,
                                    max_size=n_frames * n_joints * 3)),
                      dtype=np.float64).reshape(n_frames, n_joints, 3)
    roots = np.array(draw(st.lists(finite, min_size=n_frames * 3, max_size=n_frames * 3)),
                     dtype=np.float64).reshape(n_frames, 3)
    sep = draw(st.sampled_from([" ", "\t", "  "]))
    eol = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return parents, orders, root_pos, offsets, angles, roots, sep, eol


def _format(parents, orders, root_pos, offsets, angles, roots, sep, eol) -> str:
    n = len(parents)
    kids = [[c for c in range(n) if parents[c] == j] for j in range(n)]
    out, order = ["HIERARCHY"], []

    def emit(j, depth):  # recursion over <= 7 joints
        ind = sep * depth
        order.append(j)
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} J{j}")
        out.append(f"{ind}{{")
        out.append(f"{ind}{sep}OFFSET{sep}" + sep.join(repr(float(x)) for x in offsets[j]))
        chans = ([f"{a}position" for a in "XYZ"] if j == 0 and root_pos else [])
        chans += [f"{a}rotation" for a in orders[j]]
        out.append(f"{ind}{sep}CHANNELS {len(chans)} " + " ".join(chans))
        for c in kids[j]:
            emit(c, depth + 1)
        if not kids[j]:
            out.extend([f"{ind}{sep}End Site", f"{ind}{sep}{{", f"{ind}{sep}{sep}OFFSET 0 1 0",
                        f"{ind}{sep}}}"])
        out.append(f"{ind}}}")

    emit(0, 0)
    out += ["MOTION", f"Frames: {angles.shape[0]}", "Frame Time: 0.04"]
    for t in range(angles.shape[0]):
        vals = list(roots[t]) if root_pos else []
        for j in order:
            vals += list(angles[t, j])
        out.append(sep.join(repr(float(v)) for v in vals))
    return eol.join(out) + eol, order


@settings(max_examples=HYPOTHESIS_VALID, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(case=valid_bvh())
def test_random_valid_files_load_exactly(case, tmp_path):
    """Oracle: scipy's intrinsic Euler rotations in the listed order, offsets in cm."""
    parents, orders, root_pos, offsets, angles, roots, sep, eol = case
    text, order = _format(*case)
    path = tmp_path / "valid.bvh"
    path.write_bytes(text.encode())
    m = read_bvh(path, length_unit="cm")
    n_frames = angles.shape[0]
    assert m.n_frames == n_frames and m.skeleton.names == tuple(f"J{j}" for j in order)
    # (the root's own offset is not used by FK: the root sits at root_positions)
    np.testing.assert_allclose(m.skeleton.offsets[1:], 0.01 * np.array(offsets)[order][1:],
                               atol=1e-12)
    expect_root = roots if root_pos else np.broadcast_to(offsets[0], (n_frames, 3))
    np.testing.assert_allclose(m.root_positions, 0.01 * np.asarray(expect_root), atol=1e-12)
    for k, j in enumerate(order):
        if n_frames == 0:
            continue
        want = Rotation.from_euler("".join(orders[j]), angles[:, j], degrees=True).as_matrix()
        got = Rotation.from_rotvec(m.rotations[:, k]).as_matrix()
        np.testing.assert_allclose(got, want, atol=1e-9)


@st.composite
def mutation(draw, base: bytes):
    """1 to 3 random edits of the base file: byte flips/inserts/deletes, line ops, cuts."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "cut", "swap_lines", "dup"]))
        pos = draw(st.integers(0, max(0, len(data) - 1)))
        if op == "flip" and data:
            data[pos] = draw(st.integers(0, 255))
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del data[pos : pos + draw(st.integers(1, 40))]
        elif op == "cut":
            del data[pos:]
        else:
            lines = bytes(data).split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            k = draw(st.integers(0, len(lines) - 1))
            if op == "swap_lines":
                lines[i], lines[k] = lines[k], lines[i]
            else:
                lines.insert(k, lines[i])
            data = bytearray(b"\n".join(lines))
    return bytes(data)


@settings(max_examples=HYPOTHESIS_MUTATIONS, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_mutations_obey_the_contract(data, synthetic_base, tmp_path):
    mutated = data.draw(mutation(synthetic_base))
    path = tmp_path / "mutated.bvh"
    path.write_bytes(mutated)
    check_contract(path, "hypothesis mutation")


def test_case_counts(synthetic_base):
    """The documented number of mutation cases per base file (README: Reliability)."""
    assert len(mutations(synthetic_base, seed=1)) > 150
