"""The HDF5 gait database: takes indexed by subject, style and take number.

Layout (``schema_version`` 1)::

    /                               attrs: format="jaxgait-database", schema_version=1,
                                           created_by, any user metadata (json)
    /takes/<subject>/<style>/<take> one group per take, attrs: subject, style, take, fps,
                                    length_unit, up_axis (the source file's; optional,
                                    "y" when absent), user attrs (json); datasets:
        root_positions  (frames, 3)      metres, Y up
        rotations       (frames, joints, 3) exponential maps, radians
        boundaries      (steps + 1,)     step boundaries, frames
        labels          (steps,)         step model names (utf-8 strings)
        contacts        (frames, 2)      foot contacts [left, right]
        skeleton/       names, parents, offsets, end_site_parents, end_site_offsets

Every take stores its own skeleton (subjects differ in limb lengths). Writing is atomic: a
database is written to a temporary file next to its destination and renamed into place when
the ``with`` block ends without an error, so a reader (or a crash) never sees a half-written
file; :meth:`GaitDatabase.update` appends to a copy and swaps it in the same way. Nothing is
pickled.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NamedTuple

import h5py
import numpy as np

from ..errors import ConfigurationError, DatabaseError, JaxgaitError, SchemaVersionError
from ..motion._motion import Motion, Skeleton
from ._atomic import atomic_path

__all__ = [
    "DATABASE_SCHEMA_VERSION",
    "GaitDatabase",
    "Take",
    "TakeKey",
    "BuildReport",
    "build_database",
]

DATABASE_SCHEMA_VERSION = 1
"""Schema of the databases this jaxgait writes (and the newest it reads)."""

_FORMAT = "jaxgait-database"
_NAME_OK = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.+")


class TakeKey(NamedTuple):
    """Where a take lives in a database."""

    subject: str
    style: str
    take: int


@dataclass(frozen=True)
class Take:
    """One take read back from a database: its key, motion, step segmentation and attributes."""

    key: TakeKey
    motion: Motion
    steps: Any  # jaxgait.StepSegmentation
    attrs: dict = field(default_factory=dict)

    @property
    def subject(self) -> str:
        return self.key.subject

    @property
    def style(self) -> str:
        return self.key.style


def _check_name(value: str, what: str) -> str:
    value = str(value)
    if not value or not set(value) <= _NAME_OK or value in (".", ".."):
        raise DatabaseError(
            f"{what} {value!r} must be a non-empty name of letters, digits and _-.+ "
            "(it becomes an HDF5 group name)"
        )
    return value


def _json_attrs(attrs: dict | None, where: str) -> dict[str, str]:
    out = {}
    for k, v in (attrs or {}).items():
        try:
            out[str(k)] = json.dumps(v.item() if isinstance(v, np.generic) else v)
        except TypeError:
            raise DatabaseError(f"{where}: attribute {k!r} is not json-serialisable") from None
    return out


def _damaged_file_errors(fn):
    """Raw h5py/json errors from a damaged file become a DatabaseError naming the file."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except JaxgaitError:
            raise
        except (OSError, RuntimeError, KeyError, TypeError, ValueError) as e:
            where = args[0].path if isinstance(args[0], GaitDatabase) else args[1]
            raise DatabaseError(
                f"{where}: damaged database file ({type(e).__name__}: {e}); rebuild it"
            ) from None

    return wrapper


