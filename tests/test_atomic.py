"""Atomic writes (jaxgait.io._atomic): a killed writer leaves at most its own temporary file,
which the next write to the same target removes; a live writer's file is never touched.

- SIGKILL of a process writing in a loop, at several moments of the write cycle (inside the
  body, just after a rename, anywhere): the target is always one complete file, the temporary
  files left are only those of the writer just killed (each new writer removed its
  predecessors'), and a write by this process removes the last one.
- A writer that is alive (a subprocess holding its temporary file open, this process) keeps its
  file; so do files of another host, of another target, or not in jaxgait's pattern.
- The existing behaviour: the name carries the pid, an exception removes the temporary file and
  keeps the old target, ``copy_existing`` starts from the old content.

The writer subprocesses load ``_atomic.py`` by its file name, without importing jaxgait (and
JAX), so that each starts in a few tens of milliseconds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from jaxgait.internal import _atomic_module as _atomic
from jaxgait.internal import (
    atomic_path,
    remove_stale_temporaries,
)
from jaxgait.internal import host_tag as _host_tag
from jaxgait.internal import pid_alive as _pid_alive
from jaxgait.internal import temporary_pattern as _temporary_pattern

pytestmark = pytest.mark.skipif(os.name == "nt", reason="SIGKILL and pid probes are POSIX")

N_KILLS = 15
CHUNK = 1 << 16
N_CHUNKS = 16  # per half of a file: 2 MiB a file

_LOAD_ATOMIC = """
import importlib.util, sys
spec = importlib.util.spec_from_file_location("_atomic_under_test", sys.argv[2])
atomic = importlib.util.module_from_spec(spec)
spec.loader.exec_module(atomic)
"""

_WRITER = _LOAD_ATOMIC + textwrap.dedent(
    """
    import os, time
    target, pause = sys.argv[1], float(sys.argv[3])
    chunk = b"x" * {chunk}
    print("ready", flush=True)
    for i in range(100000):
        with atomic.atomic_path(target) as tmp:
            with open(tmp, "wb") as f:
                f.write(f"round {{i}} pid {{os.getpid()}}\\n".encode())
                for _ in range({n}):
                    f.write(chunk)
                f.flush()
                print(f"in {{i}}", flush=True)   # the temporary file exists now
                time.sleep(pause)
                for _ in range({n}):
                    f.write(chunk)
                f.write(b"END\\n")
        print(f"done {{i}}", flush=True)
    """
).format(chunk=CHUNK, n=N_CHUNKS)

_HOLDER = _LOAD_ATOMIC + textwrap.dedent(
    """
    target = sys.argv[1]
    with atomic.atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"round holder\\n")
            f.flush()
            print("holding", flush=True)
            sys.stdin.readline()          # alive and mid-write until the test lets go
            f.write(b"END\\n")
    print("done", flush=True)
    """
)


def _temporaries(target: Path) -> dict[int, list[Path]]:
    """jaxgait temporary files of ``target`` by writer pid."""
    pattern = _temporary_pattern(target.name)
    out: dict[int, list[Path]] = {}
    for p in target.parent.iterdir():
        m = pattern.fullmatch(p.name)
        if m:
            out.setdefault(int(m.group(1)), []).append(p)
    return out


def _assert_complete(target: Path) -> str:
    data = target.read_bytes()
    assert data.startswith(b"round ") and data.endswith(b"END\n"), "a partial target"
    head = data.split(b"\n", 1)[0].decode()
    if head.split()[1].isdigit():  # a looping writer's file (the others are one line)
        assert len(data) == len(head) + 1 + 2 * N_CHUNKS * CHUNK + 4, f"{head}: wrong length"
    return head


def _write_complete(target: Path, head: str) -> list[Path]:
    """A write by this process; returns the temporary files that existed just before it."""
    before = [p for ps in _temporaries(target).values() for p in ps]
    with atomic_path(target) as tmp:
        tmp.write_bytes(f"{head}\n".encode() + b"END\n")
    return before


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()  # reaped: the pid is free (Linux hands out pids in sequence, reuse is far off)
    assert not _pid_alive(proc.pid)
    return proc.pid


# ------------------------------------------------------------------------- SIGKILL mid-write
def test_sigkill_litter_is_removed_by_the_next_write(tmp_path):
    """Kill a looping writer N_KILLS times: only the last victim's file is left, then none."""
    target = tmp_path / "walk.bin"
    _write_complete(target, "round initial")
    killed_with_litter = 0
    heads = set()
    for k in range(N_KILLS):
        proc = subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(target), _atomic.__file__, "0.1"],
            stdout=subprocess.PIPE, text=True,
        )
        assert proc.stdout.readline().strip() == "ready"
        # the moments: inside the body (k % 3 == 0, the temporary file surely exists), just
        # after a completed write (k % 3 == 1), or a little later, anywhere (k % 3 == 2)
        wait_for = ("in 0", "done 0", "in 1")[k % 3]
        while (line := proc.stdout.readline().strip()) != wait_for:
            assert line, f"writer ended early (rc {proc.poll()})"
        if k % 3 == 2:
            time.sleep(0.01 * (k % 7))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
        heads.add(_assert_complete(target))
        litter = _temporaries(target)
        # every writer's first write removed what the writers killed before it had left
        assert set(litter) <= {proc.pid}, f"kill {k}: litter of earlier writers {litter}"
        if k % 3 == 0:
            assert set(litter) == {proc.pid}, f"kill {k}: killed mid-body, yet no temporary file"
        killed_with_litter += bool(litter)
    assert killed_with_litter >= N_KILLS // 3
    assert any(h.startswith("round 0 pid") for h in heads), "no write completed before a kill"

    before = _write_complete(target, "round final")
    assert before, "the last kill left nothing to clean (the test would not test the cleaning)"
    assert _temporaries(target) == {}
    assert _assert_complete(target) == "round final"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.bin"]


