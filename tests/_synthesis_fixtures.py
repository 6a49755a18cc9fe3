"""Test gait models for the synthesis tests, independent of the trainer.

``fit_uniform_model`` builds a :class:`GaitModel` from takes with known step boundaries by
cutting every step into 5 equal states and taking the per-state mean and variance of the delta
features (and of the state lengths): a crude but fully transparent trainer. ``procedural_take``
is a small kinematic walker used until (and besides) the synthetic database: legs swing
sinusoidally with a phase-dependent knee, cadence and amplitude set by the speed style.
"""

from __future__ import annotations

import numpy as np

from jaxgait import STEP_MODELS, GaitModel, Skeleton, delta_features

N_STATES = 5

NAMES = ("Hips", "Spine", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe",
         "RightUpLeg", "RightLeg", "RightFoot", "RightToe")
PARENTS = (-1, 0, 0, 2, 3, 4, 0, 6, 7, 8)


def procedural_skeleton(height: float = 1.0) -> Skeleton:
    s = height
    off = np.array([
        [0, 0.0, 0], [0, 0.2, 0],
        [0.09, -0.05, 0], [0, -0.42, 0], [0, -0.42, 0], [0, -0.07, 0.12],
        [-0.09, -0.05, 0], [0, -0.42, 0], [0, -0.42, 0], [0, -0.07, 0.12],
    ]) * s
    return Skeleton(NAMES, PARENTS, off, (5, 9), np.array([[0, 0, 0.05], [0, 0, 0.05]]) * s)


STYLES = {"slow": (0.28, 1.25), "normal": (0.36, 1.0), "fast": (0.44, 0.8)}
"""style -> (hip amplitude rad, step period s)."""


def _leg_angles(phase: np.ndarray, amp: float):
    """Hip flexion (forward +) and knee flexion of a leg at gait phase (0 = heel strike)."""
    p = np.mod(phase, 1.0)
    hip = amp * np.cos(2 * np.pi * p)
    swing = np.clip((p - 0.55) / 0.45, 0, 1)
    knee = 0.08 + 1.1 * amp * np.sin(np.pi * swing) ** 2 * 2.0
    return hip, knee


def procedural_take(style: str, n_steps: int = 8, fps: float = 30.0, first_foot="left",
                    jitter: float = 0.0, rng=None):
    """rotations (T, J, 3), boundaries (n_steps + 1,), labels: a walk with a ramp in and out.

    The walk starts and ends standing; amplitude ramps up over the first step and down over the
    last. Step i ends at the heel strike of its swinging foot.
    """
    amp, period = STYLES[style]
    step_frames = int(round(period * fps / 2)) * np.ones(n_steps, int)
    step_frames[0] += 3
    step_frames[-1] += 8
    if jitter and rng is not None:
        step_frames[1:-1] += rng.integers(-1, 2, n_steps - 2)
    b = np.concatenate([[0], np.cumsum(step_frames)])
    n = int(b[-1])
    t = np.arange(n)
    # gait phase of the first (swinging) foot: it strikes at the end of step 0 (phase 1)
    knots = np.concatenate([b[:-1], [b[-1] - 8]])
    phase = np.interp(t, knots, 0.5 + 0.5 * np.arange(n_steps + 1))
    ramp = np.clip(np.minimum((t - 0) / max(b[1], 1), (b[-1] - 8 - t) / (b[-1] - 8 - b[-2])), 0, 1)
    ramp = np.sin(0.5 * np.pi * ramp) ** 2
    rot = np.zeros((n, len(NAMES), 3))
    first, second = ("Left", "Right") if first_foot == "left" else ("Right", "Left")
    for side, ph in ((first, phase), (second, phase + 0.5)):
        hip, knee = _leg_angles(ph, amp)
        h = NAMES.index(f"{side}UpLeg")
        rot[:, h, 0] = -hip * ramp
        rot[:, h + 1, 0] = knee * ramp
        rot[:, h + 2, 0] = -0.15 * np.sin(2 * np.pi * ph) * ramp
    rot[:, 1, 1] = 0.05 * np.sin(2 * np.pi * phase) * ramp
    other = "right" if first_foot == "left" else "left"
    feet = [first_foot if i % 2 == 0 else other for i in range(n_steps)]
    labels = tuple([f"start_{feet[0]}"] + feet[1:-1] + [f"stop_{feet[-1]}"])
    return rot, b, labels


