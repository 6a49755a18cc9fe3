"""Does ``estimate_interp`` order recorded walks by their speed? (issue 14 item 4)

For every actor group of Bandai-Namco dataset-2 (the session groups of
``paper_experiments.BANDAI_GROUPS``: the Hips ``OFFSET`` of the BVH header, see the data's
SOURCE.md), the group's lowest-speed and fast models are trained and adapted from its takes, and
every recorded take of the group is placed between them with
``jaxgait.estimate_interp(low, fast, window, steps=window_steps, objective="hsmm",
variances="interpolated")`` on the take's steady middle steps. The claim is that the estimated
interp orders the takes as their recorded speed does (``jaxgait.walking_speed`` over the same
steps): Spearman's rank correlation between the two, per group, at least 0.8.

Why the full HSMM likelihood of ``interpolate(low, fast, t)`` here, and not ``estimate_interp``'s
defaults (the trajectory objective with the variances held at interp 0.5): those defaults are
made for walks synthesized at the MLPG mean, whose residuals are far smaller than the model
variances, so that the variances' log-determinant would pull the estimate towards the tighter
model. A recorded take varies as much as the takes the models were trained on, and the model
at ``t`` (means, variances and duration pdfs) is then the likelihood to maximise; the HSMM one
scores the recorded frames themselves, the trajectory one a trajectory as MLPG would smooth it.
Measured on all 10 takes per style, 5 EM iterations (2026-12-24), Spearman's rho of groups A, B
and C:

=====================  ======  ======  ======
objective, variances   A       B       C
=====================  ======  ======  ======
hsmm, interpolated     0.950   0.842   0.802
hsmm, fixed            0.923   0.755   0.786
trajectory, interp.    0.785   0.859   0.797
trajectory, fixed      0.917   0.744   0.786
=====================  ======  ======  ======

Only the first holds the bar in every group; with held variances every take lands near its own
style's model (a style classifier), with interpolated ones the interps also follow speed within
a style (last column of the results table). The trajectory objective with interpolated
variances falls to 0.785 on group A (its log-determinant term, as on synthesized walks).

Spearman's rho is computed here as the Pearson correlation of the (tie-averaged) ranks; the
test checks it against ``scipy.stats.spearmanr``.

Usage::

    python notebooks/speed_ordering.py                 # all 10 takes per style of dataset-2
    python notebooks/speed_ordering.py --takes 3       # the first 3 takes per style

Writes ``notebooks/results/speed_ordering.md`` (per-group table and per-take rows) and
``speed_ordering.csv`` (one row per take). Only public names of ``jaxgait`` are used.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
from paper_experiments import BANDAI_GROUPS  # noqa: E402

BAR = 0.8  # the bar on Spearman's rho, per group
BOUNDS = (-2.0, 3.0)  # estimate_interp's default scan
WINDOW = 6  # cyclic steps of each take the interp is estimated from (the steady middle)


def ranks(x) -> np.ndarray:
    """Ranks 1..n of ``x``, ties given their average rank."""
    x = np.asarray(x, np.float64)
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        tie = x == v
        r[tie] = r[tie].mean()
    return r


def spearman(x, y) -> float:
    """Spearman's rank correlation: Pearson's correlation of the ranks."""
    rx, ry = ranks(x), ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float(np.sum(rx * ry) / np.sqrt(np.sum(rx**2) * np.sum(ry**2)))


def steady_window(take, n_steps: int = WINDOW):
    """The middle ``n_steps`` cyclic steps of a recorded take: ``(motion, StepSegmentation)``.

    The takes start from standing and accelerate over their first steps and slow down over the
    last ones (SOURCE.md); the middle cyclic (``left``/``right``) steps are the steady walk.
    One window length for every take also means one compilation of the estimate (the objective
    is traced for a number of steps and a padded frame count)."""
    import jaxgait

    b = np.asarray(take.steps.boundaries)
    labels = tuple(take.steps.labels)
    cyclic = [i for i, lab in enumerate(labels) if lab in ("left", "right")]
    n = min(n_steps, len(cyclic))
    first = cyclic[(len(cyclic) - n) // 2]
    lo, hi = int(b[first]), int(b[first + n])
    steps = jaxgait.StepSegmentation(b[first:first + n + 1] - lo, labels[first:first + n],
                                     np.asarray(take.steps.contacts)[lo:hi])
    return take.motion.slice(lo, hi), steps


def measure(dataset2: Path, work: Path, *, takes: int = 10, em_iterations: int = 5,
            window: int = WINDOW, objective: str = "hsmm", variances: str = "interpolated",
            progress: bool = True) -> dict:
    """Train the groups' models (or load them from ``work``) and estimate every take's interp.

    **Returns:** ``{"groups": {group: {"low": style, "rho": float, "rho_full": float,
    "takes": [row, ...]}}, "settings": {...}}``; a row is ``{"file", "style", "role", "speed",
    "full_speed", "interp"}``: ``speed`` over the window's steady steps (what the interp is
    estimated from), ``full_speed`` over the whole take's steady steps.
    """
    import jaxgait

    t_start = time.perf_counter()

    def say(msg):
        if progress:
            print(f"[speed ordering {time.perf_counter() - t_start:6.0f} s] {msg}", flush=True)

    entries, style_of = [], {}
    for group, styles in BANDAI_GROUPS.items():
        for style, role in styles.items():
            files = sorted(dataset2.glob(f"dataset-2_walk_{style}_*.bvh"))[:takes]
            entries += [(f, group, role) for f in files]
            style_of.update({f.name: style for f in files})
    tag = f"t{takes}_em{em_iterations}"
    db_path, bank_path = work / f"bandai_{tag}.h5", work / f"bank_{tag}.h5"
    failures: list[str] = []
    trained = not (bank_path.is_file() and db_path.is_file())
    if not trained:
        bank = jaxgait.load_model(bank_path)
        keys = [tuple(k) for k in jaxgait.load_model_metadata(bank_path)["keys"]]
        say(f"loaded {len(keys)} models from {bank_path}")
    else:
        say(f"building the database of {len(entries)} takes")
        report = jaxgait.build_database(db_path, entries, overwrite=True, progress=False)
        failures = [str(f) for f, _ in report.failures]
        say(f"training (EM {em_iterations}) and adapting {len(BANDAI_GROUPS)} groups")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the joint-set note and "no start steps" (expected)
            _, bank, keys = jaxgait.train_gait_models(
                db_path, average_style="normal", em_iterations=em_iterations,
                sat_iterations=0, group_chunk=1, progress=False)
        jaxgait.save_model(bank_path, bank, metadata={"keys": [list(k) for k in keys]})
    groups = {}
    with jaxgait.GaitDatabase.open(db_path) as db:
        for group, styles in BANDAI_GROUPS.items():
            low = "slow" if "slow" in styles.values() else "normal"
            a = jaxgait.select_model(bank, keys, group, low)
            b = jaxgait.select_model(bank, keys, group, "fast")
            rows = []
            for k in db.takes(subject=group):
                take = db.load(k)
                source = take.attrs.get("source")
                name = Path(str(source)).name if source else f"{k.style}_{k.take}"
                motion, steps = steady_window(take, window)
                speed = float(jaxgait.walking_speed(motion, steps))
                full = float(jaxgait.walking_speed(take.motion, take.steps))
                t_hat = float(jaxgait.estimate_interp(a, b, motion, steps=steps, bounds=BOUNDS,
                                                      objective=objective, variances=variances))
                rows.append({"file": name, "style": style_of.get(name, ""), "role": k.style,
                             "speed": speed, "full_speed": full, "interp": t_hat})
                say(f"{group} {name}: {speed:.2f} m/s ({full:.2f} whole take), "
                    f"interp {t_hat:+.3f}")
            interps = [r["interp"] for r in rows]
            rho = spearman([r["speed"] for r in rows], interps)
            rho_full = spearman([r["full_speed"] for r in rows], interps)
            groups[group] = {"low": low, "rho": rho, "rho_full": rho_full, "takes": rows}
            say(f"{group}: Spearman {rho:.3f} (whole-take speeds {rho_full:.3f}) over "
                f"{len(rows)} takes")
    return {"groups": groups,
            "settings": {"takes_per_style": takes, "em_iterations": em_iterations,
                         "window": window, "bounds": list(BOUNDS), "failures": failures,
                         "objective": objective, "variances": variances, "trained": trained,
                         "seconds": time.perf_counter() - t_start}}


def write_results(result: dict, out_dir: Path, *, command: str,
                  name: str = "speed_ordering") -> Path:
    """``{name}.md`` and ``{name}.csv`` in ``out_dir``.

    Besides rho per group, the table gives two reference numbers computed from the same rows:
    the rho a pure style classifier would reach (interp 0 for every take of the interp-0
    style, 1 for the other: the speeds' overlap between the two styles bounds it), and rho
    within each style (does the interp follow speed among takes of one style?)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    s = result["settings"]
    lines = [
        "# Speed ordering of recorded walks by estimate_interp (Bandai-Namco dataset-2)",
        "",
        f"Command: `{command}` ({s['seconds']:.0f} s on {platform.machine()}, "
        f"{os.cpu_count()} CPUs{'' if s['trained'] else ', the trained models read from --work'}"
        f"). First {s['takes_per_style']} takes per style, "
        f"{s['em_iterations']} EM iterations (the models are trained and adapted on these "
        "takes); interp 0 = the group's lowest style model, 1 = its fast model. Each take's "
        f"interp is `estimate_interp(low, fast, window, steps=window_steps, "
        f"objective={s['objective']!r}, variances={s['variances']!r})` on its middle "
        f"{s['window']} cyclic steps (the steady walk; scan {s['bounds'][0]:g} .. "
        f"{s['bounds'][1]:g}); its recorded speed is `walking_speed` over the same window "
        f"(and, for reference, over the whole take). Bar: Spearman >= {BAR} per group.",
        "",
        "| group | interp 0 | takes | Spearman rho (speed, interp) | bar met | rho, whole-take "
        "speeds | rho of a pure style classifier | rho within each style |",
        "|---|---|---:|---:|---|---:|---:|---|",
    ]
    for g, r in result["groups"].items():
        rows = r["takes"]
        speeds = [x["speed"] for x in rows]
        classifier = spearman(speeds, [float(x["role"] != r["low"]) for x in rows])
        within = []
        for st in sorted({x["style"] for x in rows}):
            sub = [x for x in rows if x["style"] == st]
            rho_st = spearman([x["speed"] for x in sub], [x["interp"] for x in sub])
            within.append(f"{st} {rho_st:+.2f}")
        lines.append(f"| {g} | {r['low']} | {len(rows)} | {r['rho']:.3f} | "
                     f"{'yes' if r['rho'] >= BAR else 'NO'} | {r['rho_full']:.3f} | "
                     f"{classifier:.3f} | {', '.join(within)} |")
    lines += ["", "How to read it: an estimated interp near 0 or 1 means the take was explained "
              "by one of the two models as it is; the models are trained on these takes, and in "
              "every group the two styles differ in pose as well as in speed. Where the interps "
              "only separate the styles, rho is the pure style classifier's, which the two "
              "styles' overlapping speeds bound (below the bar in groupB and groupC); rho above "
              "that needs the interps to follow speed within a style too (last column). The "
              "estimate maximises the full likelihood of the interpolated model "
              "(objective='hsmm', variances='interpolated'): estimate_interp's defaults hold the "
              "variances at interp 0.5, which is right for walks synthesized at the MLPG mean "
              "but makes a style classifier of it on recorded takes (the docstring of "
              "notebooks/speed_ordering.py gives rho for all four settings).",
              "", "Per take (sorted by recorded speed within a group):", "",
              "| group | file | style (role) | speed, window (m/s) | speed, whole take (m/s) | "
              "estimated interp |",
              "|---|---|---|---:|---:|---:|"]
    for g, r in result["groups"].items():
        for row in sorted(r["takes"], key=lambda x: x["speed"]):
            lines.append(f"| {g} | {row['file']} | {row['style']} ({row['role']}) | "
                         f"{row['speed']:.3f} | {row['full_speed']:.3f} | {row['interp']:+.3f} |")
    if s["failures"]:
        lines += ["", "Not used: " + ", ".join(Path(f).name for f in s["failures"])]
    md = out_dir / f"{name}.md"
    md.write_text("\n".join(lines) + "\n")
    with open(out_dir / f"{name}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["group", "file", "style", "role", "speed_window", "speed_whole_take",
                    "estimated_interp"])
        for g, r in result["groups"].items():
            for row in r["takes"]:
                w.writerow([g, row["file"], row["style"], row["role"], f"{row['speed']:.4f}",
                            f"{row['full_speed']:.4f}", f"{row['interp']:.4f}"])
    return md


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--takes", type=int, default=10, help="takes per style (10: all)")
    parser.add_argument("--em-iterations", type=int, default=5, help="EM iterations (5)")
    parser.add_argument("--out", type=Path, default=HERE / "results", help="output folder")
    parser.add_argument("--objective", default="hsmm",
                        help="estimate_interp's objective (hsmm; see the module docstring)")
    parser.add_argument("--variances", default="interpolated",
                        help="estimate_interp's variances (interpolated)")
    parser.add_argument("--name", default="speed_ordering", help="results file name (no suffix)")
    parser.add_argument("--work", type=Path, default=None,
                        help="keep the database and trained models here (reused when present)")
    args = parser.parse_args(argv)
    shared = Path(os.environ.get("JAXGAIT_SHARED_DATA", REPO.parent / "shared" / "data"))
    dataset2 = shared / "bandai-namco-motiondataset" / "dataset-2"
    if not dataset2.is_dir():
        print(f"Bandai-Namco dataset-2 not found at {dataset2}")
        return 1
    if args.work is not None:
        args.work.mkdir(parents=True, exist_ok=True)
        result = measure(dataset2, args.work, takes=args.takes, em_iterations=args.em_iterations,
                         objective=args.objective, variances=args.variances)
    else:
        with tempfile.TemporaryDirectory(prefix="jaxgait-speed-ordering-") as tmp:
            result = measure(dataset2, Path(tmp), takes=args.takes,
                             em_iterations=args.em_iterations, objective=args.objective,
                             variances=args.variances)
    command = "python notebooks/speed_ordering.py " + " ".join(argv or sys.argv[1:])
    path = write_results(result, args.out, command=command.strip(), name=args.name)
    for g, r in result["groups"].items():
        print(f"{g}: Spearman {r['rho']:.3f} ({len(r['takes'])} takes)")
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
