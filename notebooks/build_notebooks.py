"""Write the research notebooks (notebooks/0*.ipynb) from the cell sources below.

Run ``python notebooks/build_notebooks.py`` after editing a cell; the notebooks are committed
without outputs and executed by ``tests/test_notebooks.py``.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

PRIVATE = {  # name -> module, for what jaxgait/__init__.py does not export yet
    "train_gait_models": "_adaptation", "synthesize_batch": "_batch",
    "estimate_interp": "_control", "estimate_mix": "_control",
    "fit_interp_to_speed": "_control", "walking_speed": "_control", "take_features": "_em",
    "interpolate": "_interpolation", "mix": "_interpolation",
    "count_limit_violations": "_limits", "learn_joint_limits": "_limits",
    "synthesize_walk": "_synthesis", "walk_labels": "_synthesis", "batch_frames": "_batch",
}


def setup(*names: str, jnp: bool = False, time: bool = False, plt: bool = True) -> str:
    """The first code cell: imports (only what the notebook uses) and the data paths."""
    lines = ["import os", "import tempfile"] + (["import time"] if time else [])
    lines += ["from pathlib import Path", "", "import jax"]
    lines += (["import jax.numpy as jnp"] if jnp else [])
    lines += (["import matplotlib.pyplot as plt"] if plt else [])
    lines += ["import numpy as np", "", "import jaxgait as jg"]
    by_module: dict[str, list[str]] = {}
    for n in names:
        by_module.setdefault(PRIVATE[n], []).append(n)
    if by_module:
        lines += ["", "# Not exported from jaxgait yet: taken from their modules meanwhile."]
        for mod in sorted(by_module):
            lines.append(f"from jaxgait.{mod} import {', '.join(sorted(by_module[mod]))}")
    return "\n".join(lines) + "\n" + PATHS


PATHS = """

def find_repo() -> Path:
    here = Path.cwd().resolve()
    for p in (here, *here.parents):
        if (p / "pyproject.toml").is_file():
            return p
    return here


REPO = find_repo()
SHARED = Path(os.environ.get("JAXGAIT_SHARED_DATA", REPO.parent / "shared" / "data"))
BANDAI = SHARED / "bandai-namco-motiondataset" / "dataset-2"
# scratch folder for the small databases and models the notebook writes
WORK = Path(os.environ.get("JAXGAIT_NOTEBOOK_WORK") or tempfile.mkdtemp(prefix="jaxgait-nb-"))
WORK.mkdir(parents=True, exist_ok=True)
print("jaxgait", jg.__version__, "| jax", jax.__version__, "| devices:", jax.devices())
print("real Bandai-Namco walks:", "found" if BANDAI.is_dir() else "absent (synthetic only)")"""


def md(s: str):
    return new_markdown_cell(s.strip("\n"))


def code(s: str):
    return new_code_cell(s.strip("\n"))


def write(name: str, cells) -> None:
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    nbformat.validate(nb)
    nbformat.write(nb, HERE / name)
    print("wrote", HERE / name)


# ---------------------------------------------------------------------------------------- 01
NB01 = [
    md("""
# 01 · Data: BVH, features, steps, the database

jaxgait learns gait models from motion capture. This notebook follows one take through the
first stages of the pipeline:

1. **read a BVH file** into a `Motion` (skeleton + per-frame joint rotations as exponential maps
   + root positions), and turn it to walk along +Z from the origin;
2. **features**: the exponential maps with their first and second time derivatives (the
   paper's 54 -> 162 values per frame for 18 joints);
3. **step segmentation**: foot contacts from foot heights and speeds, cut at heel strikes into
   `start_*`, `left`/`right`, `stop_*` steps (the six step models of the paper);
4. the **gait database**: many takes, per subject x style, in one HDF5 file.

When the Bandai-Namco walks are available in `../shared/data` we read a real take; otherwise a
take from the embedded synthetic walker is written to BVH and read back, so the notebook always
runs.
"""),
    code(setup("take_features", "walking_speed")),
    md("""
## 1. A BVH take

The real takes are centimetres at 30 fps with 22 joints (an all-zero `joint_Root` that the reader
folds away). The synthetic walker has the paper's 18-joint skeleton.
"""),
    code('''
if BANDAI.is_dir():
    bvh_path = BANDAI / "dataset-2_walk_normal_001.bvh"
else:
    motion0, truth0 = jg.synthetic_take(0, "normal", key=jax.random.key(0))
    bvh_path = WORK / "synthetic_normal.bvh"
    jg.write_bvh(bvh_path, motion0)
motion = jg.normalize_heading(jg.read_bvh(bvh_path))
print(bvh_path.name)
print(motion)
print("joints:", ", ".join(motion.skeleton.names))
print(f"{motion.rotations.shape[0]} frames at {motion.fps:g} fps = {motion.duration:.1f} s")'''),
    md("""
Stick figures every few frames, seen from the walker's right (the paper's Fig. 3 layout): the
dashed line is the root trajectory, white dots mark feet in contact with the ground.
"""),
    code('''
from jaxgait import render

img = render.render_strip(motion.slice(0, min(motion.rotations.shape[0], 120)), every=4, height=260)
fig, ax = plt.subplots(figsize=(12, 2.8))
ax.imshow(img)
ax.set_axis_off()'''),
    md("""