class GaitDatabase:
    """A gait database file: takes by subject, style and take number (HDF5, h5py).

    Create one (written atomically when the block ends)::

        with jaxgait.GaitDatabase.create("gait.h5") as db:
            db.add_take(motion, steps, subject="s01", style="slow", take=0)

    and read it::

        with jaxgait.GaitDatabase.open("gait.h5") as db:
            for key in db.takes(style="normal"):
                take = db.load(key)        # Take(key, motion, steps, attrs)

    Opening checks the file's format and ``schema_version`` and raises
    :class:`jaxgait.DatabaseError` / :class:`jaxgait.SchemaVersionError` with the reason.
    """

    def __init__(self, path: Path, file: h5py.File, *, writable: bool):
        self.path = Path(path)
        self._file = file
        self._writable = writable
        self._pending: Any = None

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(cls, path: str | os.PathLike, *, overwrite: bool = False,
               attrs: dict | None = None) -> GaitDatabase:
        """A new, empty database, written to ``path`` atomically when closed without error."""
        path = Path(path)
        if path.is_dir():
            raise DatabaseError(f"{path} is a folder: give the database a file name, e.g. "
                                f"{path / 'walks.h5'}")
        if path.exists() and not overwrite:
            raise DatabaseError(f"{path} exists already (pass overwrite=True to replace it)")
        path.parent.mkdir(parents=True, exist_ok=True)
        ctx = atomic_path(path)
        tmp = ctx.__enter__()
        f = h5py.File(tmp, "w")
        f.attrs["format"] = _FORMAT
        f.attrs["schema_version"] = DATABASE_SCHEMA_VERSION
        f.attrs["created_by"] = "jaxgait"
        for k, v in _json_attrs(attrs, str(path)).items():
            f.attrs["meta_" + k] = v
        f.create_group("takes")
        db = cls(path, f, writable=True)
        db._pending = ctx
        return db

    @classmethod
    def update(cls, path: str | os.PathLike) -> GaitDatabase:
        """Open an existing database to add takes: a copy is edited and swapped in on close."""
        path = Path(path)
        cls.open(path).close()  # validates format and version first
        ctx = atomic_path(path, copy_existing=True)
        tmp = ctx.__enter__()
        db = cls(path, h5py.File(tmp, "r+"), writable=True)
        db._pending = ctx
        return db

    @classmethod
    @_damaged_file_errors
    def open(cls, path: str | os.PathLike) -> GaitDatabase:
        """Open a database read-only (checks format and schema version)."""
        path = Path(path)
        if not path.is_file():
            raise DatabaseError(f"{path}: no such database file")
        try:
            f = h5py.File(path, "r")
        except OSError as e:
            raise DatabaseError(f"{path}: not a readable HDF5 file ({e})") from None
        try:
            fmt = f.attrs.get("format")
            if isinstance(fmt, bytes):
                fmt = fmt.decode()
            if fmt != _FORMAT:
                raise DatabaseError(
                    f"{path}: not a jaxgait database (format attribute {fmt!r}, expected "
                    f"{_FORMAT!r}); a model file is opened with jaxgait.load_model"
                )
            version = f.attrs.get("schema_version")
            if version is None:
                raise DatabaseError(f"{path}: no schema_version attribute; file is damaged")
            version = int(version)
            if version > DATABASE_SCHEMA_VERSION or version < 1:
                raise SchemaVersionError(
                    f"{path}: database schema version {version}, this jaxgait reads versions "
                    f"1 to {DATABASE_SCHEMA_VERSION}; upgrade jaxgait to read it"
                )
            if "takes" not in f:
                raise DatabaseError(f"{path}: the /takes group is missing; file is damaged")
        except BaseException:
            f.close()
            raise
        return cls(path, f, writable=False)

    def close(self, *, commit: bool = True) -> None:
        """Close the file; a database being written is renamed into place (if ``commit``)."""
        if self._file is None:
            return
        self._file.flush() if self._writable else None
        self._file.close()
        self._file = None
        if self._pending is not None:
            ctx, self._pending = self._pending, None
            if commit:
                ctx.__exit__(None, None, None)
            else:
                try:
                    raise DatabaseError("database write abandoned")
                except DatabaseError as e:
                    ctx.__exit__(type(e), e, e.__traceback__)

    def __enter__(self) -> GaitDatabase:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(commit=exc_type is None)

    def __del__(self):
        # An unclosed writer never replaces the destination: drop its temporary file.
        if getattr(self, "_file", None) is not None:
            try:
                self.close(commit=False)
            except Exception:
                pass

    def _f(self) -> h5py.File:
        if self._file is None:
            raise DatabaseError(f"{self.path}: the database is closed")
        return self._file

    # ------------------------------------------------------------------ writing
    def add_take(self, motion: Motion, steps, *, subject: str, style: str, take: int,
                 attrs: dict | None = None) -> TakeKey:
        """Store one take (its motion, skeleton and step segmentation) under subject/style/take."""
        if not self._writable:
            raise DatabaseError(f"{self.path} is open read-only; use GaitDatabase.update")
        subject = _check_name(subject, "subject")
        style = _check_name(style, "style")
        take = int(take)
        key = TakeKey(subject, style, take)
        where = f"{self.path}: take {subject}/{style}/{take}"
        if not isinstance(motion, Motion):
            raise DatabaseError(f"{where}: expected a jaxgait.Motion, got {type(motion).__name__}")
        finite = np.all(np.isfinite(motion.rotations)) and np.all(
            np.isfinite(motion.root_positions)
        )
        if not finite:
            raise DatabaseError(f"{where}: the motion has NaN or infinite values")
        b = np.asarray(steps.boundaries, dtype=np.int64)
        if b.size and (b[0] < 0 or b[-1] > motion.n_frames):
            raise DatabaseError(
                f"{where}: step boundaries {b[0]}..{b[-1]} fall outside the take's "
                f"{motion.n_frames} frames"
            )
        f = self._f()
        name = f"takes/{subject}/{style}/{take}"
        if name in f:
            raise DatabaseError(f"{where} exists already")
        g = f.create_group(name)
        g.attrs["subject"] = subject
        g.attrs["style"] = style
        g.attrs["take"] = take
        g.attrs["fps"] = motion.fps
        g.attrs["length_unit"] = motion.length_unit
        if motion.up_axis != "y":  # optional: absent means Y up (files of Y-up takes unchanged)
            g.attrs["up_axis"] = motion.up_axis
        for k, v in _json_attrs(attrs, where).items():
            g.attrs["meta_" + k] = v
        g.create_dataset("root_positions", data=motion.root_positions, compression="gzip",
                         compression_opts=4, shuffle=True)
        g.create_dataset("rotations", data=motion.rotations, compression="gzip",
                         compression_opts=4, shuffle=True)
        g.create_dataset("boundaries", data=b)
        g.create_dataset("labels", data=np.array(list(steps.labels), dtype=h5py.string_dtype()))
        g.create_dataset("contacts", data=np.asarray(steps.contacts, dtype=bool))
        sk = g.create_group("skeleton")
        skel = motion.skeleton
        sk.create_dataset("names", data=np.array(list(skel.names), dtype=h5py.string_dtype()))
        sk.create_dataset("parents", data=np.asarray(skel.parents, dtype=np.int64))
        sk.create_dataset("offsets", data=skel.offsets)
        sk.create_dataset("end_site_parents", data=np.asarray(skel.end_site_parents, np.int64))
        sk.create_dataset("end_site_offsets", data=skel.end_site_offsets.reshape(-1, 3))
        return key

    # ------------------------------------------------------------------ reading
    @_damaged_file_errors
    def takes(self, subject: str | None = None, style: str | None = None) -> list[TakeKey]:
        """Keys of the stored takes, optionally filtered by subject and/or style (sorted)."""
        f = self._f()
        out = []
        for s in f["takes"]:
            if subject is not None and s != subject:
                continue
            for st in f["takes"][s]:
                if style is not None and st != style:
                    continue
                for t in f["takes"][s][st]:
                    out.append(TakeKey(s, st, int(t)))
        return sorted(out)

    def __len__(self) -> int:
        return len(self.takes())

    def __iter__(self) -> Iterator[Take]:
        for k in self.takes():
            yield self.load(k)

    @property
    @_damaged_file_errors
    def subjects(self) -> list[str]:
        return sorted(self._f()["takes"])

    @property
    @_damaged_file_errors
    def styles(self) -> list[str]:
        f = self._f()
        return sorted({st for s in f["takes"] for st in f["takes"][s]})

    @property
    @_damaged_file_errors
    def attrs(self) -> dict:
        """User metadata given to :meth:`create`."""
        f = self._f()
        return {k[5:]: json.loads(v) for k, v in f.attrs.items() if k.startswith("meta_")}

    @_damaged_file_errors
    def load(self, key: TakeKey | Sequence) -> Take:
        """Read one take back (motion, skeleton, step segmentation, attributes)."""
        from ..data._steps import StepSegmentation

        try:
            subject, style, take = key
            key = TakeKey(str(subject), str(style), int(take))
        except (TypeError, ValueError):
            raise DatabaseError(f"{self.path}: a take key is (subject, style, take number), "
                                f"e.g. one of db.takes(); got {key!r}") from None
        name = f"takes/{key.subject}/{key.style}/{key.take}"
        f = self._f()
        where = f"{self.path}: take {key.subject}/{key.style}/{key.take}"
        if name not in f:
            raise DatabaseError(f"{where} is not in the database")
        g = f[name]
        try:
            sk = g["skeleton"]
            skeleton = Skeleton(
                tuple(n.decode() if isinstance(n, bytes) else str(n) for n in sk["names"][()]),
                tuple(int(p) for p in sk["parents"][()]),
                sk["offsets"][()],
                tuple(int(p) for p in sk["end_site_parents"][()]),
                sk["end_site_offsets"][()],
            )
            motion = Motion(skeleton, float(g.attrs["fps"]), g["root_positions"][()],
                            g["rotations"][()], str(g.attrs.get("length_unit", "m")),
                            up_axis=str(g.attrs.get("up_axis", "y")))
            labels = tuple(x.decode() if isinstance(x, bytes) else str(x)
                           for x in g["labels"][()])
            steps = StepSegmentation(g["boundaries"][()].astype(np.int64), labels,
                                     g["contacts"][()].astype(bool))
            attrs = {k[5:]: json.loads(v) for k, v in g.attrs.items() if k.startswith("meta_")}
        except KeyError as e:
            raise DatabaseError(f"{where}: missing field ({e}); the file is damaged") from None
        except (JaxgaitError, ValueError, TypeError, OSError) as e:
            raise DatabaseError(f"{where}: stored data is invalid: {e}") from None
        return Take(key, motion, steps, attrs)

    def __repr__(self) -> str:
        if self._file is None:
            return f"GaitDatabase({str(self.path)!r}, closed)"
        return (f"GaitDatabase({str(self.path)!r}: {len(self)} takes, "
                f"{len(self.subjects)} subjects, styles {self.styles})")


