"""The ``jaxgait`` command line: a thin layer over the library.

``jaxgait demo`` runs the paper's whole pipeline on the embedded synthetic walker; the other
subcommands are its pieces (``import``, ``train``, ``adapt``, ``synth``, ``info``).

Conventions, the same for every subcommand:

- results go to stdout, progress to stderr (tqdm bars on a terminal; plain lines, one per stage,
  when stderr is a file or a pipe: no carriage returns or escape codes in logs); ``-q`` keeps
  only results and errors;
- nothing is written over an existing file unless ``--overwrite`` is given (checked before any
  work is done);
- every user mistake ends with ONE line ``jaxgait CMD: error: ...`` on stderr and exit status 2
  (bad arguments, from argparse) or 1 (bad files or data, :class:`jaxgait.JaxgaitError`); an
  unexpected exception keeps its traceback;
- this module imports neither jax nor the library at module level, so that ``jaxgait --help``
  answers at once: each command imports what it needs;
- compiled XLA programs are kept on disk between runs (JAX's persistent compilation cache, in
  ``$XDG_CACHE_HOME/jaxgait/xla``, by default ``~/.cache/jaxgait/xla``, at most 2 GB, least
  recently used entries dropped first), so a second ``jaxgait synth`` does not compile again.
  A ``JAX_COMPILATION_CACHE_DIR`` already set is used as it is; ``JAXGAIT_COMPILATION_CACHE=0``
  turns the cache off.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

__all__ = ["main"]

DEMO_INTERPS = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
SPEED_BOUNDS = (-2.0, 3.0)  # the interp range --speed searches (fit_interp_to_speed's default)


class CLIError(Exception):
    """A user-facing failure: printed as one line without a traceback, exit status 1."""


# ------------------------------------------------------------------------------ output
class _Out:
    """Where results and progress go; set once per :func:`main` call."""

    quiet = False

    @classmethod
    def bars(cls) -> bool:
        """Library tqdm bars: only on a terminal (they redraw lines with carriage returns)."""
        return not cls.quiet and _isatty(sys.stderr)

    @classmethod
    def lines(cls) -> bool:
        """Plain progress lines: when not quiet and there is no terminal to draw bars on."""
        return not cls.quiet and not _isatty(sys.stderr)


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _say(msg: str) -> None:
    """A result: stdout, always."""
    print(msg, flush=True)


def _stage(msg: str) -> None:
    """A progress line: stderr, unless quiet."""
    if not _Out.quiet:
        print(msg, file=sys.stderr, flush=True)


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


# ------------------------------------------------------------------------------ argument types
def _up_axis(value: str) -> str:
    """One of ``jaxgait.io.bvh.UP_AXES`` (``+z`` is ``z``)."""
    from .io.bvh import UP_AXES

    axis = value.strip().lower().lstrip("+")
    if axis not in UP_AXES:
        raise argparse.ArgumentTypeError(f"unknown up axis {value!r}: use one of "
                                         f"{', '.join(UP_AXES)}")
    return axis


def _length_unit(value: str):
    """A unit name of ``jaxgait.io.bvh.LENGTH_UNITS`` or a positive number of metres per unit."""
    try:
        x = float(value)
    except ValueError:
        from .io.bvh import LENGTH_UNITS

        if value.strip().lower() not in LENGTH_UNITS:
            raise argparse.ArgumentTypeError(
                f"unknown unit {value!r}: use one of {', '.join(LENGTH_UNITS)} or a number of "
                "metres per file unit (e.g. 0.0254)"
            ) from None
        return value.strip().lower()
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(
            f"{value!r}: a numeric unit is metres per file unit and must be positive")
    return x


def _feet(value: str):
    """``LEFT,RIGHT``, each an ankle name or ``ankle+toe``: the ``feet=`` of the library."""
    sides = [s.strip() for s in value.split(",")]
    if len(sides) != 2 or not all(sides):
        raise argparse.ArgumentTypeError(
            f"{value!r}: give the left and the right foot joint, e.g. LeftFoot,RightFoot "
            "(or ankle+toe per side: LeftFoot+LeftToe,RightFoot+RightToe)")
    out = []
    for s in sides:
        names = tuple(n.strip() for n in s.split("+"))
        if not 1 <= len(names) <= 2 or not all(names):
            raise argparse.ArgumentTypeError(f"{s!r}: one foot is an ankle name or ankle+toe")
        out.append(names[0] if len(names) == 1 else names)
    return tuple(out)


def _names(value: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in value.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError("give at least one joint name, e.g. Hips,Spine")
    return names


def _speed_profile(value: str):
    """``LO:HI`` (a ramp over the walk's steps) or ``V1,V2,...`` (one target per step), m/s.

    Returns ``("ramp", lo, hi)`` or ``("list", v1, v2, ...)``."""
    text = value.strip()
    ramp = ":" in text
    parts = [p.strip() for p in text.split(":" if ramp else ",")]
    if ramp and len(parts) != 2:
        raise argparse.ArgumentTypeError(
            f"{value!r}: a ramp is FROM:TO in m/s, e.g. 0.8:1.6 (or a list 0.9,1.2,1.5,1.2)")
    speeds = []
    for p in parts:
        try:
            v = float(p)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{value!r}: {p!r} is not a speed in m/s (give FROM:TO, e.g. 0.8:1.6, or a "
                "list, e.g. 0.9,1.2,1.5,1.2)") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{value!r}: speeds must be positive m/s, got {p}")
        speeds.append(v)
    if not ramp and len(speeds) < 3:
        raise argparse.ArgumentTypeError(
            f"{value!r}: a list needs one speed per step, at least 3 steps (start, steady, "
            "stop), e.g. 0.9,1.2,1.5,1.2")
    return ("ramp" if ramp else "list", *speeds)


def _finite(value: str) -> float:
    """A finite number."""
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {value!r}")
    return x


def _positive(value: str) -> float:
    """A positive finite number (a frame rate)."""
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {value!r}")
    return x


def _at_least(lo: int):
    def parse(value: str) -> int:
        try:
            n = int(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{value!r} is not a whole number") from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"must be at least {lo}, got {n}")
        return n

    parse.__name__ = "int"
    return parse


# ------------------------------------------------------------------------------ helpers
def _free(path, overwrite: bool) -> Path:
    """``path``, refused when it exists and ``--overwrite`` was not given."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise CLIError(f"{path} exists already; pass --overwrite to replace it")
    if path.is_dir():
        raise CLIError(f"{path} is a folder; give a file name")
    folder = path.parent
    if not folder.is_dir():
        raise CLIError(f"{path}: the folder {folder} does not exist" if not folder.exists()
                       else f"{path}: {folder} is not a folder")
    return path


def _existing(path, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise CLIError(f"{path}: no such {what}")
    if path.is_dir():
        raise CLIError(f"{path} is a folder, not a {what}")
    return path


def _listing(items, limit: int = 8) -> str:
    items = list(items)
    more = f" ... ({len(items)} in all)" if len(items) > limit else ""
    return ", ".join(map(str, items[:limit])) + more


def _load_bank(path: Path):
    from .io.model_file import load_model, load_model_metadata

    model = load_model(path)
    keys = [tuple(k) for k in load_model_metadata(path).get("keys", [])]
    return model, keys


def _pick(bank, keys, subject, style, path):
    if not bank.batch_shape:
        raise CLIError(f"{path} holds a single model, not a bank: give two model files instead")
    key = (subject, style)
    if key not in keys:
        subjects = sorted({k[0] for k in keys})
        if subject not in subjects:
            raise CLIError(f"{path} has no subject {subject!r}; subjects: {_listing(subjects)}")
        styles = sorted({k[-1] for k in keys if k[0] == subject})
        raise CLIError(
            f"{path} has no model for subject {subject!r}, style {style!r}; "
            f"styles of {subject!r}: {', '.join(styles)}"
        )
    return bank[keys.index(key)]


def _walk_table(rows) -> str:
    lines = ["| interp | speed (m/s) | mean step duration (s) | max stance slip (cm) |",
             "|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['interp']:+.1f} | {r['speed']:.3f} | {r['step_duration']:.3f} | "
            f"{100 * r['slip']:.2f} |"
        )
    return "\n".join(lines)


def _synth_row(model, interp, n_steps):
    import numpy as np

    from .synthesis._synthesis import synthesize

    walk = synthesize(model, n_steps=n_steps)
    b = walk.boundaries
    steady = np.diff(b)[1:-1] if len(b) > 3 else np.diff(b)
    return walk, {
        "interp": float(interp),
        "speed": float(walk.speed),
        "step_duration": float(np.mean(steady) / model.fps),
        "slip": float(np.max(walk.slip)) if len(walk.slip) else 0.0,
    }


def _have_render() -> bool:
    try:
        import imageio  # noqa: F401
        import matplotlib  # noqa: F401

        return True
    except ImportError:
        return False


def _check_animation(path) -> Path:
    """Refuse an animation file the render extra cannot write, before any work is done."""
    path = Path(path)
    if not _have_render():
        raise CLIError("--gif needs the 'render' extra: pip install 'jaxgait[render]'")
    ext = path.suffix.lower()
    if ext == ".mp4":
        from .render import mp4_writer

        if mp4_writer() is None:
            raise CLIError(f"{path}: MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg), which "
                           "is not installed; give a .gif name")
    elif ext != ".gif":
        raise CLIError(f"{path}: the animation is written as a .gif; got {ext or 'no extension'}")
    return path


def _styles_and_subjects(db) -> str:
    return f"styles: {', '.join(db.styles) or 'none'}; subjects: {_listing(db.subjects)}"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jaxgait")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown"


# ------------------------------------------------------------------------------ commands
_DEMO_OUTPUTS = ("synthetic_gait.h5", "average_model.h5", "adapted_models.h5", "walks",
                 "pictures", "speed_table.md", "summary.json")


def cmd_demo(args) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"{out} is a file; --out names the folder the demo writes into")
    taken = [name for name in _DEMO_OUTPUTS if (out / name).exists()]
    if taken and not args.overwrite:
        raise CLIError(f"{out}/ holds the outputs of an earlier run ({', '.join(taken)}); "
                       "pass --overwrite to replace them, or choose another --out")
    render = _have_render() and not args.no_render

    import jax
    import numpy as np

    from .data._synthetic import synthetic_database
    from .io.bvh import write_bvh
    from .io.database import GaitDatabase
    from .io.model_file import save_model
    from .synthesis._interpolation import interpolate
    from .training._pipeline import train_gait_models

    out.mkdir(parents=True, exist_ok=True)
    n_subjects = args.subjects or (6 if args.small else 41)
    takes = args.takes or (2 if args.small else 3)
    t_start = time.perf_counter()

    _stage(f"[1/5] synthetic database: {n_subjects} subjects x slow/normal/fast x {takes} takes")
    db_path = synthetic_database(
        out / "synthetic_gait.h5", n_subjects=n_subjects, takes_per_style=takes,
        key=jax.random.key(args.seed), overwrite=True, progress=_Out.bars(),
    )

    _stage("[2/5] training the average model and adapting every subject x speed")
    average, bank, keys = train_gait_models(db_path, progress=_Out.bars(),
                                            em_callback=_em_lines() if _Out.lines() else None)
    save_model(out / "average_model.h5", average,
               metadata={"training": {"command": "demo", "style": "normal",
                                      "database": db_path.name}})
    save_model(out / "adapted_models.h5", bank,
               metadata={"keys": [list(k) for k in keys], "by": ["subject", "style"]})

    subjects = sorted({k[0] for k in keys})
    subject = args.subject or subjects[0]
    if (subject, "slow") not in keys or (subject, "fast") not in keys:
        raise CLIError(f"subject {subject!r} has no slow and fast models; subjects: "
                       f"{_listing(subjects)}")
    slow = bank[keys.index((subject, "slow"))]
    fast = bank[keys.index((subject, "fast"))]

    _stage(f"[3/5] synthesizing subject {subject} from slow (interp 0) to fast (interp 1)")
    rows, walks = [], {}
    bvh_dir = out / "walks"
    bvh_dir.mkdir(exist_ok=True)
    for t in DEMO_INTERPS:
        walk, row = _synth_row(interpolate(slow, fast, t), t, args.steps)
        walks[t] = walk
        rows.append(row)
        write_bvh(bvh_dir / f"{subject}_interp_{t:+.1f}.bvh", walk.motion)

    with GaitDatabase.open(db_path) as db:
        recorded = {}
        for style in ("slow", "normal", "fast"):
            speeds = [db.load(k).attrs.get("speed") for k in db.takes(subject=subject, style=style)]
            speeds = [float(v) for v in speeds if v is not None]
            recorded[style] = float(np.mean(speeds)) if speeds else float("nan")

    pictures = []
    if render:
        _stage("[4/5] rendering pictures and an animation")
        pictures = _demo_pictures(out, db_path, subject, walks, rows)
    else:
        why = "--no-render" if args.no_render else \
            "install the 'render' extra: pip install 'jaxgait[render]'"
        _stage(f"[4/5] rendering skipped ({why})")

    table = _walk_table(rows)
    (out / "speed_table.md").write_text(
        f"Subject {subject}, interpolation between its slow (0) and fast (1) models.\n\n"
        + table + "\n"
    )
    summary = {
        "subject": subject, "rows": rows, "recorded_speed": recorded,
        "n_models": len(keys), "seconds": time.perf_counter() - t_start,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))

    _stage("[5/5] done")
    _say(table)
    _say(
        "\nrecorded speeds of " + subject + ": "
        + ", ".join(f"{s} {v:.2f} m/s" for s, v in recorded.items())
    )
    _say(f"\noutputs in {out}/ ({time.perf_counter() - t_start:.0f} s):")
    _say(f"  database        {db_path.name}")
    _say("  models          average_model.h5, adapted_models.h5 "
         f"({len(keys)} subject x speed models)")
    _say(f"  walks (BVH)     walks/{subject}_interp_*.bvh ({len(rows)} files)")
    for p in pictures:
        _say(f"  picture         {p.relative_to(out)}")
    _say("  table           speed_table.md, summary.json")
    return 0