## 2. Features

Every frame's static vector `x_t` holds the joints' exponential maps (3 per joint). HTS's
windows add a velocity `Δx_t = (x_{t+1} - x_{t-1}) / 2` and an acceleration
`Δ²x_t = x_{t+1} - 2 x_t + x_{t-1}`; the observation is `o_t = [x_t | Δx_t | Δ²x_t]`.
"""),
    code('''
obs = np.asarray(take_features(motion))
J = motion.skeleton.n_joints
print("observation matrix:", obs.shape, f"= frames x (3 windows x 3 x {J} joints)")
names = motion.skeleton.names
knee = next(n for n in names if n in ("LeftLeg", "LowerLeg_L"))
k = names.index(knee)
fig, axes = plt.subplots(3, 1, figsize=(10, 5), sharex=True)
for w, (ax, title) in enumerate(zip(axes, ["static x", "delta", "delta-delta"])):
    for c, colour in zip(range(3), ["C0", "C1", "C2"]):
        ax.plot(obs[:, w * 3 * J + 3 * k + c], color=colour, lw=1, label=f"component {c}")
    ax.set_ylabel(title)
axes[0].set_title(f"{knee}: exponential map and its derivatives")
axes[0].legend(ncol=3, fontsize="small", frameon=False)
axes[-1].set_xlabel("frame");'''),
    md("""
## 3. Step segmentation

A foot is in contact when one of its points is low (within 5 cm of its standing height) and
slow (< 0.3 m/s). Heel strikes are the first frames of contact runs; every step ends at the heel
strike of the foot that swings during it and is named after that foot.
"""),
    code('''
steps = jg.detect_steps(motion)
print(steps)
left, right = jg.find_feet(motion.skeleton)
pos = motion.positions()
height = {side: pos[:, [names.index(n) for n in feet], 1].min(axis=1)
          for side, feet in (("left", left), ("right", right))}
fig, ax = plt.subplots(figsize=(12, 3.2))
for i, (side, colour) in enumerate((("left", "C0"), ("right", "C3"))):
    ax.plot(height[side], color=colour, label=f"{side} foot (lowest joint)")
    on = steps.contacts[:, i]
    ax.fill_between(np.arange(len(on)), 0, 0.02 + 0.02 * i, where=on, color=colour, alpha=0.3,
                    step="mid", label=f"{side} contact")
top = max(h.max() for h in height.values())
for b in steps.boundaries:
    ax.axvline(b, color="0.4", lw=0.8, ls="--")
for a, b, lab in zip(steps.boundaries[:-1], steps.boundaries[1:], steps.labels):
    ax.text((a + b) / 2, top * 1.02, lab.replace("_", " "), ha="center", fontsize=7, rotation=90,
            va="bottom")
ax.set_ylim(0, top * 1.6)
ax.set_xlabel("frame")
ax.set_ylabel("height (m)")
ax.legend(loc="upper right", fontsize="small", ncol=2, frameon=False)
ax.set_title("foot heights, contacts and step boundaries");'''),
    md("""
On a synthetic take we know the true segmentation, so we can check the detector against it.
"""),
    code('''
synth, truth = jg.synthetic_take(1, "fast", key=jax.random.key(1))
found = jg.detect_steps(synth)
print("true labels    ", truth.labels)
print("detected labels", found.labels)
n = min(len(truth.boundaries), len(found.boundaries))
err = np.abs(np.asarray(truth.boundaries[:n]) - np.asarray(found.boundaries[:n]))
print("boundary error (frames):", err, "| max", err.max())'''),
    md("""
## 4. The gait database