@dataclass
class BuildReport:
    """What :func:`build_database` stored and what it could not use (with the reason)."""

    path: Path
    stored: list[TakeKey]
    failures: list[tuple[str, str]]
    written: bool = True  # False when no file could be used: nothing written, nothing replaced
    treadmill: list[tuple[str, float]] = field(default_factory=list)
    """``(path, belt speed m/s)`` of the takes found (or declared) to be treadmill walks."""

    def __str__(self) -> str:
        lines = [f"{self.path}: stored {len(self.stored)} takes, {len(self.failures)} failed"
                 + ("" if self.written else "; nothing written (an existing file is kept)")]
        lines += [f"  {p}: {why}" for p, why in self.failures]
        lines += [f"  {p}: {treadmill_note(v)}" for p, v in self.treadmill]
        return "\n".join(lines)


def treadmill_note(speed: float, off: str = "treadmill=False") -> str:
    """How a build reports a treadmill take (`off`: how to keep it as recorded)."""
    return (f"a treadmill or in-place walk (belt {speed:.2f} m/s): stored as the overground "
            f"walk, its root rebuilt from its stance feet ({off} keeps it as recorded)")


def _checked_entries(entries) -> list[tuple[str | os.PathLike, str, str]]:
    """``entries`` as a list of ``(path, subject, style)``, each checked (the index named); a
    file listed twice is refused (its take would be stored, and weigh in training, twice)."""
    if isinstance(entries, str | bytes | os.PathLike):
        raise DatabaseError(f"build_database: entries must be (bvh_path, subject, style) "
                            f"tuples, got the single {type(entries).__name__} {entries!r}")
    out, seen = [], {}
    for i, entry in enumerate(entries):
        if isinstance(entry, str | bytes) or not isinstance(entry, Sequence) or len(entry) != 3:
            raise DatabaseError(f"build_database: entry {i} must be (bvh_path, subject, "
                                f"style), got {entry!r}")
        bvh_path, subject, style = entry
        for what, v in (("subject", subject), ("style", style)):
            if not isinstance(v, str | int | np.integer) or isinstance(v, bool) or (
                    isinstance(v, str) and not v.strip()):
                raise DatabaseError(f"build_database: entry {i} ({bvh_path}): the {what} must "
                                    f"be a non-empty string, got {v!r}")
        if isinstance(bvh_path, str | os.PathLike):
            where = os.path.realpath(bvh_path)
            if where in seen:
                raise DatabaseError(f"build_database: entry {i} ({bvh_path}) is the file of "
                                    f"entry {seen[where]} again; list each take once")
            seen[where] = i
        out.append((bvh_path, str(subject).strip(), str(style).strip()))
    if not out:
        raise DatabaseError("build_database got no entries")
    return out