# ------------------------------------------------------------------------ live writers stay
def test_temporaries_of_live_writers_and_others_survive(tmp_path):
    target = tmp_path / "t.bin"
    _write_complete(target, "round initial")
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(target), _atomic.__file__],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "holding"
        host, dead = _host_tag(), _dead_pid()
        other_host = "0" * 8 if host != "0" * 8 else "1" * 8
        mine = tmp_path / f".t.bin.{os.getpid()}-{host}-abc_123.tmp"
        stale = tmp_path / f".t.bin.{dead}-{host}-zz9.tmp"
        kept = {
            "this process": mine,
            "another host": tmp_path / f".t.bin.{dead}-{other_host}-zz9.tmp",
            "another target": tmp_path / f".t.bin2.{dead}-{host}-zz9.tmp",
            "another target, prefix": tmp_path / f".t.{dead}-{host}-zz9.tmp",
            "old pattern": tmp_path / ".t.bin.k3j4h5g6.tmp",
        }
        for p in (stale, *kept.values()):
            p.write_bytes(b"partial")
        held = _temporaries(target)[holder.pid]

        _write_complete(target, "round initial")  # the next write to the target
        assert not stale.exists(), "a dead writer's temporary file was left"
        for what, p in kept.items():
            assert p.exists(), f"{what}: {p.name} was removed"
        assert all(p.exists() for p in held), "a live writer's temporary file was removed"

        holder.stdin.write("\n")
        holder.stdin.flush()
        assert holder.stdout.readline().strip() == "done"
        assert holder.wait(timeout=30) == 0
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
    assert _assert_complete(target) == "round holder"  # the live writer finished its write
    assert not any(p.exists() for p in held)
    assert remove_stale_temporaries(target) == []  # this process's file stays
    assert mine.exists()


def test_pid_probe():
    assert _pid_alive(os.getpid())
    assert not _pid_alive(_dead_pid())


# ------------------------------------------------------------------- the existing behaviour
def test_temporary_name_carries_the_pid_and_host(tmp_path):
    target = tmp_path / "m.h5"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and not tmp.exists()
        assert tmp.name.startswith(f".m.h5.{os.getpid()}-{_host_tag()}-")
        assert tmp.suffix == ".tmp"
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.h5"]


def test_exception_keeps_the_old_target_and_removes_the_temporary(tmp_path):
    target = tmp_path / "m.h5"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.h5"]


def test_copy_existing_starts_from_the_old_content(tmp_path):
    target = tmp_path / "db.h5"
    target.write_bytes(b"old")
    with atomic_path(target, copy_existing=True) as tmp:
        assert tmp.read_bytes() == b"old"
        with open(tmp, "ab") as f:
            f.write(b"+more")
    assert target.read_bytes() == b"old+more"


def test_relative_target_in_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    stale = tmp_path / f".rel.bin.{_dead_pid()}-{_host_tag()}-q.tmp"
    stale.write_bytes(b"partial")
    with atomic_path("rel.bin") as tmp:
        tmp.write_bytes(b"ok")
    assert (tmp_path / "rel.bin").read_bytes() == b"ok" and not stale.exists()
