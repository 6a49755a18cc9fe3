"""The paper's experiments (Tilmanne & Dutoit, Sections 6-7), measured instead of asked.

The paper's evaluation is a user study: naturalness of synthesized walks against the originals
(7.1), where people place an interpolated walk between its two anchors (7.2), and naturalness
across interp values (7.3). This script regenerates the same design (4 subjects, interp in
{-1, -0.5, 0, 0.5, 1, 1.5, 2} between each subject's two speed models) and reports objective
stand-ins for what the evaluators judged:

- **speed** (m/s, steady part) and **mean step duration** (s) of the synthesized walk;
- **recovered interp**: ``estimate_interp`` (maximum HSMM likelihood over interp in
  [-1.5, 2.5], the range of the paper's slider) of the synthesized walk, the models' answer to
  the 7.2 question;
- **stance-foot slip** (cm, largest per-step horizontal travel of the stance foot; an
  independent numpy forward kinematics) and **joint-limit violations** (% of frames with a joint
  outside the subject's recorded range widened by 10 %): the "physically impossible motions"
  that 7.3 blames for the loss of naturalness;
- **distance to the recorded takes** (deg): RMS difference between the mean cyclic left step of
  the synthesized walk and that of the subject's recorded takes of each anchor style (all steps
  resampled to 32 frames): 7.1's "original vs synthesized";
- **stance foot lowest** (% frames): step ``i`` of a walk (frames ``[b_i, b_{i+1})``) is named
  after its swinging foot, so synthesis treats the other foot as the stance foot; a frame is
  wrong when that foot's lowest point (min world height over its ankle and toe joints,
  :func:`jaxgait.find_feet`) is more than 1 cm above the other foot's. Measured on the recorded
  takes too (with their detected steps), as the reference;
- **speed against the recordings**: per subject, the median recorded speed of each anchor style
  and the ratio synthesized / recorded at interp 0 and 1.

It also measures the paper's Section 6 observation that individuality shows more in slow walks:
the across-subject spread of the adapted models' static means per style.

Runs on the embedded synthetic database and, when ``../shared/data`` holds the Bandai-Namco walks,
on dataset-2 and dataset-1 too. There each style was recorded by one session group (the Hips
``OFFSET`` of the BVH header, see SOURCE.md): the session groups are the "subjects". Dataset-2's
three groups have their styles mapped to slow / normal / fast by hand (:data:`BANDAI_GROUPS`);
dataset-1 documents no groups, so its files are grouped by their header's Hips OFFSET and each
group's styles are ranked by recorded median speed (:func:`speed_styles`). Only public names of
``jaxgait`` are used, as a user would.

Usage::

    python notebooks/paper_experiments.py --small          # a few minutes on 2 CPU cores
    python notebooks/paper_experiments.py                  # 4 of 10 subjects, 3 takes, more EM

Writes ``notebooks/results/paper_experiments.md`` (tables) and PNG plots next to it.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
if str(REPO) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO))

INTERPS = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
COLUMNS = ("subject", "pair", "interp", "speed", "step_duration", "recovered_interp", "slip_cm",
           "limit_violations_pct", "dist_a_deg", "dist_b_deg", "stance_ok_pct")
STANCE_TOLERANCE = 0.01  # m: a stance foot up to 1 cm above the swinging one still counts as lowest
RESAMPLE = 32
BOUNDS = (-1.5, 2.5)  # the range of the paper's slider in Sec. 7.2

# Bandai-Namco dataset-2: the three session groups (Hips OFFSET in the BVH header, SOURCE.md)
# and their styles ordered by recorded speed, mapped to slow / normal / fast.
BANDAI_GROUPS = {
    "groupA": {"elderly": "slow", "exhausted": "normal", "active": "fast"},
    "groupB": {"feminine": "normal", "youthful": "fast"},
    "groupC": {"normal": "normal", "masculine": "fast"},
}


@dataclass
class Experiment:
    """What one dataset's run produced."""

    name: str
    rows: list[dict]
    anchors: list[dict]
    individuality: list[dict]
    settings: dict
    seconds: float
    curves: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