def _demo_pictures(out: Path, db_path: Path, subject, walks, rows) -> list[Path]:
    from . import render
    from .io.database import GaitDatabase

    pics = []
    fig_dir = out / "pictures"
    fig_dir.mkdir(exist_ok=True)
    interps = [r["interp"] for r in rows]
    p = fig_dir / "speed_vs_interp.png"
    render.save_speed_vs_interp(p, interps, [r["speed"] for r in rows])
    pics.append(p)
    for t in (0.0, 1.0, 2.0):
        p = fig_dir / f"strip_interp_{t:+.1f}.png"
        render.save_strip(p, walks[t])
        pics.append(p)
    p = fig_dir / f"walk_interp_{1.0:+.1f}.gif"
    render.save_animation(p, walks[1.0])
    pics.append(p)
    with GaitDatabase.open(db_path) as db:
        takes = {style: [(t.motion, t.steps) for t in (db.load(k) for k in
                                                       db.takes(subject=subject, style=style))]
                 for style in ("slow", "normal", "fast")}
    p = fig_dir / "fig1_left_knee_slow_normal_fast.png"
    render.save_figure(p, render.plot_joint_curves(takes, "LeftLeg", time="fraction"))
    pics.append(p)
    # Fig. 2: recorded steps (grey) against synthesized ones (black), left hip, per speed.
    original, synthesized = {}, {}
    for style, t in (("slow", 0.0), ("fast", 1.0)):
        original[style] = [s for m, st in takes[style]
                           for s in render.joint_steps(m, st, "LeftUpLeg")]
        synthesized[style] = render.joint_steps(walks[t].motion, walks[t], "LeftUpLeg")
    p = fig_dir / "fig2_left_hip_recorded_vs_synthesized.png"
    render.save_steps_comparison(p, original, synthesized,
                                 title=f"{subject}: left hip, recorded (grey) vs synthesized")
    pics.append(p)
    return pics