`synthetic_database` writes a database shaped like the paper's eNTERFACE'08 set (subjects x
slow / normal / fast x takes); `GaitDatabase.open` reads it lazily. Here: 3 subjects x 2 takes.
Real BVH folders go in with `jaxgait.build_database(path, [(bvh, subject, style), ...])` (or
`jaxgait import` on the command line).
"""),
    code('''
db_path = jg.synthetic_database(WORK / "nb01.h5", n_subjects=3, takes_per_style=2,
                                key=jax.random.key(0), overwrite=True, progress=False)
rows = []
with jg.GaitDatabase.open(db_path) as db:
    print(db)
    print("subjects:", db.subjects, "| styles:", db.styles)
    for key in db.takes():
        take = db.load(key)
        rows.append((key.subject, key.style, key.take, take.motion.rotations.shape[0],
                     take.steps.n_steps, walking_speed(take.motion, take.steps)))
print(f"{'subject':8} {'style':7} take frames steps speed(m/s)")
for r in rows:
    print(f"{r[0]:8} {r[1]:7} {r[2]:4} {r[3]:6} {r[4]:5} {r[5]:9.2f}")'''),
    code('''
styles = ["slow", "normal", "fast"]
fig, ax = plt.subplots(figsize=(5, 3))
for s, subject in enumerate(sorted({r[0] for r in rows})):
    for i, st in enumerate(styles):
        v = [r[5] for r in rows if r[0] == subject and r[1] == st]
        ax.scatter([i + 0.08 * (s - 1)] * len(v), v, color=f"C{s}",
                   label=subject if i == 0 else None)
ax.set_xticks(range(3), styles)
ax.set_ylabel("walking speed (m/s)")
ax.legend(frameon=False, fontsize="small")
ax.set_title("recorded speed per take");'''),
    md("""
**What to take away.** A take becomes a `(frames, 9 x joints)` observation matrix and a sequence
of labelled steps; the database stores both per subject x style. Notebook 02 trains the
average model on these and adapts it to every subject x speed.
"""),
]


# ---------------------------------------------------------------------------------------- 02
TRAIN = '''
N_SUBJECTS, TAKES, EM_ITERATIONS = 4, 2, 3  # small settings: a minute on 2 CPU cores
db_path = WORK / "nb_train.h5"
if not db_path.exists():
    jg.synthetic_database(db_path, n_subjects=N_SUBJECTS, takes_per_style=TAKES,
                          key=jax.random.key(0), progress=False)
t0 = time.perf_counter()
# group_chunk=1: adapt one group at a time (vmapped chunks of groups crash XLA on CPU at the
# time of writing; reported)
average, bank, keys = train_gait_models(db_path, em_iterations=EM_ITERATIONS,
                                        sat_iterations=0, group_chunk=1, progress=False)
print(f"average model + {len(keys)} adapted models in {time.perf_counter() - t0:.0f} s")
save_model(WORK / "nb_average.h5", average)
save_model(WORK / "nb_bank.h5", bank, metadata={"keys": [list(k) for k in keys]})
model_of = {k: bank[i] for i, k in enumerate(keys)}
subjects = sorted({k[0] for k in keys})
styles = ["slow", "normal", "fast"]'''

# Notebooks 03-05 reuse the models notebook 02 saved in the same WORK folder (the test suite
# runs them in one folder), and train them the same way when run on their own.
TRAIN_OR_LOAD = '''
from jaxgait.io.model_file import load_model, load_model_metadata, save_model

N_SUBJECTS, TAKES, EM_ITERATIONS = 4, 2, 3  # as in notebook 02
db_path = WORK / "nb_train.h5"
if not db_path.exists():
    jg.synthetic_database(db_path, n_subjects=N_SUBJECTS, takes_per_style=TAKES,
                          key=jax.random.key(0), progress=False)
if (WORK / "nb_bank.h5").exists():  # trained by notebook 02 in this WORK folder
    average, bank = load_model(WORK / "nb_average.h5"), load_model(WORK / "nb_bank.h5")
    keys = [tuple(k) for k in load_model_metadata(WORK / "nb_bank.h5")["keys"]]
    print(f"loaded the average model and {len(keys)} adapted models from notebook 02")
else:
    t0 = time.perf_counter()
    average, bank, keys = train_gait_models(db_path, em_iterations=EM_ITERATIONS,
                                            sat_iterations=0, group_chunk=1, progress=False)
    print(f"average model + {len(keys)} adapted models in {time.perf_counter() - t0:.0f} s")
    save_model(WORK / "nb_average.h5", average)
    save_model(WORK / "nb_bank.h5", bank, metadata={"keys": [list(k) for k in keys]})
model_of = {k: bank[i] for i, k in enumerate(keys)}
subjects = sorted({k[0] for k in keys})
styles = ["slow", "normal", "fast"]'''

NB02 = [
    md("""
# 02 · Training and adaptation

The paper trains an **average model** on every subject's normal walks (embedded EM of a
trajectory HSMM: 6 step models x 5 states, Gaussian state durations, diagonal Gaussian
observations over static + delta + delta-delta features), then **adapts** it to each subject x
speed (CSMAPLR/CMLLR feature transforms + a duration transform + MAP, HTS-style). Because every
adapted model comes from the same average model, their states are aligned: state 3 of the left
step means the same phase of the gait in every model. This is what makes interpolation (03) and
comparisons across subjects (below) meaningful.