# ------------------------------------------------------------------------------------ metrics
def mean_left_step(rotations: np.ndarray, boundaries, labels) -> np.ndarray | None:
    """Mean of the cyclic ``left`` steps of a walk, each resampled to RESAMPLE frames."""
    rot = np.asarray(rotations, np.float64)
    u = np.linspace(0.0, 1.0, RESAMPLE)
    curves = []
    for i, name in enumerate(labels):
        if name != "left":
            continue
        a, b = int(boundaries[i]), int(boundaries[i + 1])
        if b - a < 4:
            continue
        seg = rot[a:b].reshape(b - a, -1)
        src = np.linspace(0.0, 1.0, b - a)
        curves.append(np.stack([np.interp(u, src, seg[:, k]) for k in range(seg.shape[1])], 1))
    return np.mean(curves, axis=0) if curves else None


def rms_deg(x: np.ndarray | None, y: np.ndarray | None) -> float:
    if x is None or y is None:
        return float("nan")
    return float(np.degrees(np.sqrt(np.mean((x - y) ** 2))))


def stance_ok_fraction(positions: np.ndarray, boundaries, labels, feet,
                       tolerance: float = STANCE_TOLERANCE) -> float:
    """Fraction of frames whose stance foot is the lowest foot (within ``tolerance`` metres).

    Step ``i`` covers frames ``[boundaries[i], boundaries[i+1])`` and is named after its swinging
    foot (``left``, ``start_left``, ``stop_left``, ...), so the stance foot is the other one. A
    foot's height is the minimum world height (Y) over its joints; a frame is wrong only when the
    stance foot is more than ``tolerance`` above the swinging foot.

    **Arguments:** `positions`: `(frames, joints, 3)` world positions; `feet`: ``(left, right)``
    joint index tuples; `labels`: one step name per step.
    """
    pos = np.asarray(positions, np.float64)
    height = np.stack([pos[:, list(side), 1].min(axis=1) for side in feet], axis=1)  # (frames, 2)
    ok = total = 0
    for i, name in enumerate(labels):
        a, b = int(boundaries[i]), min(int(boundaries[i + 1]), pos.shape[0])
        if b <= a:
            continue
        stance = 1 if str(name).endswith("left") else 0  # the foot that does not swing
        ok += int(np.sum(height[a:b, stance] <= height[a:b, 1 - stance] + tolerance))
        total += b - a
    return ok / total if total else float("nan")


def in_model_frames(motion, skeleton) -> np.ndarray:
    """A recorded motion's rotations in a model's joints and joint frames, `(frames, joints, 3)`.

    A model's features are rotations relative to its reference pose (``skeleton.source_frames``
    ``C``): ``R'_j = C_p^T R_j C_j`` with ``C_p = I`` above the root, on the principal branch
    (angles far from pi). Recorded takes must be compared with synthesized walks there, not in
    the source rig's frames, whose exponential maps jump between branches near 180 degrees.
    (jaxgait converts takes this way inside training; it has no public function for it.)
    """
    import jaxgait

    take = motion.select_joints(skeleton.names)
    r = np.asarray(jaxgait.expmap_to_matrix(np.asarray(take.rotations, np.float64)), np.float64)
    c = np.asarray(skeleton.source_frames, np.float64)
    cp = np.stack([np.eye(3) if p < 0 else c[p] for p in skeleton.parents])
    aligned = np.einsum("jba,tjbc,jcd->tjad", cp, r, c)
    return np.asarray(jaxgait.matrix_to_expmap(aligned), np.float64)


def feet_indices(skeleton) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """``jaxgait.find_feet`` as joint indices: ``((ankle, toe), (ankle, toe))``."""
    import jaxgait

    names = list(skeleton.names)
    return tuple(tuple(names.index(j) for j in side) for side in jaxgait.find_feet(skeleton))


def walk_frames(models, labels) -> int:
    """The static frame count that holds every walk of ``models`` (rounded up to 32 frames)."""
    import jaxgait

    n = max(int(np.sum(np.asarray(jaxgait.integer_durations(jaxgait.state_durations(m, labels)))))
            for m in models)
    return int(np.ceil(n / 32) * 32)


def max_duration_over(models, labels) -> int:
    """Longest state duration (mean + 4 sd, rounded up to 8 frames) over models' chains."""
    longest = 0.0
    for m in models:
        chain = m.chain(labels)
        d = np.asarray(chain.duration_mean) + 4 * np.sqrt(np.asarray(chain.duration_variance))
        longest = max(longest, float(d.max()))
    return int(max(8, np.ceil(longest / 8) * 8))