def fit_uniform_model(takes, skeleton: Skeleton, fps: float, *, dtype=np.float64,
                      variance_floor: float = 1e-4) -> GaitModel:
    """Per-state Gaussian statistics from takes cut into equal states per step.

    ``takes``: (rotations (T, J, 3), boundaries (steps + 1,), labels). Step models missing from
    the takes copy the statistics of their cyclic counterpart.
    """
    j = skeleton.n_joints
    feat = 9 * j
    sums = {m: [[] for _ in range(N_STATES)] for m in STEP_MODELS}
    lens = {m: [[] for _ in range(N_STATES)] for m in STEP_MODELS}
    for rot, b, labels in takes:
        obs = np.asarray(delta_features(np.asarray(rot).reshape(len(rot), -1)))
        for i, lab in enumerate(labels):
            cuts = np.round(np.linspace(b[i], b[i + 1], N_STATES + 1)).astype(int)
            for s in range(N_STATES):
                sums[lab][s].append(obs[cuts[s]:cuts[s + 1]])
                lens[lab][s].append(cuts[s + 1] - cuts[s])
    mean = np.zeros((6, N_STATES, feat))
    var = np.zeros((6, N_STATES, feat))
    dm = np.zeros((6, N_STATES))
    dv = np.zeros((6, N_STATES))
    for m, name in enumerate(STEP_MODELS):
        src = name if sums[name][0] else name.split("_")[-1]
        for s in range(N_STATES):
            x = np.concatenate(sums[src][s], axis=0)
            mean[m, s] = x.mean(0)
            var[m, s] = x.var(0) + variance_floor
            ln = np.asarray(lens[src][s], float)
            dm[m, s] = ln.mean()
            dv[m, s] = max(ln.var(), 0.25)
    return GaitModel(dm.astype(dtype), dv.astype(dtype), mean.astype(dtype), var.astype(dtype),
                     skeleton, fps=fps)


# --------------------------------------------------------------------------- synthetic data
SUBJECTS = (0, 1, 2, 3)
SPEED_STYLES = ("slow", "fast")
TRAIN_TAKES = (0, 1)
HELD_OUT_TAKE = 2


class SyntheticSet:
    """Synthetic takes of 4 subjects x slow/fast x 3 takes, and uniform-fit models of takes 0, 1.

    ``takes[(subject, style)]`` is a list of ``(motion, steps)``; ``models[(subject, style)]``
    a :class:`GaitModel` fitted on the training takes; ``bank(style)`` stacks the subjects.
    """

    def __init__(self):
        import jax

        from jaxgait import synthetic_take

        key = jax.random.key(7)
        self.takes = {}
        self.models = {}
        for s in SUBJECTS:
            for style in SPEED_STYLES:
                takes = [synthetic_take(s, style, take=k, key=key, n_steps=7)
                         for k in (*TRAIN_TAKES, HELD_OUT_TAKE)]
                self.takes[(s, style)] = takes
                train = [takes[k] for k in TRAIN_TAKES]
                self.models[(s, style)] = fit_uniform_model(
                    [(m.rotations, st.boundaries, st.labels) for m, st in train],
                    train[0][0].skeleton, train[0][0].fps)
        self.skeleton = {s: self.takes[(s, "slow")][0][0].skeleton for s in SUBJECTS}

    def bank(self, style: str):
        import jax
        import jax.numpy as jnp

        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs),
                                      *[self.models[(s, style)] for s in SUBJECTS])


_CACHE: dict[str, SyntheticSet] = {}


def synthetic_set() -> SyntheticSet:
    """The cached :class:`SyntheticSet` (built once per test process)."""
    if "set" not in _CACHE:
        _CACHE["set"] = SyntheticSet()
    return _CACHE["set"]