Small settings here (4 subjects x 3 speeds x 2 takes, 3 EM iterations); the paper used
41 subjects x 3 takes.
"""),
    code(setup("train_gait_models", time=True)),
    code("from jaxgait.io.model_file import load_model, save_model\n" + TRAIN),
    md("""
## What the average model holds

State duration means (frames) per step model and state, and the bank's shapes.
"""),
    code('''
print("bank:", bank.batch_shape, "models; mean", bank.mean.shape,
      "| durations", bank.duration_mean.shape)
fig, ax = plt.subplots(figsize=(8, 3))
d = np.asarray(average.duration_mean)
for s, name in enumerate(average.step_names):
    ax.plot(np.arange(5) + 6 * s, d[s], "o-", color="C0")
ax.set_xticks(np.arange(2, 36, 6), average.step_names, fontsize=8)
ax.set_ylabel("mean state duration (frames)")
ax.set_title("average model: 6 step models x 5 states");'''),
    md("""
## What the adaptation changed

For each adapted model we compare its static means (the exponential maps, first third of the
feature vector) and durations with the average model's:

* **per joint**: the size of the mean shift, `|mu_adapted - mu_average|` in degrees, averaged
  over the cyclic steps' states and the 3 components and over subjects;
* **per state**: the change in state duration.
"""),
    code('''
F = average.mean.shape[-1]
J = F // 9
joint_names = average.skeleton.names
CYCLIC = [average.step_names.index("left"), average.step_names.index("right")]


def static_means(m):
    return np.asarray(m.mean)[CYCLIC, :, : 3 * J].reshape(2, 5, J, 3)


avg_static = static_means(average)
shift = {st: np.mean([np.abs(static_means(model_of[(s, st)]) - avg_static).mean(axis=(0, 1, 3))
                      for s in subjects], axis=0) for st in styles}
fig, ax = plt.subplots(figsize=(10, 3.2))
x = np.arange(J)
for i, st in enumerate(styles):
    ax.bar(x + 0.27 * (i - 1), np.degrees(shift[st]), 0.27, label=st)
ax.set_xticks(x, joint_names, rotation=60, fontsize=8)
ax.set_ylabel("|mean shift| (deg)")
ax.legend(frameon=False)
ax.set_title("adaptation shift of the mean pose, per joint");'''),
    code('''
fig, ax = plt.subplots(figsize=(8, 3))
dur_avg = np.asarray(average.duration_mean)[CYCLIC].mean(axis=0)
for st in styles:
    d = np.mean([np.asarray(model_of[(s, st)].duration_mean)[CYCLIC].mean(axis=0)
                 for s in subjects], axis=0)
    ax.plot(np.arange(1, 6), d - dur_avg, "o-", label=st)
ax.axhline(0, color="0.6", lw=0.8)
ax.set_xlabel("state of a cyclic step")
ax.set_ylabel("duration change (frames)")
ax.set_xticks(range(1, 6))
ax.legend(frameon=False)
ax.set_title("adapted minus average state durations (mean over subjects)");'''),
    md("""
## Individuality across speeds

The paper observes that *"the subject individualities were expressed more strongly in the slow
walk than in the other walks"*. With aligned models we can measure this directly: for every
style, the **across-subject spread** of the adapted models, i.e. the standard deviation over
subjects of each static mean (per step, state, joint and component), averaged, and the same
for the state durations (relative to their mean). As an independent check that does not go
through the models, we also measure the spread of the **recorded** data: each take's mean pose
over its cyclic steps, standard deviation over subjects.
"""),
    code('''
def spread_of_models(st):
    m = np.stack([static_means(model_of[(s, st)]) for s in subjects])          # subjects,...
    d = np.stack([np.asarray(model_of[(s, st)].duration_mean)[CYCLIC] for s in subjects])
    return np.degrees(m.std(axis=0).mean()), (d.std(axis=0) / d.mean(axis=0)).mean()


def spread_of_data(st):
    per_subject = []
    with jg.GaitDatabase.open(db_path) as db:
        for s in subjects:
            poses = []
            for key in db.takes(subject=s, style=st):
                take = db.load(key)
                b = take.steps.boundaries
                poses.append(np.asarray(take.motion.rotations)[b[1]:b[-2]].mean(axis=0))
            per_subject.append(np.mean(poses, axis=0))
    return np.degrees(np.std(per_subject, axis=0).mean())


print(f"{'style':8} {'model mean spread (deg)':>24} {'duration spread (rel.)':>23} "
      f"{'recorded pose spread (deg)':>27}")
spreads = {}
for st in styles:
    sm, sd = spread_of_models(st)
    spreads[st] = (sm, sd, spread_of_data(st))
    print(f"{st:8} {sm:24.3f} {sd:23.3f} {spreads[st][2]:27.3f}")
most = max(styles, key=lambda st: spreads[st][0])
print(f"\\nlargest across-subject spread of the adapted means: {most} walks "
      f"({'as' if most == 'slow' else 'unlike'} the paper's observation)")'''),
    code('''
fig, axes = plt.subplots(1, 3, figsize=(11, 3))
for ax, i, title in zip(axes, range(3), ["adapted means (deg)", "adapted durations (rel.)",
                                         "recorded mean pose (deg)"]):
    ax.bar(styles, [spreads[st][i] for st in styles], color=["C2", "C0", "C3"])
    ax.set_title("across-subject spread:\\n" + title, fontsize=9)
fig.tight_layout()'''),
    md("""