# ------------------------------------------------------------------------------------ core
def run_experiments(
    db_path,
    pairs: list[tuple[str, str, str]],
    *,
    name: str = "synthetic",
    interps=INTERPS,
    n_steps: int = 6,
    em_iterations: int = 4,
    grid_points: int = 9,
    individuality_styles=("slow", "normal", "fast"),
    progress: bool = True,
    contacts=False,
) -> Experiment:
    """Train, adapt, synthesize every (subject, interp) and measure it.

    **Arguments:** `db_path`: a gait database; `pairs`: ``(subject, style_a, style_b)`` with
    interp 0 = style_a, 1 = style_b; `contacts`: ``synthesize``'s contact correction (False,
    True or ``"auto"``); the rest are sizes.

    **Returns:** an :class:`Experiment` whose ``rows`` have the keys :data:`COLUMNS`.
    """
    import jax.numpy as jnp

    import jaxgait

    t_start = time.perf_counter()

    def say(msg):
        if progress:
            print(f"[{name} {time.perf_counter() - t_start:6.0f} s] {msg}", flush=True)

    say("training the average model and adapting every subject x style")
    # group_chunk=1: vmapped chunks of groups crash XLA on CPU at the time of writing
    average, bank, keys = jaxgait.train_gait_models(db_path, em_iterations=em_iterations,
                                                    sat_iterations=0, group_chunk=1,
                                                    progress=False)
    model_of = {k: bank[i] for i, k in enumerate(keys)}
    fps = float(average.fps)

    # the walk from the step models that saw training data (Bandai-Namco: no start / stop steps,
    # so the walk is cyclic); the same for every model of the bank
    labels = jnp.asarray(jaxgait.walk_labels(n_steps, "left", average.step_names,
                                             average.trained_steps))
    grid = [jaxgait.interpolate(model_of[(s, a)], model_of[(s, b)], t)
            for s, a, b in pairs for t in interps]
    # one static frame count for every walk of the grid: one compilation of the synthesis
    pad_to = walk_frames(grid, labels)
    # the HSMM must allow the state durations of the walks it explains (the slowest walk's
    # exceed the anchors'); one value for all subjects: one compilation of the likelihood
    max_dur = max_duration_over(grid, np.asarray(labels))
    feet = feet_indices(average.skeleton)

    rows, anchors, curves = [], [], {}
    with jaxgait.GaitDatabase.open(db_path) as db:
        for subject, style_a, style_b in pairs:
            a, b = model_of[(subject, style_a)], model_of[(subject, style_b)]
            takes = [db.load(k) for k in db.takes(subject=subject)]
            aligned = [in_model_frames(t.motion, average.skeleton) for t in takes]
            limits = jaxgait.learn_joint_limits(aligned, margin=0.1)
            recorded = {}
            for st in (style_a, style_b):
                ts = [t for t in takes if t.key.style == st]
                steps = [mean_left_step(r, t.steps.boundaries, t.steps.labels)
                         for t, r in zip(takes, aligned, strict=True) if t.key.style == st]
                steps = [s for s in steps if s is not None]
                recorded[st] = np.mean(steps, axis=0) if steps else None
                sp = [jaxgait.walking_speed(t.motion, t.steps) for t in ts]
                durs = [np.diff(t.steps.boundaries)[1:-1].mean() / fps for t in ts]
                ok = [stance_ok_fraction(t.motion.positions(), t.steps.boundaries, t.steps.labels,
                                         feet_indices(t.motion.skeleton)) for t in ts]
                anchors.append({"subject": subject, "style": st, "takes": len(ts),
                                "speed": float(np.mean(sp)), "median_speed": float(np.median(sp)),
                                "step_duration": float(np.mean(durs)),
                                "stance_ok_pct": 100.0 * float(np.mean(ok))})
            speeds = []
            for t in interps:
                walk = jaxgait.synthesize(jaxgait.interpolate(a, b, t), n_steps=n_steps,
                                           pad_to=pad_to, contacts=contacts)
                step = mean_left_step(walk.motion.rotations, walk.boundaries, walk.labels)
                t_hat = jaxgait.estimate_interp(a, b, walk.motion, labels=walk.labels,
                                                bounds=BOUNDS, grid_points=grid_points,
                                                max_duration=max_dur)
                n_out = int(jaxgait.count_limit_violations(walk.motion.rotations, limits))
                rows.append({
                    "subject": subject, "pair": f"{style_a}->{style_b}", "interp": float(t),
                    "speed": float(walk.speed),
                    "step_duration": float(np.diff(walk.boundaries)[1:-1].mean() / fps),
                    "recovered_interp": float(t_hat),
                    "slip_cm": float(100 * np.max(walk.slip)),
                    "limit_violations_pct": 100.0 * n_out / walk.motion.rotations.shape[0],
                    "dist_a_deg": rms_deg(step, recorded[style_a]),
                    "dist_b_deg": rms_deg(step, recorded[style_b]),
                    "stance_ok_pct": 100.0 * stance_ok_fraction(
                        walk.motion.positions(), walk.boundaries, walk.labels, feet),
                })
                speeds.append(walk.speed)
                say(f"{subject} interp {t:+.1f}: {walk.speed:.2f} m/s, est. {t_hat:+.2f}, "
                    f"stance lowest {rows[-1]['stance_ok_pct']:.0f} %")
            curves[subject] = speeds
        individuality = measure_individuality(db, model_of, average, individuality_styles)
    return Experiment(name, rows, anchors, individuality,
                      {"pairs": pairs, "n_steps": n_steps, "em_iterations": em_iterations,
                       "grid_points": grid_points, "max_duration": max_dur,
                       "n_models": len(keys), "walk": [average.step_names[i] for i in labels],
                       "contacts": contacts},
                      time.perf_counter() - t_start, curves)


