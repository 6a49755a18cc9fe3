"""The ``jaxgait`` command line: a thin layer over the library.

``jaxgait demo`` runs the paper's whole pipeline on the embedded synthetic walker; the other
subcommands are its pieces (``import``, ``train``, ``adapt``, ``synth``, ``info``). Every user
mistake ends with a one-line message on stderr and exit status 2 (bad arguments) or 1 (bad
files or data), never a traceback.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

__all__ = ["main"]

DEMO_INTERPS = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)


class CLIError(Exception):
    """A user-facing failure: printed without a traceback, exit status 1."""


def _say(msg: str) -> None:
    print(msg, flush=True)


# ------------------------------------------------------------------------------ helpers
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
        styles = sorted({k[1] for k in keys})
        raise CLIError(
            f"{path} has no model for subject {subject!r}, style {style!r}; "
            f"subjects: {', '.join(subjects[:8])}{' ...' if len(subjects) > 8 else ''}; "
            f"styles: {', '.join(styles)}"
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

    from ._synthesis import synthesize_walk

    walk = synthesize_walk(model, n_steps=n_steps)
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
        import matplotlib  # noqa: F401

        return True
    except ImportError:
        return False


# ------------------------------------------------------------------------------ commands
def cmd_demo(args) -> int:
    import jax
    import numpy as np

    from . import render as _render_check  # noqa: F401  (fails fast if the extra is broken)
    from ._adaptation import train_gait_models
    from ._interpolation import interpolate
    from ._synthetic import synthetic_database
    from .io.bvh import write_bvh
    from .io.database import GaitDatabase
    from .io.model_file import save_model

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n_subjects = args.subjects or (6 if args.small else 41)
    takes = args.takes or (2 if args.small else 3)
    t_start = time.perf_counter()

    _say(f"[1/5] synthetic database: {n_subjects} subjects x slow/normal/fast x {takes} takes")
    db_path = synthetic_database(
        out / "synthetic_gait.h5", n_subjects=n_subjects, takes_per_style=takes,
        key=jax.random.key(args.seed), overwrite=True,
    )

    _say("[2/5] training the average model and adapting every subject x speed")
    average, bank, keys = train_gait_models(db_path, progress=True)
    save_model(out / "average_model.h5", average)
    save_model(out / "adapted_models.h5", bank, metadata={"keys": [list(k) for k in keys]})

    subjects = sorted({k[0] for k in keys})
    subject = args.subject or subjects[0]
    if (subject, "slow") not in keys or (subject, "fast") not in keys:
        raise CLIError(f"subject {subject!r} has no slow and fast models; subjects: {subjects}")
    slow = bank[keys.index((subject, "slow"))]
    fast = bank[keys.index((subject, "fast"))]

    _say(f"[3/5] synthesizing subject {subject} from slow (interp 0) to fast (interp 1)")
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
    if _have_render() and not args.no_render:
        _say("[4/5] rendering pictures and an animation")
        pictures = _demo_pictures(out, db_path, subject, walks, rows)
    else:
        _say("[4/5] rendering skipped (install the 'render' extra: matplotlib, imageio)")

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

    _say("[5/5] done\n")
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
    import numpy as np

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
        render.save_strip(p, walks[t].motion)
        pics.append(p)
    p = fig_dir / f"walk_interp_{1.0:+.1f}.gif"
    render.save_animation(p, walks[1.0].motion)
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
    del np
    return pics


def cmd_import(args) -> int:
    from .io.database import build_database

    folder = Path(args.folder)
    if not folder.is_dir():
        raise CLIError(f"{folder}: not a folder")
    mapping = Path(args.mapping)
    if not mapping.is_file():
        raise CLIError(f"{mapping}: no such mapping file")
    entries = []
    with open(mapping, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        need = {"file", "subject", "style"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise CLIError(
                f"{mapping}: the first line must name the columns file,subject,style "
                f"(got {reader.fieldnames})"
            )
        for lineno, row in enumerate(reader, start=2):
            if not row["file"] or not row["subject"] or not row["style"]:
                raise CLIError(f"{mapping}, line {lineno}: empty file, subject or style")
            entries.append((folder / row["file"], row["subject"], row["style"]))
    if not entries:
        raise CLIError(f"{mapping}: no takes listed")
    report = build_database(args.out, entries, length_unit=args.length_unit)
    _say(f"wrote {args.out}")
    failures = getattr(report, "failures", None) or []
    if failures:
        _say(f"{len(failures)} file(s) could not be used:")
        for item in failures:
            _say(f"  {item}")
    return 0


def cmd_train(args) -> int:
    from ._em import train_average_model
    from .io.model_file import save_model

    result = train_average_model(
        args.database, style=args.style, max_iterations=args.iterations, progress=True
    )
    model = result[0] if isinstance(result, tuple) else result
    save_model(args.out, model)
    _say(f"wrote the average model ({args.style} takes) to {args.out}")
    return 0


def cmd_adapt(args) -> int:
    from ._adaptation import adapt_all
    from .io.model_file import load_model, save_model

    average = load_model(args.average)
    if average.batch_shape:
        raise CLIError(f"{args.average}: expected the single average model, found a bank")
    by = tuple(s.strip() for s in args.by.split(","))
    bank, keys = adapt_all(average, args.database, by=by)
    save_model(args.out, bank, metadata={"keys": [list(k) for k in keys], "by": list(by)})
    _say(f"wrote {len(keys)} adapted models to {args.out}")
    return 0


def cmd_synth(args) -> int:
    from ._control import fit_interp_to_speed
    from ._interpolation import interpolate
    from ._synthesis import synthesize_walk
    from .io.bvh import write_bvh
    from .io.model_file import load_model

    path = Path(args.model)
    if args.model_b:
        model_a = load_model(path)
        model_b = load_model(args.model_b)
        if model_a.batch_shape or model_b.batch_shape:
            raise CLIError("with --model-b, both files must hold single models")
    else:
        bank, keys = _load_bank(path)
        if not bank.batch_shape:
            model_a = model_b = bank
        else:
            if not args.subject:
                raise CLIError(f"{path} holds a bank: choose --subject (and --style-a/--style-b)")
            model_a = _pick(bank, keys, args.subject, args.style_a, path)
            model_b = _pick(bank, keys, args.subject, args.style_b, path)
    interp = args.interp
    if args.speed is not None:
        fit = fit_interp_to_speed(model_a, model_b, args.speed, n_steps=args.steps)
        interp = fit.interp
        _say(f"interp {interp:+.3f} reaches {args.speed:.2f} m/s")
    walk = synthesize_walk(interpolate(model_a, model_b, interp), n_steps=args.steps)
    out = Path(args.out)
    write_bvh(out, walk.motion)
    _say(
        f"wrote {out}: {walk.motion.n_frames} frames, {len(walk.labels)} steps, "
        f"speed {walk.speed:.2f} m/s, interp {interp:+.3f}"
    )
    if args.gif:
        if not _have_render():
            raise CLIError("--gif needs the 'render' extra (matplotlib, imageio)")
        from . import render

        render.save_animation(args.gif, walk.motion)
        _say(f"wrote {args.gif}")
    return 0


def cmd_info(args) -> int:
    import h5py

    path = Path(args.file)
    if not path.is_file():
        raise CLIError(f"{path}: no such file")
    try:
        with h5py.File(path, "r") as f:
            fmt = str(f.attrs.get("format", ""))
    except OSError:
        raise CLIError(f"{path}: not an HDF5 file") from None
    if fmt == "jaxgait-model":
        from .io.model_file import load_model, load_model_metadata

        model = load_model(path)
        meta = load_model_metadata(path)
        kind = f"a bank of {model.batch_shape} models" if model.batch_shape else "one model"
        _say(f"{path}: jaxgait gait model file, {kind}")
        _say(f"  step models : {', '.join(model.step_names)} ({model.n_states} states each)")
        _say(f"  joints      : {model.n_joints} ({', '.join(model.joint_names)})")
        n_win = len(model.windows)
        _say(f"  features    : {model.n_features} ({n_win} windows), fps {model.fps:g}")
        if "keys" in meta:
            keys = meta["keys"]
            _say(f"  keys        : {len(keys)}, e.g. {', '.join('/'.join(k) for k in keys[:4])}")
        return 0
    from .io.database import GaitDatabase

    with GaitDatabase.open(path) as db:
        keys = db.takes()
        _say(f"{path}: jaxgait gait database, {len(keys)} takes")
        _say(f"  subjects : {len(db.subjects)} ({', '.join(list(db.subjects)[:8])}"
             f"{' ...' if len(db.subjects) > 8 else ''})")
        for style in db.styles:
            n = len(db.takes(style=style))
            _say(f"  style {style!r}: {n} takes")
    return 0


# ------------------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxgait",
        description="Statistical gait synthesis with trajectory HSMMs (Tilmanne & Dutoit).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    d = sub.add_parser("demo", help="the whole pipeline on the embedded synthetic walker",
                       description="Generate the synthetic database, train, adapt, synthesize "
                       "walks at interp -1..2 between one subject's slow and fast models, write "
                       "BVH files, pictures and a speed table.")
    d.add_argument("--out", default="jaxgait-demo", help="output folder (default: jaxgait-demo)")
    d.add_argument("--small", action="store_true", help="6 subjects x 2 takes instead of 41 x 3")
    d.add_argument("--subjects", type=int, help="number of subjects (overrides --small)")
    d.add_argument("--takes", type=int, help="takes per subject and speed (overrides --small)")
    d.add_argument("--subject", help="subject to synthesize (default: the first)")
    d.add_argument("--steps", type=int, default=8, help="steps per synthesized walk (default 8)")
    d.add_argument("--seed", type=int, default=0, help="random seed of the synthetic walker")
    d.add_argument("--no-render", action="store_true", help="skip pictures and animation")
    d.set_defaults(func=cmd_demo)

    i = sub.add_parser("import", help="a folder of BVH files + a mapping file -> database",
                       description="Read BVH files listed in a CSV mapping file (columns "
                       "file,subject,style; file relative to FOLDER) into a gait database.")
    i.add_argument("folder")
    i.add_argument("--mapping", required=True, help="CSV with columns file,subject,style")
    i.add_argument("--out", required=True, help="database file to write (.h5)")
    i.add_argument("--length-unit", default=None, help="m, cm, mm, in (default: inferred)")
    i.set_defaults(func=cmd_import)

    t = sub.add_parser("train", help="train the average model on one style of a database")
    t.add_argument("database")
    t.add_argument("--out", required=True, help="model file to write (.h5)")
    t.add_argument("--style", default="normal", help="style of the training takes (normal)")
    t.add_argument("--iterations", type=int, default=10, help="maximum EM iterations (10)")
    t.set_defaults(func=cmd_train)

    a = sub.add_parser("adapt", help="adapt the average model to every subject x style")
    a.add_argument("database")
    a.add_argument("--average", required=True, help="average model file")
    a.add_argument("--out", required=True, help="bank file to write (.h5)")
    a.add_argument("--by", default="subject,style", help="grouping fields (subject,style)")
    a.set_defaults(func=cmd_adapt)

    s = sub.add_parser("synth", help="synthesize a walk (interpolating two models)",
                       description="Synthesize a walk from a bank (with --subject, --style-a, "
                       "--style-b) or from two single model files (MODEL and --model-b).")
    s.add_argument("model", help="a bank file (from adapt) or a single model file")
    s.add_argument("--model-b", help="second single model file (interp 1)")
    s.add_argument("--subject", help="subject in the bank")
    s.add_argument("--style-a", default="slow", help="style at interp 0 (slow)")
    s.add_argument("--style-b", default="fast", help="style at interp 1 (fast)")
    s.add_argument("--interp", type=float, default=0.5, help="interpolation factor (0.5)")
    s.add_argument("--speed", type=float, help="target speed in m/s (fits interp)")
    s.add_argument("--steps", type=int, default=8, help="number of steps (8)")
    s.add_argument("--out", required=True, help="BVH file to write")
    s.add_argument("--gif", help="also write an animation (GIF or MP4)")
    s.set_defaults(func=cmd_synth)

    n = sub.add_parser("info", help="what a database or model file holds")
    n.add_argument("file")
    n.set_defaults(func=cmd_info)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for name in ("steps",):
        if getattr(args, name, None) is not None and getattr(args, name) < 2:
            parser.error(f"--{name} must be at least 2")
    from .errors import JaxgaitError

    try:
        return int(args.func(args) or 0)
    except (CLIError, JaxgaitError) as e:
        print(f"jaxgait {args.command}: error: {e}", file=sys.stderr)
        return 1
    except FileNotFoundError as e:
        print(f"jaxgait {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.exit(main())