**What we find (on the data this notebook has).** On the embedded synthetic walker the
across-subject spread **grows with speed** instead of being largest for slow walks: at the time
of writing, with these 4 subjects, the adapted means spread by about 0.9 deg (slow), 1.1 deg
(normal) and 1.4 deg (fast), and the recorded mean poses, measured without any model, show the
same order (about 0.8, 0.9 and 1.1 deg), so the models faithfully reflect their data. The
synthetic generator scales each subject's individual gains with the gait amplitude, which is
larger in fast walks; it has no mechanism that would make slow walks more individual. The
paper's observation is about real people (41 subjects of eNTERFACE'08). It cannot be tested on
the Bandai-Namco walks either: there each style was recorded by one session group (possibly one
actor), so there is no across-subject spread within a style. So on jaxgait's data the claim is
**not reproduced**, and the data available cannot test it on real people.
`notebooks/paper_experiments.py` repeats the measurement with more subjects
(`notebooks/results/paper_experiments.md`).
"""),
    md("""
## Saving models

The training cell saved the average model and the bank (with its keys) to HDF5
(`jaxgait.io.model_file.save_model`); notebooks 03-05 load them from there when they run in the
same folder. `load_model` reads them back exactly.
"""),
    code('''
back = load_model(WORK / "nb_bank.h5")  # saved by the training cell above
print("round trip exact:", bool(np.array_equal(np.asarray(back.mean), np.asarray(bank.mean))))'''),
]


# ---------------------------------------------------------------------------------------- 03
NB03 = [
    md("""
# 03 · Interpolation and extrapolation of speed

Paper, eq. 1: a new model is a linear combination of two aligned models of the same subject,

`pdf_new = pdf_speed1 + interp * (pdf_speed2 - pdf_speed1)`,