def measure_individuality(db, model_of, average, styles) -> list[dict]:
    """Across-subject spread per style: adapted static means, durations, recorded mean pose."""
    names = average.step_names
    cyc = [names.index("left"), names.index("right")]
    n_static = average.mean.shape[-1] // 3
    out = []
    for st in styles:
        subjects = sorted(k[0] for k in model_of if k[1] == st)
        if len(subjects) < 2:
            continue
        means = np.stack([np.asarray(model_of[(s, st)].mean)[cyc, :, :n_static]
                          for s in subjects])
        durs = np.stack([np.asarray(model_of[(s, st)].duration_mean)[cyc] for s in subjects])
        poses = []
        for s in subjects:
            per_take = []
            for k in db.takes(subject=s, style=st):
                take = db.load(k)
                bnd = take.steps.boundaries
                per_take.append(np.asarray(take.motion.rotations)[bnd[1]:bnd[-2]].mean(axis=0))
            poses.append(np.mean(per_take, axis=0))
        out.append({
            "style": st, "subjects": len(subjects),
            "model_mean_spread_deg": float(np.degrees(means.std(axis=0).mean())),
            "duration_spread_rel": float((durs.std(axis=0) / durs.mean(axis=0)).mean()),
            "recorded_pose_spread_deg": float(np.degrees(np.std(poses, axis=0).mean())),
        })
    return out


# ------------------------------------------------------------------------------------ tables
def _fmt(v, spec):
    return "n/a" if not np.isfinite(v) else format(v, spec)