def _em_lines():
    """An EM callback printing one plain line per iteration (for logs, not terminals)."""
    def callback(p) -> None:
        _stage(f"  EM iteration {p.iteration}: log-likelihood/frame {p.per_frame:.3f}"
               + (f", relative improvement {p.relative_improvement:.2e}"
                  if math.isfinite(p.relative_improvement) else ""))

    return callback


def _read_mapping(mapping: Path, folder: Path) -> list[tuple[Path, str, str]]:
    """The ``(file, subject, style)`` rows of a mapping CSV (UTF-8, a byte-order mark allowed;
    header names and cells stripped of spaces, header names case-insensitive); every mistake
    is one error naming the file and its line."""
    need = ("file", "subject", "style")
    entries, seen = [], {}
    try:
        with open(mapping, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = [h.strip().lower() for h in next(reader, [])]
            if not set(need) <= set(header):
                raise CLIError(
                    f"{mapping}: the first line must name the columns file,subject,style "
                    f"(got {','.join(header) or 'nothing'})")
            col = {n: header.index(n) for n in need}
            for row in reader:
                line = reader.line_num
                if not any(c.strip() for c in row):
                    continue  # blank line
                if len(row) < len(header):
                    raise CLIError(f"{mapping}, line {line}: {len(row)} values where the "
                                   f"header names {len(header)} columns")
                file, subject, style = (row[col[n]].strip() for n in need)
                if not file or not subject or not style:
                    raise CLIError(f"{mapping}, line {line}: empty file, subject or style")
                if file in seen:
                    raise CLIError(f"{mapping}, line {line}: {file} is listed already on "
                                   f"line {seen[file]}")
                seen[file] = line
                entries.append((folder / file, subject, style))
    except UnicodeDecodeError as e:
        bad = e.object[e.start:e.start + 1]
        raise CLIError(f"{mapping}: not UTF-8 text ({e.reason} at byte {bad!r}); save the "
                       "mapping as UTF-8 CSV") from None
    except csv.Error as e:
        raise CLIError(f"{mapping}: not a readable CSV file ({e})") from None
    if not entries:
        raise CLIError(f"{mapping}: no takes listed")
    return entries


def cmd_import(args) -> int:
    folder = Path(args.folder)
    if not folder.is_dir():
        raise CLIError(f"{folder}: no such folder")
    mapping = _existing(args.mapping, "mapping file")
    out = _free(args.out, args.overwrite)
    entries = _read_mapping(mapping, folder)

    from .io.database import build_database, treadmill_note

    if _Out.lines():
        _stage(f"importing {len(entries)} BVH files from {folder}")
    # build_database prints its report when a file fails; the command prints each failure once
    # itself (on stderr, with the summary), so the library's copy is dropped.
    with contextlib.redirect_stdout(io.StringIO()):
        report = build_database(out, entries, length_unit=args.length_unit,
                                up_axis=args.up_axis, fps=args.fps, feet=args.feet,
                                treadmill={"auto": "auto", "on": True,
                                           "off": False}[args.treadmill],
                                overwrite=args.overwrite,
                                progress=_Out.bars())
    for path, why in report.failures:
        why = _one_line(why)  # BVH errors name the file (and line) themselves
        print(why if why.startswith(str(path)) else f"{path}: {why}", file=sys.stderr)
    if not report.written:
        raise CLIError(f"none of the {len(entries)} files could be used; nothing written"
                       + (f" ({out} is kept as it was)" if out.exists() else ""))
    for path, belt in report.treadmill:
        _say(f"{path}: {treadmill_note(belt, '--treadmill off')}")
    _say(f"wrote {out}: {len(report.stored)} takes")
    if report.failures:
        raise CLIError(f"{len(report.failures)} of {len(entries)} files could not be used "
                       f"({len(report.stored)} takes stored in {out})")
    return 0


def _training_style(path, style):
    """The style to train on: the one asked for, else "normal", else the only one."""
    from .io.database import GaitDatabase

    with GaitDatabase.open(path) as db:
        styles = db.styles
        if style is not None:
            if style not in styles:
                raise CLIError(f"{path} has no takes of style {style!r}; "
                               f"{_styles_and_subjects(db)}")
            return style, len(db.takes(style=style)), len(db.subjects)
        if "normal" in styles:
            style = "normal"
        elif len(styles) == 1:
            style = styles[0]
            _stage(f"{path} has one style, {style!r}: training on it")
        else:
            raise CLIError(f"{path} has no 'normal' takes; choose --style "
                           f"({_styles_and_subjects(db)})")
        return style, len(db.takes(style=style)), len(db.subjects)


def _source_conventions(database, style) -> dict:
    """The length unit and up axis of a style's takes, when they all share one (else none):
    ``synth`` writes its BVH in them by default."""
    from .io.database import GaitDatabase

    units, ups = set(), set()
    with GaitDatabase.open(database) as db:
        for k in db.takes(style=style):
            motion = db.load(k).motion
            numeric = motion.length_unit.endswith("m/unit")  # an explicit scale, "0.0254 m/unit"
            units.add(float(motion.length_unit.split()[0]) if numeric
                      else motion.length_unit.split()[0])
            ups.add(motion.up_axis)
    out = {}
    if len(units) == 1:
        out["length_unit"] = units.pop()
    if len(ups) == 1:
        out["up_axis"] = ups.pop()
    return out


def _output_conventions(path, args) -> tuple:
    """``(length_unit, up_axis)`` for the written BVH: the options, else the training data's
    (recorded by ``train``, kept by ``adapt``), else metres and Y up."""
    from .io.model_file import load_model_metadata

    training = load_model_metadata(path).get("training") or {}
    training = training.get("average_training") or training
    unit = args.length_unit if args.length_unit is not None else training.get("length_unit")
    up = args.up_axis if args.up_axis is not None else training.get("up_axis")
    return unit, up


def cmd_train(args) -> int:
    database = _existing(args.database, "database file")
    out = _free(args.out, args.overwrite)
    style, n_takes, n_subjects = _training_style(database, args.style)

    from .io.model_file import save_model
    from .training._em import train_average_model

    _stage(f"training the average model on {n_takes} {style!r} takes of {n_subjects} subjects "
           f"(at most {args.iterations} EM iterations)")
    result = train_average_model(
        database, style=style, max_iterations=args.iterations, joints=args.joints,
        feet=args.feet, progress=_Out.bars(), callback=_em_lines() if _Out.lines() else None,
    )
    model = result[0] if isinstance(result, tuple) else result
    training = {"command": "train", "database": str(database), "style": style,
                "max_iterations": args.iterations, "joints": list(model.joint_names),
                "feet": [list(side) for side in model.feet] if model.feet else None,
                **_source_conventions(database, style)}
    save_model(out, model, metadata={"training": training})
    _say(f"wrote the average model ({style} takes, {model.n_joints} joints) to {out}")
    return 0


def cmd_adapt(args) -> int:
    database = _existing(args.database, "database file")
    average_path = _existing(args.average, "model file")
    out = _free(args.out, args.overwrite)
    by = tuple(s.strip() for s in args.by.split(",") if s.strip())
    bad = [f for f in by if f not in ("subject", "style")]
    if bad or not by:
        raise CLIError(f"--by {args.by!r}: group by subject, style or subject,style")

    from .io.database import GaitDatabase
    from .io.model_file import load_model, load_model_metadata, save_model
    from .training._adaptation import adapt_all

    _stage(f"loading {average_path}")
    average = load_model(average_path)
    if average.batch_shape:
        raise CLIError(f"{average_path}: expected the single average model, found a bank of "
                       f"{math.prod(average.batch_shape)} models")
    if args.feet is not None:
        # Adaptation reads the feet the average model was trained with (model.feet): the
        # takes must be converted exactly as the training takes were.
        given = tuple((f,) if isinstance(f, str) else tuple(f) for f in args.feet)
        own = tuple(tuple(f) for f in (average.feet or ()))
        if tuple(s[0] for s in given) != tuple(s[0] for s in own) or any(
                len(g) == 2 and g != o for g, o in zip(given, own)):
            raise CLIError(
                f"--feet {'+'.join(given[0])},{'+'.join(given[1])}: {average_path} was trained "
                f"with feet {','.join('+'.join(s) for s in own) or 'found by name'}, which "
                "adaptation uses; retrain with jaxgait train --feet to change them")
    with GaitDatabase.open(database) as db:
        groups = {tuple(getattr(k, f) for f in by) for k in db.takes()}
    _stage(f"adapting the average model to {len(groups)} groups ({' x '.join(by)}); "
           "compiled once for all groups")
    t0 = time.perf_counter()
    def adapted(done: int, total: int) -> None:  # plain lines when not drawing a bar
        if done == total or done % max(1, total // 10) == 0:
            _stage(f"adapted {done}/{total} groups ({time.perf_counter() - t0:.0f} s)")

    bank, keys = adapt_all(average, database, by=by, progress=_Out.bars(),
                           callback=adapted if _Out.lines() else None)
    _stage(f"adapted {len(keys)} models in {time.perf_counter() - t0:.0f} s")
    training = {"command": "adapt", "database": str(database), "average": str(average_path),
                "by": list(by),
                "average_training": load_model_metadata(average_path).get("training")}
    save_model(out, bank, metadata={"keys": [list(k) for k in keys], "by": list(by),
                                    "training": training})
    _say(f"wrote {len(keys)} adapted models to {out}")
    return 0


def _speed_range(model_a, model_b, n_steps, first_foot="left"):
    """Relaxed speeds (m/s) at the ends of the interp range --speed searches."""
    import jax.numpy as jnp

    from .synthesis._control import relaxed_frames, relaxed_speed
    from .synthesis._synthesis import walk_labels

    labels = jnp.asarray(walk_labels(n_steps, first_foot, model_a.step_names,
                                     model_a.trained_steps))
    n_frames = relaxed_frames(model_a, model_b, labels, *SPEED_BOUNDS)
    return [float(relaxed_speed(model_a, model_b, jnp.asarray(t, model_a.mean.dtype), labels,
                                n_frames=n_frames)) for t in SPEED_BOUNDS]


def cmd_synth(args) -> int:
    path = _existing(args.model, "model file")
    out = _free(args.out, args.overwrite)
    gif = _free(_check_animation(args.gif), args.overwrite) if args.gif else None
    if args.seed is not None and not args.sample:
        raise CLIError("--seed chooses the random walk of --sample; add --sample")
    profile = args.speed_profile
    if profile is not None:
        given = [f for f, v in (("--interp", args.interp), ("--speed", args.speed),
                                ("--sample", args.sample or None)) if v is not None]
        if given:
            raise CLIError(f"--speed-profile sets every step's speed itself; drop {given[0]}")
        if args.contacts != "off":
            raise CLIError("--contacts works on walks at one interp; drop it with "
                           "--speed-profile")
        if profile[0] == "list" and args.steps is not None and args.steps != len(profile) - 1:
            raise CLIError(f"--speed-profile lists {len(profile) - 1} speeds (one per step) but "
                           f"--steps is {args.steps}; drop --steps or give {args.steps} speeds")
    n_steps = args.steps if args.steps is not None else (
        len(profile) - 1 if profile is not None and profile[0] == "list" else 8)
    if profile is not None and n_steps < 3:
        raise CLIError(f"--speed-profile needs at least 3 steps (start, steady, stop); "
                       f"--steps is {n_steps}")

    from .io.bvh import write_bvh
    from .io.model_file import load_model
    from .synthesis._interpolation import interpolate
    from .synthesis._synthesis import synthesize

    _stage(f"loading {path}")
    single = None  # why the walk has one model only (then --speed/--speed-profile cannot work)
    if args.subject_b and (args.model_b or not args.subject):
        raise CLIError("--subject-b names the second subject of a bank: give --subject too "
                       "(and no --model-b)")
    if args.model_b:
        model_a = load_model(path)
        model_b = load_model(_existing(args.model_b, "model file"))
        if model_a.batch_shape or model_b.batch_shape:
            raise CLIError("with --model-b, both files must hold single models")
        what = f"{path.name} (interp 0) and {Path(args.model_b).name} (interp 1)"
    else:
        bank, keys = _load_bank(path)
        if not bank.batch_shape:
            model_a = model_b = bank
            what = path.name
            single = f"{path} holds a single model: give a bank with --subject, or --model-b"
        else:
            if not args.subject:
                raise CLIError(f"{path} holds a bank: choose --subject (and --style-a/--style-b); "
                               f"subjects: {_listing(sorted({k[0] for k in keys}))}")
            subject_a, subject_b = args.subject, args.subject_b or args.subject

            def style_of(subject, wanted, default):
                own = sorted({k[-1] for k in keys if k[0] == subject})
                if wanted is not None or (subject, default) in keys or len(own) != 1:
                    return wanted or default, own  # asked for (checked by _pick)
                return own[0], own  # not asked for, one style recorded: that style

            style_a, own_a = style_of(subject_a, args.style_a, "slow")
            style_b, _ = style_of(subject_b, args.style_b, "fast")
            model_a = _pick(bank, keys, subject_a, style_a, path)
            model_b = _pick(bank, keys, subject_b, style_b, path)
            if subject_a == subject_b:
                what = f"{subject_a}: {style_a} (interp 0) and {style_b} (interp 1)"
            else:
                what = f"{subject_a} {style_a} (interp 0) and {subject_b} {style_b} (interp 1)"
            if (subject_a, style_a) == (subject_b, style_b) and len(own_a) == 1:
                from collections import Counter

                count = Counter(k[0] for k in keys)
                several = sorted(k for k, c in count.items() if c > 1)
                single = (
                    f"subject {subject_a!r} has one style in {path}, {style_a!r}, and a model "
                    "cannot be interpolated with itself: give --subject-b to walk between two "
                    "subjects" + (f", or choose a subject with several styles "
                                  f"({_listing(several)})" if several else ""))
                if profile is None and args.speed is None:
                    _say(f"{subject_a} has one style, {style_a!r}: synthesizing its model "
                         "(give --style-a/--style-b for banks with several, or --subject-b)")
            elif (subject_a, style_a) == (subject_b, style_b):
                single = (f"--style-a and --style-b are both {style_a!r}: give two different "
                          f"styles of {subject_a!r} ({', '.join(own_a)}), or --subject-b")
    if profile is not None:
        if single is not None:
            raise CLIError(f"--speed-profile interpolates two models; {single}")
        return _synth_profile(args, model_a, model_b, profile, n_steps, what, out, gif)
    interp = 0.5 if args.interp is None else args.interp
    if args.speed is not None:
        from .synthesis._control import fit_interp_to_speed

        if single is not None:
            raise CLIError(f"--speed interpolates two models; {single}")
        _stage(f"fitting the interp of {what} to {args.speed:g} m/s")
        lo, hi = sorted(_speed_range(model_a, model_b, n_steps, args.first_foot))
        if not lo <= args.speed <= hi:
            raise CLIError(
                f"--speed {args.speed:g} m/s cannot be reached with {what}: the reachable range "
                f"is {lo:.2f} to {hi:.2f} m/s (interp {SPEED_BOUNDS[0]:g} to "
                f"{SPEED_BOUNDS[1]:g})")
        fit = fit_interp_to_speed(model_a, model_b, args.speed, n_steps=n_steps,
                                  bounds=SPEED_BOUNDS, first_foot=args.first_foot)
        interp = fit.interp
        _say(f"interp {interp:+.3f} reaches {args.speed:.2f} m/s")
    key = None
    if args.sample:
        import jax

        key = jax.random.key(0 if args.seed is None else args.seed)
    how = f"sampled, seed {0 if args.seed is None else args.seed}" if args.sample else "mean"
    _stage(f"synthesizing {n_steps} steps at interp {interp:+.3f} ({how})")
    contacts = {"off": False, "auto": "auto", "on": True}[args.contacts]
    walk = synthesize(interpolate(model_a, model_b, interp), n_steps=n_steps, key=key,
                      contacts=contacts, first_foot=args.first_foot)
    unit, up = _output_conventions(path, args)
    write_bvh(out, walk.motion, length_unit=unit, up_axis=up)
    _say(
        f"wrote {out}: {walk.motion.n_frames} frames, {len(walk.labels)} steps, "
        f"speed {walk.speed:.2f} m/s, interp {interp:+.3f}"
    )
    if gif is not None:
        from . import render

        _stage(f"rendering {gif} ({walk.motion.n_frames} frames)")
        render.save_animation(gif, walk)
        _say(f"wrote {gif}")
    return 0


def _synth_profile(args, model_a, model_b, profile, n_steps, what, out, gif) -> int:
    """``synth --speed-profile``: per-step interps fitted to per-step target speeds
    (:func:`jaxgait.fit_speed_profile`), one walk through them (its ``synthesize_profile``)."""
    import warnings

    import numpy as np

    from .errors import ConfigurationError, ConvergenceWarning
    from .io.bvh import write_bvh
    from .synthesis._profile import fit_speed_profile

    spec = (":" if profile[0] == "ramp" else ",").join(f"{v:g}" for v in profile[1:])
    if profile[0] == "ramp":
        targets = np.linspace(profile[1], profile[2], n_steps)
    else:
        targets = np.asarray(profile[1:], np.float64)
    _stage(f"fitting {n_steps} per-step interps of {what} to the speeds "
           + ", ".join(f"{v:.2f}" for v in targets) + " m/s")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        try:
            fit = fit_speed_profile(model_a, model_b, targets, first_foot=args.first_foot)
        except ConfigurationError as e:
            if "outside what these models walk at" not in str(e):
                raise
            raise CLIError(f"--speed-profile {spec}: {_one_line(e)}") from None
    if not fit.converged:
        why = "; ".join(str(w.message) for w in caught) or fit.result
        _stage(f"warning: {why}")
    inner = slice(1, -1)  # the start and stop steps follow their neighbours, not a target
    rel = np.abs(fit.speeds[inner] - targets[inner]) / targets[inner]
    _say("step | target (m/s) | speed (m/s) | interp")
    for i, (v, t) in enumerate(zip(fit.speeds, fit.interps, strict=True)):
        speed = "start" if i == 0 else "stop" if i == n_steps - 1 else f"{v:.3f}"
        _say(f"{i:4d} | {targets[i]:12.3f} | {speed:>11} | {t:+.3f}")
    walk = fit.walk
    unit, up = _output_conventions(Path(args.model), args)
    write_bvh(out, walk.motion, length_unit=unit, up_axis=up)
    _say(f"wrote {out}: {walk.motion.n_frames} frames, {len(walk.labels)} steps, speeds "
         f"{np.nanmin(fit.speeds):.2f} to {np.nanmax(fit.speeds):.2f} m/s, largest error "
         f"{100 * rel.max():.1f} % of the target (steady steps)")
    if gif is not None:
        from . import render

        _stage(f"rendering {gif} ({walk.motion.n_frames} frames)")
        render.save_animation(gif, walk)
        _say(f"wrote {gif}")
    return 0


def _range(values, fmt="{:g}") -> str:
    lo, hi = min(values), max(values)
    return fmt.format(lo) if lo == hi else f"{fmt.format(lo)} to {fmt.format(hi)}"


def cmd_info(args) -> int:
    path = _existing(args.file, "file")
    with open(path, "rb") as f:
        head = f.read(16)
    if path.suffix.lower() == ".bvh" or head.lstrip().upper().startswith(b"HIERARCHY"):
        return _info_bvh(path, args.length_unit, args.up_axis)
    import h5py

    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
    except OSError:
        raise CLIError(f"{path}: neither a BVH file nor an HDF5 file "
                       "(jaxgait database or model)") from None
    fmt = attrs.get("format", "")
    fmt = fmt.decode() if isinstance(fmt, bytes) else str(fmt)
    if fmt == "jaxgait-model":
        return _info_model(path, attrs)
    if fmt == "jaxgait-database":
        return _info_database(path)
    raise CLIError(f"{path}: an HDF5 file, but neither a jaxgait database nor a model file "
                   f"(format attribute {fmt!r})")


def _info_model(path: Path, attrs) -> int:
    import numpy as np

    from .io.model_file import load_model, load_model_metadata

    model = load_model(path)
    meta = load_model_metadata(path)
    shape = tuple(model.batch_shape)
    if shape:
        n = math.prod(shape)
        kind = f"a bank of {n} models" + (f" {shape}" if len(shape) > 1 else "")
    else:
        kind = "one model"
    version = attrs.get("jaxgait_version", meta.get("jaxgait_version", "not recorded"))
    version = version.decode() if isinstance(version, bytes) else str(version)
    _say(f"{path}: jaxgait model file, {kind}")
    if "keys" in meta:
        keys = ["/".join(map(str, k)) for k in meta["keys"]]
        by = " x ".join(meta.get("by", [])) or "group"
        _say(f"  keys          : {len(keys)} ({by}): {_listing(keys, 12)}")
    _say(f"  joints        : {model.n_joints} ({', '.join(model.joint_names)})")
    _say(f"  fps           : {model.fps:g}")
    _say(f"  step models   : {', '.join(model.step_names)} ({model.n_states} states each)")
    _say(f"  trained steps : {', '.join(model.trained_steps)}")
    max_dur = model.max_duration
    _say(f"  max_duration  : {max_dur if max_dur is not None else 'not set'} frames")
    feet = model.feet
    _say("  feet          : " + (", ".join(f"{side} {'+'.join(names)}" for side, names in
                                           zip(("left", "right"), feet)) if feet else "not set"))
    scale = np.asarray(model.stride_scale, dtype=float).ravel()
    _say(f"  stride_scale  : {_range(scale.tolist(), '{:.3f}')}")
    _say(f"  features      : {model.n_features} ({len(model.windows)} windows)")
    _say(f"  jaxgait       : {version}")
    training = meta.get("training")
    if training:
        _say("  training      : " + ", ".join(
            f"{k}={_short(v)}" for k, v in training.items() if v is not None))
    return 0


def _short(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}={_short(v)}" for k, v in value.items() if v is not None) + "}"
    if isinstance(value, list):
        return "+".join(_short(v) for v in value) if len(value) <= 2 else \
            f"[{len(value)} items]"
    return str(value)


def _info_database(path: Path) -> int:
    from collections import Counter

    import numpy as np

    from .io.database import GaitDatabase

    with GaitDatabase.open(path) as db:
        keys = db.takes()
        subjects, styles = db.subjects, db.styles
        frames, fps, units, ups, steps, labels = [], set(), set(), set(), [], Counter()
        belts = []
        for k in keys:
            take = db.load(k)
            if "treadmill_belt" in take.attrs:
                belts.append(float(np.hypot(*take.attrs["treadmill_belt"])))
            frames.append(take.motion.n_frames)
            fps.add(float(take.motion.fps))
            units.add(take.motion.length_unit)
            ups.add(take.motion.up_axis.upper())
            steps.append(take.steps.n_steps)
            labels.update(take.steps.labels)
    _say(f"{path}: jaxgait gait database, {len(keys)} takes, {len(subjects)} subjects, "
         f"{len(styles)} styles")
    _say(f"  subjects : {_listing(subjects, 12)}")
    _say(f"  styles   : {', '.join(styles)}")
    if keys:
        _say(f"  frames   : {sum(frames)} in all, {_range(frames)} per take")
        _say(f"  fps      : {_range(sorted(fps))}")
        _say(f"  length   : {', '.join(sorted(units))} (stored in metres)")
        _say(f"  up axis  : {', '.join(sorted(ups))} in the files (stored Y up)")
        _say(f"  steps    : {sum(steps)} in all, {_range(steps)} per take")
        if belts:
            _say(f"  treadmill: {len(belts)} takes recorded on a belt of "
                 f"{_range(belts, '{:.2f}')} m/s (stored as overground walks)")
        _say("  labels   : " + ", ".join(f"{name} {n}" for name, n in sorted(labels.items())))
        counts = Counter((k.subject, k.style) for k in keys)
        width = max(len("subject"), *(len(s) for s in subjects))
        cols = [max(len(st), 3) for st in styles]
        _say("  takes per subject x style:")
        _say("    " + "subject".ljust(width)
             + "".join(f"  {st:>{w}}" for st, w in zip(styles, cols)))
        for s in subjects:
            _say("    " + s.ljust(width)
                 + "".join(f"  {counts[(s, st)]:>{w}}" for st, w in zip(styles, cols)))
    return 0


def _info_bvh(path: Path, length_unit, up_axis=None) -> int:
    from .data._steps import detect_steps
    from .errors import JaxgaitError
    from .io.bvh import read_bvh
    from .motion._feet import find_feet
    from .synthesis._control import walking_speed

    motion = read_bvh(path, length_unit=length_unit, up_axis=up_axis)
    skel = motion.skeleton
    _say(f"{path}: BVH file, {motion.n_frames} frames at {motion.fps:g} fps "
         f"({motion.n_frames / motion.fps:.2f} s)")
    _say(f"  joints  : {skel.n_joints} ({_listing(skel.names, 30)})")
    scale = motion.length_scale
    _say(f"  length  : {motion.length_unit}"
         + (f", {scale:g} m per file unit" if scale is not None else ""))
    _say(f"  up axis : {'+' if not motion.up_axis.startswith('-') else ''}{motion.up_axis.upper()}"
         + (" (given)" if up_axis is not None else " (inferred from the body)")
         + ("" if motion.up_axis == "y" else ", read as Y up"))
    try:
        feet = find_feet(skel)
        _say(f"  feet    : left {'+'.join(feet[0])}, right {'+'.join(feet[1])}")
    except JaxgaitError as e:
        _say(f"  feet    : not found ({_one_line(e)})")
        return 0
    from .motion._root import from_treadmill, is_treadmill_walk, treadmill_belt

    belt = treadmill_belt(motion)
    if is_treadmill_walk(motion, belt):
        import numpy as np

        _say(f"  belt    : {float(np.hypot(*belt)):.2f} m/s under the stance feet: a treadmill "
             "or in-place walk (jaxgait import stores it as the overground walk; the steps "
             "and speed below are that walk's)")
        motion = from_treadmill(motion, belt)
    try:
        steps = detect_steps(motion)
    except JaxgaitError as e:
        _say(f"  steps   : not detected ({_one_line(e)})")
        return 0
    _say(f"  steps   : {steps.n_steps} ({', '.join(steps.labels)})")
    try:
        _say(f"  speed   : {walking_speed(motion, steps):.2f} m/s")
    except JaxgaitError as e:
        _say(f"  speed   : not measured ({_one_line(e)})")
    return 0


# ------------------------------------------------------------------------------ parser
class _Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line (argparse prints the whole usage first)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="jaxgait",
        description="Statistical gait synthesis with trajectory HSMMs (Tilmanne & Dutoit).",
        epilog="Results go to stdout, progress to stderr; `jaxgait COMMAND --help` for details.",
    )
    p.add_argument("--version", action="version", version=f"jaxgait {_version()}")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress, only results and errors")
    # the same flag after the subcommand; SUPPRESS keeps a -q given before it
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="no progress, only results and errors")
    writes = argparse.ArgumentParser(add_help=False)
    writes.add_argument("--overwrite", action="store_true",
                        help="replace output files that exist already")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    feet_help = ("foot joints LEFT,RIGHT, each an ankle or ankle+toe, e.g. LeftFoot,RightFoot "
                 "(default: found by name)")

    d = sub.add_parser("demo", parents=[common, writes],
                       help="the whole pipeline on the embedded synthetic walker",
                       description="Generate the synthetic database, train, adapt, synthesize "
                       "walks at interp -1..2 between one subject's slow and fast models, write "
                       "BVH files, pictures and a speed table.")
    d.add_argument("--out", default="jaxgait-demo", help="output folder (default: jaxgait-demo)")
    d.add_argument("--small", action="store_true", help="6 subjects x 2 takes instead of 41 x 3")
    d.add_argument("--subjects", type=_at_least(1), help="number of subjects (overrides --small)")
    d.add_argument("--takes", type=_at_least(1),
                   help="takes per subject and speed (overrides --small)")
    d.add_argument("--subject", help="subject to synthesize (default: the first)")
    d.add_argument("--steps", type=_at_least(2), default=8,
                   help="steps per synthesized walk (default 8)")
    d.add_argument("--seed", type=int, default=0, help="random seed of the synthetic walker")
    d.add_argument("--no-render", action="store_true", help="skip pictures and animation")
    d.set_defaults(func=cmd_demo)

    i = sub.add_parser("import", parents=[common, writes],
                       help="a folder of BVH files + a mapping file -> database",
                       description="Read BVH files listed in a CSV mapping file (columns "
                       "file,subject,style; file relative to FOLDER) into a gait database. "
                       "Exits with status 1 when any file could not be used (each is listed).")
    i.add_argument("folder")
    i.add_argument("--mapping", required=True, help="CSV with columns file,subject,style")
    i.add_argument("--out", required=True, help="database file to write (.h5)")
    i.add_argument("--length-unit", type=_length_unit, default=None, metavar="UNIT",
                   help="the files' length unit (m, cm, mm, in, ft, cmu) or metres per file "
                   "unit (default: inferred from the body's size)")
    i.add_argument("--up-axis", type=_up_axis, default=None, metavar="AXIS",
                   help="the files' up axis (y, z, x, -y, -z, -x; default: inferred from the "
                   "body); takes are stored Y up")
    i.add_argument("--fps", type=_positive, default=None,
                   help="resample every take to this frame rate (default: keep each file's; "
                   "takes of different rates need it)")
    i.add_argument("--feet", type=_feet, help=feet_help)
    i.add_argument("--treadmill", choices=("auto", "on", "off"), default="auto",
                   help="takes recorded on a treadmill or exported in place are stored as the "
                   "overground walk (the root moved so that the stance foot stands): 'auto' "
                   "(default) the takes whose stance feet ride a belt, 'on' every take, 'off' "
                   "none")
    i.set_defaults(func=cmd_import)

    t = sub.add_parser("train", parents=[common, writes],
                       help="train the average model on one style of a database")
    t.add_argument("database")
    t.add_argument("--out", required=True, help="model file to write (.h5)")
    t.add_argument("--style", default=None,
                   help="style of the training takes (default: normal, or the only style)")
    t.add_argument("--iterations", type=_at_least(1), default=10,
                   help="maximum EM iterations (10)")
    t.add_argument("--joints", type=_names, metavar="A,B,C",
                   help="the joints to model (default: the locomotion joints: the chains from "
                   "the root to the feet, hands and head)")
    t.add_argument("--feet", type=_feet, help=feet_help)
    t.set_defaults(func=cmd_train)

    a = sub.add_parser("adapt", parents=[common, writes],
                       help="adapt the average model to every subject x style")
    a.add_argument("database")
    a.add_argument("--average", required=True, help="average model file")
    a.add_argument("--out", required=True, help="bank file to write (.h5)")
    a.add_argument("--by", default="subject,style", help="grouping fields (subject,style)")
    a.add_argument("--feet", type=_feet,
                   help="check the foot joints LEFT,RIGHT: adaptation uses those the average "
                   "model was trained with, and refuses others")
    a.set_defaults(func=cmd_adapt)

    s = sub.add_parser("synth", parents=[common, writes],
                       help="synthesize a walk (interpolating two models)",
                       description="Synthesize a walk from a bank (with --subject, --style-a, "
                       "--style-b) or from two single model files (MODEL and --model-b).")
    s.add_argument("model", help="a bank file (from adapt) or a single model file")
    s.add_argument("--model-b", help="second single model file (interp 1)")
    s.add_argument("--subject", help="subject in the bank")
    s.add_argument("--subject-b", help="subject at interp 1 (default: --subject): walks "
                   "between two subjects, e.g. of a bank with one style per subject")
    s.add_argument("--style-a", default=None,
                   help="style at interp 0 (slow; a subject's one style when it has one)")
    s.add_argument("--style-b", default=None,
                   help="style at interp 1 (fast; a subject's one style when it has one)")
    s.add_argument("--interp", type=_finite, default=None, help="interpolation factor (0.5)")
    s.add_argument("--speed", type=_positive, help="target speed in m/s (fits interp)")
    s.add_argument("--speed-profile", type=_speed_profile, metavar="FROM:TO|V1,V2,...",
                   help="a walk that changes speed: a ramp of target speeds in m/s over the "
                   "steps (0.8:1.6) or one target per step (0.9,1.2,1.5,1.2); fits one interp "
                   "per step")
    s.add_argument("--steps", type=_at_least(2), default=None,
                   help="number of steps (8; with a --speed-profile list, its length)")
    s.add_argument("--first-foot", choices=("left", "right"), default="left",
                   help="the foot that swings first (left); where the model has a trained start "
                   "step of one foot only, choose that foot to start with it")
    s.add_argument("--sample", action="store_true",
                   help="sample durations and trajectory noise instead of the mean walk")
    s.add_argument("--contacts", choices=("off", "auto", "on"), default="off",
                   help="keep the stance foot the lowest foot by correcting the poses: 'auto' "
                   "where the stance foot is more than 1 cm above the other, 'on' always "
                   "(meant for extrapolated walks; it can change the speed; default off)")
    s.add_argument("--seed", type=int, help="random seed of --sample (0)")
    s.add_argument("--out", required=True, help="BVH file to write")
    s.add_argument("--length-unit", type=_length_unit, default=None, metavar="UNIT",
                   help="length unit of the written BVH (default: the training data's)")
    s.add_argument("--up-axis", type=_up_axis, default=None, metavar="AXIS",
                   help="up axis of the written BVH (y, z, ...; default: the training data's)")
    s.add_argument("--gif", help="also write an animated GIF of the walk (matplotlib, imageio)")
    s.set_defaults(func=cmd_synth)

    n = sub.add_parser("info", parents=[common],
                       help="what a database, model or BVH file holds")
    n.add_argument("file")
    n.add_argument("--length-unit", type=_length_unit, default=None, metavar="UNIT",
                   help="a BVH file's length unit (default: inferred)")
    n.add_argument("--up-axis", type=_up_axis, default=None, metavar="AXIS",
                   help="a BVH file's up axis (default: inferred from the body)")
    n.set_defaults(func=cmd_info)
    return p