applied to the observation means and the state duration means (variances are combined in log
space so that they stay positive when extrapolating). `interp = 0` is the slow model, `1` the
fast one; `0.5` lies between, `-1` and `2` are extrapolations ("slower than slow", "faster than
fast"). The paper's Fig. 3 shows a left step at interp 0, 0.5, 1 and 2.
"""),
    code(setup("train_gait_models", "interpolate", "synthesize_walk", "walking_speed",
               "batch_frames", "walk_labels",
               "learn_joint_limits", "count_limit_violations", time=True, plt=False)),
    code(TRAIN_OR_LOAD),
    code('''
SUBJECT = subjects[0]
slow, fast = model_of[(SUBJECT, "slow")], model_of[(SUBJECT, "fast")]
INTERPS = [-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0]
# one static frame count for all walks of the grid, so that they share one compilation
PAD = batch_frames(bank[np.array([keys.index((SUBJECT, "slow"))])],
                   bank[np.array([keys.index((SUBJECT, "fast"))])],
                   np.asarray(INTERPS, np.float32), walk_labels(6, "left", slow.step_names))
walks = {t: synthesize_walk(interpolate(slow, fast, t), n_steps=6, pad_to=PAD) for t in INTERPS}
step_s = {t: np.diff(w.boundaries)[1:-1].mean() / slow.fps for t, w in walks.items()}
for t, w in walks.items():
    print(f"interp {t:+.1f}: {w.speed:.2f} m/s, mean step {step_s[t]:.2f} s, "
          f"{w.motion.rotations.shape[0]} frames, max slip {100 * w.slip.max():.2f} cm")'''),
    md("""
## The paper's Fig. 3

One synthesized left step (the third step of each walk) at interp 0 (slow), 0.5, 1 (fast) and 2
(exaggerated fast), stick figures every 3 frames at a common scale. Both the poses (arm swing,
knee flexion, trunk lean) and the number of frames change with interp.
"""),
    code('''
def left_step(walk):
    i = next(i for i in range(1, len(walk.labels)) if walk.labels[i] == "left")
    return walk.motion.slice(int(walk.boundaries[i]), int(walk.boundaries[i + 1]))


from jaxgait import render

fig3 = [0.0, 0.5, 1.0, 2.0]
fig = render.plot_strips([left_step(walks[t]) for t in fig3],
                         titles=[f"interp = {t:g} ({left_step(walks[t]).rotations.shape[0]} frames)"
                                 for t in fig3], every=3,
                         title=f"Fig. 3: synthesized left step of {SUBJECT}")
fig'''),
    md("""
## Speed against interp

The recorded speeds of this subject's slow and fast takes are marked; a perfect speed control
would make the synthesized speed at interp 0 and 1 equal them.
"""),
    code('''
from jaxgait import render

with jg.GaitDatabase.open(db_path) as db:
    recorded = {st: np.mean([walking_speed(db.load(k).motion, db.load(k).steps)
                             for k in db.takes(subject=SUBJECT, style=st)]) for st in styles}
fig = render.plot_speed_vs_interp(INTERPS, [walks[t].speed for t in INTERPS],
                                  labels=[f"{SUBJECT} synthesized"])
ax = fig.axes[0]
for st, v in recorded.items():
    ax.axhline(v, ls=":", lw=1, color={"slow": "C2", "normal": "C0", "fast": "C3"}[st])
    ax.text(INTERPS[0], v, f" recorded {st}", va="bottom", fontsize=7)
fig'''),
    md("""
## Joint limits on and off

Extrapolation can push joints beyond what people do (the paper mentions knees bending backwards).
`learn_joint_limits` takes the range of every exponential-map component over the training takes,
widened by 10 %; `synthesize(..., limits=...)` clamps the synthesized poses into it. We count the
frames with any joint outside the box, with and without the limits, and check what clamping costs
in foot slip.
"""),
    code('''
with jg.GaitDatabase.open(db_path) as db:
    limits = learn_joint_limits([db.load(k).motion.rotations for k in db.takes()], margin=0.1)
print(f"{'interp':>6} {'frames':>6} {'outside (free)':>15} {'outside (limited)':>18} "
      f"{'slip free (cm)':>15} {'slip limited (cm)':>18}")
limited = {}
for t in INTERPS:
    w = walks[t]
    limited[t] = synthesize_walk(interpolate(slow, fast, t), n_steps=6, limits=limits,
                                 pad_to=PAD)
    n_free = int(count_limit_violations(w.motion.rotations, limits))
    n_lim = int(count_limit_violations(limited[t].motion.rotations, limits))
    print(f"{t:+6.1f} {w.motion.rotations.shape[0]:6d} {n_free:15d} {n_lim:18d} "
          f"{100 * w.slip.max():15.2f} {100 * limited[t].slip.max():18.2f}")'''),
    code('''
fig = render.plot_strips([left_step(walks[-1.0]), left_step(limited[-1.0]),
                          left_step(walks[2.0]), left_step(limited[2.0])],
                         titles=["interp -1, free", "interp -1, joint limits",
                                 "interp 2, free", "interp 2, joint limits"], every=3)
fig'''),
    md("""
**What to take away.** Speed grows monotonically with interp inside [0, 1] and keeps growing
(more slowly, or saturating) outside it; step durations shrink. Extrapolated walks are the ones
that leave the training range of the joints; the limits clamp them into it at a small cost.
`paper_experiments.py` measures the same quantities for 4 subjects.
"""),
]


# ---------------------------------------------------------------------------------------- 04
NB04 = [
    md("""
# 04 · Gradient-based style fitting

The whole synthesis is differentiable in JAX once durations are relaxed (soft state boundaries),
so the interpolation factor can be *fitted* instead of tuned by hand:

* **`fit_interp_to_speed(slow, fast, v)`**: the interp whose synthesized walk has speed `v`
  (Newton's method with `optimistix.root_find`, derivative by autodiff through MLPG and the root
  reconstruction);
* **`estimate_interp(slow, fast, walk)`**: the interp that best explains an observed walk,
  `argmax_t log p(O | interpolate(slow, fast, t))` (HSMM likelihood summed over all
  segmentations; grid, then BFGS);
* **`estimate_mix(bank, walk)`**: affine weights over several models (e.g. subjects) that best
  explain a walk.

These give the paper's user study objective counterparts: Sec. 7.2 asked people to place a walk
between two others; `estimate_interp` asks the models.
"""),
    code(setup("train_gait_models", "interpolate", "mix", "synthesize_walk",
               "fit_interp_to_speed", "estimate_interp", "estimate_mix", jnp=True, time=True)),
    code(TRAIN_OR_LOAD),
    code('''
SUBJECT = subjects[0]
slow, fast = model_of[(SUBJECT, "slow")], model_of[(SUBJECT, "fast")]
N_STEPS = 5
v0 = synthesize_walk(slow, n_steps=N_STEPS).speed
v1 = synthesize_walk(fast, n_steps=N_STEPS).speed
print(f"{SUBJECT}: slow model walks at {v0:.2f} m/s, fast model at {v1:.2f} m/s")'''),
    md("""
## Fit interp to a target speed

Targets inside and outside the [slow, fast] range; each fit is checked by synthesizing the
(integer-duration, renderable) walk at the fitted interp and measuring its speed.
"""),
    code('''
targets = np.linspace(v0 - 0.15 * (v1 - v0), v1 + 0.15 * (v1 - v0), 3)
fitted, achieved = [], []
for v in targets:
    # float32-sized tolerances: with the defaults (1e-6) Newton ran out of steps on one target
    fit = fit_interp_to_speed(slow, fast, float(v), n_steps=N_STEPS, rtol=1e-4, atol=1e-4)
    walk = synthesize_walk(interpolate(slow, fast, fit.interp), n_steps=N_STEPS)
    fitted.append(fit.interp)
    achieved.append(walk.speed)
    print(f"target {v:.3f} m/s -> interp {fit.interp:+.3f} ({fit.n_steps_taken} Newton steps), "
          f"relaxed {fit.speed:.3f}, synthesized {walk.speed:.3f} m/s")
fig, ax = plt.subplots(figsize=(4.5, 3.5))
ax.plot(targets, achieved, "o", label="synthesized at fitted interp")
ax.plot(targets, targets, color="0.6", lw=1, label="target")
ax.set_xlabel("target speed (m/s)")
ax.set_ylabel("speed (m/s)")
ax.legend(frameon=False);'''),
    md("""
## Recover the interp of a walk

Walks synthesized at known interps, then `estimate_interp` from the motion alone (its step
labels come with the walk). Then the same for the first steps of recorded takes of this
subject: where do the recorded normal walks lie between its slow (0) and fast (1) models?
"""),
    code('''
true_t = [-0.5, 0.5, 1.5]
recovered = []
for t in true_t:
    w = synthesize_walk(interpolate(slow, fast, t), n_steps=N_STEPS)
    recovered.append(estimate_interp(slow, fast, w.motion, labels=w.labels))
    print(f"true interp {t:+.2f} -> estimated {recovered[-1]:+.3f}")
with jg.GaitDatabase.open(db_path) as db:
    for st in styles:
        for k in db.takes(subject=SUBJECT, style=st)[:1]:
            take = db.load(k)
            b, n = take.steps.boundaries, min(N_STEPS, take.steps.n_steps)
            head = take.motion.slice(int(b[0]), int(b[n]))  # its first steps, like the walks
            t_hat = estimate_interp(slow, fast, head, labels=take.steps.labels[:n])
            print(f"recorded {st:6} take {k.take}: estimated interp {t_hat:+.3f}")'''),
    code('''
fig, ax = plt.subplots(figsize=(4, 3.5))
ax.plot(true_t, recovered, "o")
ax.plot([-1, 2], [-1, 2], color="0.6", lw=1)
ax.set_xlabel("true interp")
ax.set_ylabel("estimated interp")
ax.set_title("estimate_interp on synthesized walks");'''),
    md("""
## Subject mixtures

A bank of the normal models of three subjects; a walk synthesized from a known mixture
(`jaxgait.mix`), and the weights recovered by `estimate_mix`.
"""),
    code('''
three = subjects[:3]
normal_bank = bank[np.array([keys.index((s, "normal")) for s in three])]  # a bank of 3
w_true = np.array([0.6, 0.3, 0.1])
mixed = synthesize_walk(mix(normal_bank, jnp.asarray(w_true, normal_bank.mean.dtype)),
                           n_steps=N_STEPS)
w_hat = estimate_mix(normal_bank, mixed.motion, labels=mixed.labels)
for s, a, b in zip(three, w_true, w_hat):
    print(f"{s}: true weight {a:.2f}, estimated {b:+.3f}")'''),
    md("""
**What to take away.** The relaxed synthesis makes speed a smooth function of interp, so a
target speed is reached in a few Newton steps, and the integer-duration walk at the fitted
interp lands close to the target (the difference is the rounding of state durations to whole
frames). The likelihood orders synthesized walks correctly and places the recorded slow, normal
and fast takes in that order (normal near the middle, as its speed suggests), but it is biased
towards the interior: at the time of writing a walk made at interp 1.5 is estimated near 1.1, and
intermediate values are pulled towards the slow model. The paper's evaluators likewise
underestimated extrapolations (its Fig. 4); here it is a property of the likelihood, whose
cause this notebook does not establish (the small training set and few EM iterations are
candidates). `paper_experiments.py` tabulates the recovered interp for 4 subjects.
"""),
]


# ---------------------------------------------------------------------------------------- 05
NB05 = [
    md("""
# 05 · Batch synthesis over a bank, and sharding

A bank of models is one pytree with a leading `models` axis, so "every subject at every interp"
is one `vmap` of the single-walk synthesis: `synthesize_batch(bank_a, bank_b, interps)` runs
`interpolate(bank_a[i], bank_b[i], interps[k])` -> durations -> MLPG -> root for all `i, k` in
one compiled call. Walks of different lengths are padded to one static frame count (padding
never changes a walk). Here we check that a batch row equals the single-walk synthesis and
measure how throughput scales with the batch size.
"""),
    code(setup("train_gait_models", "interpolate", "synthesize_walk", "synthesize_batch",
               jnp=True, time=True)),
    code(TRAIN_OR_LOAD),
    code('''
slow_bank = bank[np.array([keys.index((s, "slow")) for s in subjects])]
fast_bank = bank[np.array([keys.index((s, "fast")) for s in subjects])]
INTERPS = jnp.asarray([-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0], slow_bank.mean.dtype)
N_STEPS = 6
out = synthesize_batch(slow_bank, fast_bank, INTERPS, n_steps=N_STEPS)
print("rotations", out.rotations.shape, "= (models, interps, frames, joints, 3)")
print("speeds (m/s):")
print(np.round(np.asarray(out.speed), 2))'''),
    md("""
Row `[i, k]` must be the walk `synthesize_walk(interpolate(slow_i, fast_i, t_k))` gives (its
first `n_valid` frames; the rest of the padded row holds the last pose).
"""),
    code('''
i, k = 1, 5
single = synthesize_walk(interpolate(slow_bank[i], fast_bank[i], INTERPS[k]), n_steps=N_STEPS)
n = int(out.n_valid[i, k])
print("frames:", n, "vs", single.motion.rotations.shape[0])
print("max |rotation difference|:",
      float(np.abs(np.asarray(out.rotations[i, k, :n]) - single.motion.rotations).max()))
print("speed:", float(out.speed[i, k]), "vs", single.speed)'''),
    md("""
## Throughput against batch size

The bank is tiled to `B` model pairs (one interp each), compiled once per `B` (compile time
reported separately), then timed (best of 3). On a CPU the gain from batching comes from
amortising dispatch and from vectorising the banded MLPG over walks; on a GPU it is much larger.
"""),
    code('''
def tiled(b, n):
    idx = np.arange(n) % b.batch_shape[0]
    return b[idx]


one_interp = INTERPS[3:4]
rows = []
for B in (1, 4, 16):
    a, b = tiled(slow_bank, B), tiled(fast_bank, B)
    t0 = time.perf_counter()
    jax.block_until_ready(synthesize_batch(a, b, one_interp, n_steps=N_STEPS).rotations)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(synthesize_batch(a, b, one_interp, n_steps=N_STEPS).rotations)
        times.append(time.perf_counter() - t0)
    rows.append((B, compile_s, min(times), B / min(times)))
    print(f"B={B:3d}: first call {compile_s:6.2f} s, best {min(times) * 1e3:7.1f} ms, "
          f"{B / min(times):7.1f} walks/s")
fig, ax = plt.subplots(figsize=(4.5, 3.2))
ax.plot([r[0] for r in rows], [r[3] for r in rows], "o-")
ax.set_xscale("log", base=2)
ax.set_xlabel("batch size (walks)")
ax.set_ylabel("walks / s")
ax.set_title(f"synthesize_batch on {jax.devices()[0].platform.upper()}, {N_STEPS}-step walks");'''),
    md("""
## Sharding over devices

Pass `mesh=jax.sharding.Mesh(jax.devices(), ("models",))` and the bank is split along its
`models` axis over the devices (padded to a multiple of the device count); each device
synthesizes its slice and the results are identical to one device. The computation is
embarrassingly parallel, so XLA inserts no communication.

To try it on a CPU-only machine, make XLA pretend the host has several devices **before JAX is
imported** (it cannot be changed afterwards, which is why this notebook, already running JAX,
uses whatever devices it has):

```bash
XLA_FLAGS=--xla_force_host_platform_device_count=4 python my_script.py
```

`jax.devices()` then lists 4 CPU devices sharing the host's cores: useful to test sharded code,
not to make it faster. On a machine with several GPUs `jax.devices()` lists them all; on several
hosts, call `jax.distributed.initialize(...)` first (see `jaxgait/_batch.py`).
"""),
    code('''
mesh = jax.sharding.Mesh(np.array(jax.devices()), ("models",))
sharded = synthesize_batch(slow_bank, fast_bank, INTERPS, n_steps=N_STEPS, mesh=mesh)
print(f"{len(jax.devices())} device(s); sharded == unsharded:",
      bool(np.allclose(np.asarray(sharded.rotations), np.asarray(out.rotations))))'''),
]


if __name__ == "__main__":
    write("01_data.ipynb", NB01)
    write("02_training_adaptation.ipynb", NB02)
    write("03_interpolation.ipynb", NB03)
    write("04_style_fitting.ipynb", NB04)
    write("05_batch_synthesis.ipynb", NB05)