def summary_table(rows: list[dict]) -> str:
    """Mean over subjects per interp (the table for the README)."""
    lines = ["| interp | speed (m/s) | step (s) | recovered interp | slip (cm) | "
             "limit viol. (% frames) | dist. to rec. a (deg) | dist. to rec. b (deg) | "
             "stance foot lowest (% frames) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for t in sorted({r["interp"] for r in rows}):
        rs = [r for r in rows if r["interp"] == t]

        def m(k):
            return float(np.nanmean([r[k] for r in rs]))

        def sd(k):
            return float(np.nanstd([r[k] for r in rs]))

        lines.append(
            f"| {t:+.1f} | {m('speed'):.2f} ± {sd('speed'):.2f} | {m('step_duration'):.2f} | "
            f"{m('recovered_interp'):+.2f} ± {sd('recovered_interp'):.2f} | "
            f"{m('slip_cm'):.2f} | {m('limit_violations_pct'):.0f} | "
            f"{_fmt(m('dist_a_deg'), '.1f')} | {_fmt(m('dist_b_deg'), '.1f')} | "
            f"{m('stance_ok_pct'):.1f} |"
        )
    return "\n".join(lines)


def full_table(rows: list[dict]) -> str:
    lines = ["| subject | pair (0->1) | interp | speed (m/s) | step (s) | recovered | slip (cm) |"
             " limit viol. (%) | dist. a (deg) | dist. b (deg) | stance lowest (%) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['subject']} | {r['pair']} | {r['interp']:+.1f} | {r['speed']:.3f} | "
            f"{r['step_duration']:.3f} | {r['recovered_interp']:+.2f} | {r['slip_cm']:.2f} | "
            f"{r['limit_violations_pct']:.0f} | {_fmt(r['dist_a_deg'], '.1f')} | "
            f"{_fmt(r['dist_b_deg'], '.1f')} | {r['stance_ok_pct']:.1f} |"
        )
    return "\n".join(lines)


def anchors_table(anchors: list[dict]) -> str:
    lines = ["| subject | style | takes | recorded speed, mean (m/s) | median (m/s) | "
             "recorded step (s) | stance foot lowest (% frames) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for a in anchors:
        lines.append(f"| {a['subject']} | {a['style']} | {a['takes']} | {a['speed']:.3f} | "
                     f"{a['median_speed']:.3f} | {a['step_duration']:.3f} | "
                     f"{a['stance_ok_pct']:.1f} |")
    return "\n".join(lines)


def speed_rows(ex: Experiment) -> list[dict]:
    """Per subject: recorded median speeds of the anchors against the synthesized walks."""
    out = []
    for subject, style_a, style_b in ex.settings["pairs"]:
        rec = {a["style"]: a["median_speed"] for a in ex.anchors if a["subject"] == subject}
        syn = {r["interp"]: r["speed"] for r in ex.rows if r["subject"] == subject}
        ts = sorted(syn)
        out.append({
            "subject": subject, "pair": f"{style_a}->{style_b}",
            "recorded_a": rec[style_a], "recorded_b": rec[style_b],
            "synth_0": syn.get(0.0, float("nan")), "synth_1": syn.get(1.0, float("nan")),
            "ratio_0": syn.get(0.0, float("nan")) / rec[style_a],
            "ratio_1": syn.get(1.0, float("nan")) / rec[style_b],
            "monotone": bool(np.all(np.diff([syn[t] for t in ts]) > 0)),
        })
    return out


def speed_table(ex: Experiment) -> str:
    lines = ["| subject | pair (0->1) | recorded median a (m/s) | recorded median b (m/s) | "
             "synth. at 0 (m/s) | synth. at 1 (m/s) | ratio synth./rec. at 0 | "
             "ratio synth./rec. at 1 | speed increasing over all interps |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in speed_rows(ex):
        lines.append(
            f"| {r['subject']} | {r['pair']} | {r['recorded_a']:.3f} | {r['recorded_b']:.3f} | "
            f"{_fmt(r['synth_0'], '.3f')} | {_fmt(r['synth_1'], '.3f')} | "
            f"{_fmt(r['ratio_0'], '.3f')} | {_fmt(r['ratio_1'], '.3f')} | "
            f"{'yes' if r['monotone'] else 'no'} |")
    return "\n".join(lines)


def individuality_table(ind: list[dict]) -> str:
    lines = ["| style | subjects | spread of adapted means (deg) | spread of state durations "
             "(rel.) | spread of recorded mean pose (deg) |", "|---|---:|---:|---:|---:|"]
    for r in ind:
        lines.append(f"| {r['style']} | {r['subjects']} | {r['model_mean_spread_deg']:.3f} | "
                     f"{r['duration_spread_rel']:.3f} | {r['recorded_pose_spread_deg']:.3f} |")
    return "\n".join(lines)


def write_results(experiments: list[Experiment], out_dir: Path, *, command: str) -> Path:
    """Write the markdown report and the plots; returns the markdown path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = [
        "# The paper's experiments, objectively",
        "",
        f"Generated by `{command}` ({time.strftime('%Y-%m-%d')}, {platform.machine()}, "
        f"{os.cpu_count()} CPU cores visible). Columns: see the docstring of "
        "`notebooks/paper_experiments.py`. `± x`: standard deviation over subjects. Interp 0 and "
        "1 are each subject's two recorded speed models (a -> b); the others are interpolated "
        "or extrapolated with the paper's eq. 1.",
    ]
    for ex in experiments:
        s = ex.settings
        parts += [
            "", f"## {ex.name}", "",
            f"{len(s['pairs'])} subjects, {s['n_models']} adapted models, {s['em_iterations']} "
            f"EM iterations, {s['n_steps']}-step walks ({', '.join(s['walk'])})"
            + (f", synthesize(contacts={s['contacts']!r})" if s.get("contacts") else "")
            + f"; {ex.seconds:.0f} s.", "",
        ]
        parts += [f"- {n}" for n in ex.notes] + ([""] if ex.notes else [])
        parts += [
            "### Mean over subjects", "", summary_table(ex.rows), "",
            "### Speed against the recordings", "", speed_table(ex), "",
            "### Recorded anchors", "", anchors_table(ex.anchors), "",
        ]
        if ex.individuality:
            parts += ["### Individuality per style (across-subject spread)", "",
                      individuality_table(ex.individuality), ""]
        parts += ["### Per subject", "", full_table(ex.rows), ""]
        pics = plot_experiment(ex, out_dir)
        parts += [f"![{p.stem}]({p.name})" for p in pics] + [""]
    path = out_dir / "paper_experiments.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(parts))
    os.replace(tmp, path)
    return path


def plot_experiment(ex: Experiment, out_dir: Path) -> list[Path]:
    try:
        from matplotlib.figure import Figure

        from jaxgait import render
    except ImportError:
        return []
    pics = []
    subjects = list(ex.curves)
    interps = sorted({r["interp"] for r in ex.rows})
    speeds = [[r["speed"] for r in ex.rows if r["subject"] == s] for s in subjects]
    p = out_dir / f"{ex.name}_speed_vs_interp.png"
    render.save_speed_vs_interp(p, interps, speeds, labels=subjects,
                                title=f"{ex.name}: speed against interp")
    pics.append(p)
    fig = Figure(figsize=(9, 3.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for s in subjects:
        rs = [r for r in ex.rows if r["subject"] == s]
        ax1.plot([r["interp"] for r in rs], [r["recovered_interp"] for r in rs], "o-", ms=3,
                 label=s)
        ax2.plot([r["interp"] for r in rs], [r["dist_a_deg"] for r in rs], "o-", ms=3,
                 color="C2", alpha=0.7)
        ax2.plot([r["interp"] for r in rs], [r["dist_b_deg"] for r in rs], "s--", ms=3,
                 color="C3", alpha=0.7)
    ax1.plot([min(interps), max(interps)], [min(interps), max(interps)], color="0.6", lw=1)
    ax1.set_xlabel("interp used")
    ax1.set_ylabel("interp recovered (estimate_interp)")
    ax1.legend(frameon=False, fontsize="small")
    ax2.set_xlabel("interp")
    ax2.set_ylabel("RMS to recorded left step (deg)")
    ax2.plot([], [], "o-", color="C2", label="to recorded a (interp 0)")
    ax2.plot([], [], "s--", color="C3", label="to recorded b (interp 1)")
    ax2.legend(frameon=False, fontsize="small")
    fig.suptitle(ex.name)
    p = out_dir / f"{ex.name}_recovered_and_distance.png"
    render.save_figure(p, fig, dpi=110)
    pics.append(p)
    return pics


# ------------------------------------------------------------------------------------ data
def synthetic_experiment(work: Path, *, n_subjects: int, takes: int, **kwargs) -> Experiment:
    import jax

    import jaxgait

    db = jaxgait.synthetic_database(work / "synthetic.h5", n_subjects=n_subjects,
                                    takes_per_style=takes, key=jax.random.key(0), overwrite=True,
                                    progress=False)
    subjects = [f"s{i + 1:02d}" for i in range(min(4, n_subjects))]
    return run_experiments(db, [(s, "slow", "fast") for s in subjects], name="synthetic",
                           **kwargs)


def bandai_experiment(work: Path, bandai: Path, *, takes: int, **kwargs) -> Experiment:
    """Dataset-2: the three session groups of :data:`BANDAI_GROUPS`, each its lowest -> fast."""
    import jaxgait

    entries = []
    for group, styles in BANDAI_GROUPS.items():
        for style, as_style in styles.items():
            files = sorted((bandai / "dataset-2").glob(f"dataset-2_walk_{style}_*.bvh"))
            entries += [(f, group, as_style) for f in files[:takes]]
    report = jaxgait.build_database(work / "bandai.h5", entries, overwrite=True, progress=False)
    pairs = []
    for group, styles in BANDAI_GROUPS.items():
        have = set(styles.values())
        lo = "slow" if "slow" in have else "normal"
        pairs.append((group, lo, "fast"))
    ex = run_experiments(report.path, pairs, name="bandai-dataset-2", individuality_styles=(),
                         **kwargs)
    ex.settings["failures"] = len(report.failures)
    ex.notes += ["Styles per group (style -> role): " + "; ".join(
        f"{g}: " + ", ".join(f"{st} -> {r}" for st, r in m.items())
        for g, m in BANDAI_GROUPS.items())]
    ex.notes += [f"`{Path(f).name}` not used: {why}" for f, why in report.failures]
    return ex


def hips_offset(bvh: Path) -> str:
    """The Hips joint's ``OFFSET`` line of a BVH header (SOURCE.md's "session group")."""
    lines = iter(bvh.read_text(errors="replace").split("MOTION", 1)[0].splitlines())
    for line in lines:
        words = line.split()
        if len(words) >= 2 and words[0] in ("ROOT", "JOINT") and words[1] == "Hips":
            for nxt in lines:
                if nxt.split()[:1] == ["OFFSET"]:
                    return ",".join(f"{float(v):.1f}" for v in nxt.split()[1:4])
    raise ValueError(f"{bvh}: no Hips joint with an OFFSET in the header")


def speed_styles(median_speed: dict[str, float]) -> dict[str, str]:
    """Map a group's styles to slow / normal / fast by recorded median speed.

    The slowest style is ``slow``, the fastest ``fast``, the style named ``normal`` is ``normal``
    if the group has it, else the style of median speed (with 3 or more styles). Returns
    ``{style: role}``; empty for fewer than 2 styles.
    """
    order = sorted(median_speed, key=lambda st: (median_speed[st], st))
    if len(order) < 2:
        return {}
    roles = {order[0]: "slow", order[-1]: "fast"}
    middle = order[1:-1]
    if "normal" in middle:
        roles["normal"] = "normal"
    elif middle:
        roles[middle[(len(middle) - 1) // 2]] = "normal"
    return roles


def dataset1_experiment(work: Path, bandai: Path, *, takes: int, **kwargs) -> Experiment | None:
    """Dataset-1: files grouped by their Hips OFFSET, each group's styles ranked by speed."""
    import jaxgait

    files = sorted((bandai / "dataset-1").glob("dataset-1_walk_*.bvh"))
    offsets = {f: hips_offset(f) for f in files}
    group_of = {o: f"group{chr(ord('A') + i)}" for i, o in enumerate(dict.fromkeys(
        offsets[f] for f in files))}
    style_of = {f: f.stem.removeprefix("dataset-1_walk_").rsplit("_", 1)[0] for f in files}
    entries = [(f, group_of[offsets[f]], style_of[f]) for f in files]
    # read everything once to measure the recorded speeds (and to find the unusable files)
    report = jaxgait.build_database(work / "dataset-1-all.h5", entries, overwrite=True,
                                    progress=False)
    notes = [f"`{Path(f).name}` not used: {why}" for f, why in report.failures]
    failed = {Path(p) for p, _ in report.failures}
    stored = [f for f in files if f not in failed]  # build_database keeps the entries' order
    speeds: dict[str, dict[str, list[float]]] = {}
    with jaxgait.GaitDatabase.open(report.path) as db:
        for f, key in zip(stored, report.stored, strict=True):
            take = db.load(key)
            try:
                v = jaxgait.walking_speed(take.motion, take.steps)
            except jaxgait.ShapeError as e:  # too short for a steady part: report, don't crash
                notes.append(f"`{f.name}` ({take.motion.n_frames} frames, "
                             f"{len(take.steps.labels)} detected steps) not used: {e}")
                failed.add(f)
                continue
            speeds.setdefault(key.subject, {}).setdefault(key.style, []).append(v)
    roles: dict[str, dict[str, str]] = {}
    for offset, group in group_of.items():
        med = {st: float(np.median(v)) for st, v in speeds.get(group, {}).items()}
        n_files = sum(offsets[f] == offset for f in files)
        roles[group] = speed_styles(med)
        ranked = ", ".join(f"{st} {med[st]:.2f}" for st in sorted(med, key=med.get))
        if roles[group]:
            notes.append(f"{group} (Hips OFFSET {offset}, {n_files} files; recorded median "
                         f"m/s: {ranked}): " + ", ".join(f"{st} -> {r}" for st, r in
                                                         roles[group].items()))
        else:
            notes.append(f"{group} (Hips OFFSET {offset}, {n_files} files, usable styles: "
                         f"{ranked or 'none'}) skipped: fewer than 2 speed styles")
    roles = {g: r for g, r in roles.items() if r}
    if not roles:
        print("dataset-1: no group with 2 speed styles")
        return None
    chosen, count = [], {}
    for f, g, st in entries:
        role = roles.get(g, {}).get(st)
        if role is None or f in failed:
            continue
        count[(g, role)] = count.get((g, role), 0) + 1
        if count[(g, role)] <= takes:
            chosen.append((f, g, role))
    db_path = jaxgait.build_database(work / "dataset-1.h5", chosen, overwrite=True,
                                     progress=False).path
    pairs = [(g, "slow", "fast") for g in roles]
    ex = run_experiments(db_path, pairs, name="bandai-dataset-1", individuality_styles=(),
                         **kwargs)
    ex.notes = notes + ex.notes
    return ex


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--small", action="store_true",
                        help="quick run: 4 subjects x 2 takes, 3 EM iterations, 4-step walks")
    parser.add_argument("--subjects", type=int, help="synthetic subjects (default 10; small 4)")
    parser.add_argument("--takes", type=int, help="takes per subject x style (default 3; small 2)")
    parser.add_argument("--em-iterations", type=int, help="EM iterations (default 8; small 3)")
    parser.add_argument("--steps", type=int, help="steps per synthesized walk (default 8; small 4)")
    parser.add_argument("--no-bandai", action="store_true", help="synthetic database only")
    parser.add_argument("--no-synthetic", action="store_true",
                        help="the Bandai-Namco experiments only")
    parser.add_argument("--contacts", choices=("off", "auto", "on"), default="off",
                        help="synthesize(contacts=...): keep the stance foot the lowest foot "
                        "(default off)")
    parser.add_argument("--out", type=Path, default=HERE / "results", help="output folder")
    args = parser.parse_args(argv)
    n_subjects = args.subjects or (4 if args.small else 10)
    takes = args.takes or (2 if args.small else 3)
    em = args.em_iterations or (3 if args.small else 8)
    grid = 7 if args.small else 21
    n_steps = args.steps or (4 if args.small else 8)
    shared = Path(os.environ.get("JAXGAIT_SHARED_DATA", REPO.parent / "shared" / "data"))
    bandai = shared / "bandai-namco-motiondataset"
    if args.no_synthetic and (args.no_bandai or not bandai.is_dir()):
        parser.error("--no-synthetic leaves nothing to run without the Bandai-Namco walks "
                     f"(looked in {bandai})")
    contacts = {"off": False, "auto": "auto", "on": True}[args.contacts]
    sizes = {"n_steps": n_steps, "em_iterations": em, "grid_points": grid, "contacts": contacts}
    experiments = []
    with tempfile.TemporaryDirectory(prefix="jaxgait-paper-") as tmp:
        work = Path(tmp)
        if not args.no_synthetic:
            experiments.append(synthetic_experiment(work, n_subjects=n_subjects, takes=takes,
                                                    **sizes))
        if bandai.is_dir() and not args.no_bandai:
            experiments.append(bandai_experiment(work, bandai, takes=takes, **sizes))
            ex1 = dataset1_experiment(work, bandai, takes=takes, **sizes)
            if ex1 is not None:
                experiments.append(ex1)
        else:
            print("Bandai-Namco walks not found (or --no-bandai): synthetic database only")
    command = "python notebooks/paper_experiments.py " + " ".join(argv or sys.argv[1:])
    path = write_results(experiments, args.out, command=command.strip())
    for ex in experiments:
        print(f"\n## {ex.name}\n")
        print(summary_table(ex.rows))
        print()
        print(speed_table(ex))
    print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