def _check_build_options(length_unit, up_axis, fps, treadmill="auto") -> None:
    """Refuse a bad option once, before any file is read (not once per file)."""
    from .bvh import _parse_unit, _parse_up_axis

    if not (isinstance(treadmill, bool | np.bool_)
            or (isinstance(treadmill, str) and treadmill == "auto")):
        raise ConfigurationError(f"build_database: treadmill={treadmill!r} must be 'auto', True "
                                 "or False")
    if length_unit is not None:
        _parse_unit(length_unit)
    if up_axis is not None:
        _parse_up_axis(up_axis)
    if fps is not None:
        try:
            ok = math.isfinite(float(fps)) and float(fps) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ConfigurationError(f"build_database: fps={fps!r} must be a positive number "
                                     "of frames per second")


def build_database(
    path: str | os.PathLike,
    entries: Iterable[tuple[str | os.PathLike, str, str]],
    *,
    length_unit: str | float | None = None,
    up_axis: str | None = None,
    fps: float | None = None,
    feet=None,
    treadmill: bool | Literal["auto"] = "auto",
    overwrite: bool = False,
    progress: bool = True,
) -> BuildReport:
    """Read BVH files into a new gait database: heading normalised, steps detected.

    Every entry ``(bvh_path, subject, style)`` is read with :func:`jaxgait.read_bvh`, rotated
    to walk along +Z from the origin (:func:`jaxgait.normalize_heading`) and segmented into
    steps (:func:`jaxgait.detect_steps`); takes are numbered per subject x style in the order
    given. A file that cannot be used is reported (path and reason) in the returned
    :class:`BuildReport` and printed, never silently dropped; the others are stored. When no
    file can be used nothing is written (``report.written`` is False): an existing database
    at ``path`` is not replaced by an empty one. The entries and options are checked before
    any file is read.

    **Arguments:**

    - `path`: the database file to write (atomically).
    - `entries`: ``(bvh_path, subject, style)`` tuples, each file once.
    - `length_unit`: the files' length unit, or metres per file unit (default: inferred per
      file from the body's size, see :func:`jaxgait.read_bvh`).
    - `up_axis`: the files' up axis (``"y"``, ``"z"``, ...; default: inferred per file from
      the body, see :func:`jaxgait.read_bvh`); every take is stored Y-up.
    - `fps`: resample every take to this frame rate (:meth:`jaxgait.Motion.resample`) before
      its steps are detected; a model has one frame rate, so takes recorded at different rates
      (CMU's 120 fps beside 30 fps data) need it. Default: keep each file's rate.
    - `feet`: foot joints override for step detection, e.g. ``("LeftFoot", "RightFoot")``
      (default: found by name, see :func:`jaxgait.find_feet`).
    - `treadmill`: takes recorded on a treadmill or exported "in place" (the root stays put
      while the stance foot rides a belt) are stored as the overground walk
      (:func:`jaxgait.from_treadmill`: the root moved so that the stance foot stands), so that
      steps, speeds and training work as for walks over the floor. ``"auto"`` (default): the
      takes :func:`jaxgait.is_treadmill_walk` finds; ``True``: every take; ``False``: none.
      The report lists them, and each such take's ``treadmill_belt`` attribute holds the
      belt's median velocity ``(v_x, v_z)`` (m/s, in the file's axes, before the heading is
      normalised).
    - `overwrite`: replace an existing database.
    - `progress`: show a progress bar.

    **Returns:** a :class:`BuildReport` (``.stored`` keys, ``.failures`` (path, reason)).

    ```python
    report = jaxgait.build_database("mine.h5", [("walk.bvh", "anna", "slow")], progress=False)
    ```
    """
    from .._progress import progress_bar as tqdm
    from ..data._steps import detect_steps
    from ..motion._motion import normalize_heading
    from ..motion._root import from_treadmill, is_treadmill_walk, treadmill_belt
    from .bvh import read_bvh

    entries = _checked_entries(entries)
    _check_build_options(length_unit, up_axis, fps, treadmill)
    treadmill = treadmill if isinstance(treadmill, str) else bool(treadmill)
    stored: list[TakeKey] = []
    on_belts: list[tuple[str, float]] = []
    failures: list[tuple[str, str]] = []
    counters: dict[tuple[str, str], int] = {}
    db = GaitDatabase.create(path, overwrite=overwrite)
    try:
        for bvh_path, subject, style in tqdm(entries, desc="importing BVH", disable=not progress):
            on_belt = None
            try:
                motion = read_bvh(bvh_path, length_unit=length_unit, up_axis=up_axis,
                                  feet=feet)
                if fps is not None:
                    motion = motion.resample(fps)
                attrs = {"source": os.fspath(bvh_path)}
                if treadmill is not False:
                    belt = treadmill_belt(motion, feet=feet)
                    if treadmill is True or is_treadmill_walk(motion, belt, feet=feet):
                        motion = from_treadmill(motion, belt, feet=feet)
                        attrs["treadmill_belt"] = [float(v) for v in belt]
                        on_belt = (os.fspath(bvh_path), float(np.hypot(*belt)))
                motion = normalize_heading(motion)
                steps = detect_steps(motion, feet=feet)
                k = (str(subject), str(style))
                n = counters.get(k, 0)
                stored.append(db.add_take(motion, steps, subject=subject, style=style, take=n,
                                          attrs=attrs))
                counters[k] = n + 1
                if on_belt is not None:
                    on_belts.append(on_belt)
            except JaxgaitError as e:
                moved = "" if on_belt is None else (
                    f" (after it was moved off the belt as a treadmill or in-place walk, belt "
                    f"{on_belt[1]:.2f} m/s; treadmill=False keeps it as recorded)")
                failures.append((os.fspath(bvh_path), str(e) + moved))
            except OSError as e:
                failures.append((os.fspath(bvh_path), f"cannot read: {e}"))
    except BaseException:
        db.close(commit=False)
        raise
    db.close(commit=bool(stored))
    report = BuildReport(Path(path), stored, failures, written=bool(stored), treadmill=on_belts)
    if failures or on_belts:
        print(report)
    return report