COMPILATION_CACHE_BYTES = 2 * 1024**3


def compilation_cache_dir() -> Path | None:
    """Where the CLI keeps compiled programs (None: cache turned off); see the module docstring."""
    if os.environ.get("JAXGAIT_COMPILATION_CACHE", "").strip().lower() in {"0", "off", "no",
                                                                          "false"}:
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jaxgait" / "xla"


def _use_compilation_cache() -> None:
    """Point JAX's persistent compilation cache at :func:`compilation_cache_dir`.

    Set through the environment before jax is imported (each command imports it lazily); when
    jax is already imported (``main`` called from Python), the caller's JAX settings stand.
    """
    path = compilation_cache_dir()
    if path is None or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    if "jax" in sys.modules:  # main() called from Python: the caller configures JAX itself
        return
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(COMPILATION_CACHE_BYTES))


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Library warnings as one ``warning:`` line on stderr (no source path, no code line);
    shown under -q too: they are about the result."""
    print(f"jaxgait: warning: {_one_line(message)}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _Out.quiet = bool(args.quiet)
    _use_compilation_cache()
    from .errors import JaxgaitError

    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args.func(args) or 0)
    except (CLIError, JaxgaitError) as e:
        print(f"jaxgait {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"jaxgait {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (``jaxgait info x.h5 | head``): stop quietly, as Unix tools do;
        # stdout goes to devnull so that Python's flush at exit does not raise again
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return 141  # 128 + SIGPIPE
    except OSError as e:  # a file the command reads or writes: one line, no traceback
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"jaxgait {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.exit(main())
