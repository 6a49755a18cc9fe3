"""The embedded default data: a procedural multi-subject, multi-speed walker.

The paper's eNTERFACE'08 database (41 subjects x slow / normal / fast x 3 takes, 18 joints) is
not public, so jaxgait generates a database with the same structure. Every take stands, starts
walking (``start_*``), walks a few cyclic steps and stops (``stop_*``) back to standing; the
ground-truth step segmentation comes with it.

How a take is made (host side, numpy, vectorised over frames, deterministic from a JAX key):

1. A gait clock ``s(t)`` counts steps (heel strike ``k`` at ``s = k``); each leg's gait phase is
   ``s / 2`` (plus one half for the other leg). Amplitudes blend from the standing pose into
   the cyclic gait over the first step and back over the last; the clock eases out after the
   closing foot's landing.
2. Every joint angle is a smooth periodic function of gait phase: hip and knee flexion are
   truncated Fourier series fitted to normative curves at three speeds; the other joints are
   one- or two-harmonic series. Coefficients depend (quadratically, so that normal is *not* the
   mean of slow and fast) on a speed parameter, and a smooth time warp moves toe-off to the
   speed's stance fraction. Subjects have their own posture offsets, gains and small harmonic
   perturbations ("style"); takes vary slightly.
3. The legs are *placed*, not played. Footprints follow from the step length (target speed /
   step frequency). The root (pelvis) moves along +Z at one step length per step (leading the
   feet's midpoint a little), sways towards the stance foot, and has the height at which the
   weight-bearing leg has its knee curve's flexion (a smooth hand-over between legs around
   heel strike). Each stance foot's world orientation follows Perry's three rockers: heel
   rocker (pivot on the heel), foot flat, heel rise (pivot on the toe joint) prescribed by
   phase, partly following the knee curve, and started early wherever the ankle would pass
   16 degrees of dorsiflexion. Hip and knee then follow from analytic two-link inverse
   kinematics, so a stance foot cannot slide. Swing legs play the Fourier curves plus cubic
   Hermite corrections that meet the stance solutions in value and rate at toe off and at heel
   strike (the landing heel is exactly on its footprint); the ankle or hip is bent a little
   wherever a swinging toe tip or heel would touch the floor.

Published facts the generator follows (numbers in the tables below):

- Segment lengths as fractions of body height: Winter, *Biomechanics and Motor Control of Human
  Movement* (4th ed., 2009), Fig. 4.1 (after Drillis & Contini 1966).
- Normative sagittal hip / knee / ankle curves and the timing of gait events (heel strike,
  foot flat, heel off, toe off at ~60 % of the cycle at natural speed): Winter, *The
  Biomechanics and Motor Control of Human Gait* (2nd ed., 1991); Perry, *Gait Analysis* (1992).
- Speed: stride length and cadence both grow with speed, stride length roughly as
  ``speed ** 0.5-0.6`` (Grieve & Gear 1966, *Ergonomics* 9:379; Kirtley, Whittle & Jefferson
  1985, *J. Biomed. Eng.* 7:282); cadence scales with ``sqrt(g / leg length)`` between subjects
  (dynamic similarity, Alexander 1984, *Am. Zool.* 24:85); the stance fraction, hence double
  support, shrinks with speed (Murray, Kory, Clarkson & Sepic 1966; Murray, Kory & Sepic 1970,
  *Arch. Phys. Med. Rehabil.* 51:637); peak swing knee flexion grows from ~55 to ~70 degrees,
  loading-response knee flexion and hip flexion/extension range grow (Kirtley et al. 1985;
  Winter 1991; Lelas, Merriman, Riley & Kerrigan 2003, *Gait Posture* 17:106); shoulder and
  elbow swing grow strongly with speed (Murray, Sepic & Barnard 1967, *Phys. Ther.* 47:272);
  trunk forward lean increases with speed (Murray et al. 1970); pelvic rotation and obliquity
  grow with speed (Murray et al. 1964, *J. Bone Joint Surg.* 46-A:335); vertical excursion of
  the pelvis ~2-6 cm, lowest in double support (Saunders, Inman & Eberhart 1953, *J. Bone
  Joint Surg.* 35-A:543); heel rise starts earlier and the foot leaves the ground at a steeper
  angle with speed, late-stance dorsiflexion stays below ~15-20 degrees (Perry 1992).

The code and the tables are ours; only the published ranges and trends are followed.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigurationError
from ..motion._kinematics import compose_transforms
from ..motion._motion import Motion, Skeleton

__all__ = [
    "SYNTHETIC_JOINTS",
    "SYNTHETIC_STYLES",
    "JOINT_RANGES",
    "SyntheticSubject",
    "synthetic_skeleton",
    "synthetic_subject",
    "synthetic_take",
    "synthetic_database",
]

_DEG = math.pi / 180.0

SYNTHETIC_JOINTS: tuple[str, ...] = (
    "Hips",
    "Spine",
    "Neck",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToe",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToe",
)
"""The 18 joints of the synthetic skeleton, in topological order (54 rotation values a frame)."""

_PARENTS = (-1, 0, 1, 2, 1, 4, 5, 1, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16)
_J = {n: i for i, n in enumerate(SYNTHETIC_JOINTS)}
_SIDES = ("Left", "Right")

SYNTHETIC_STYLES: dict[str, float] = {"slow": -1.0, "normal": 0.0, "fast": 1.0}
"""Style name -> speed parameter ``sigma`` (-1 slow, 0 normal, +1 fast) of the generator."""

# Anatomical ranges (degrees) of the Euler angles ``R = Rz(z) Rx(x) Ry(y)`` of each joint's local
# rotation, for the LEFT side (the right side mirrors y and z). Sources: normal active ranges of
# motion of the American Academy of Orthopaedic Surgeons (Greene & Heckman, *The Clinical
# Measurement of Joint Motion*, 1994) and Soucie et al. 2011 (*Haemophilia* 17:500): hip flexion
# 120 / extension 30, abduction 45 / adduction 30, rotation 45; knee 0-140 (a few degrees of
# hyperextension); ankle dorsiflexion 20 / plantarflexion 50; toe (MTP) extension 70 /
# flexion 40; shoulder flexion 180 / extension 60, abduction 180 / adduction 30; elbow 0-150;
# lumbar spine flexion 60 / extension 25, lateral 25, rotation 30 (lumbar + lower thoracic);
# neck flexion 45 / extension 45; the pelvis is a free root (tilt / obliquity / rotation ranges
# of quiet and fast walking, well inside a generous 30 degrees). Signs: x > 0 turns a limb
# pointing down backwards (knee flexion, hip extension, shoulder extension, ankle plantarflexion)
# and a segment pointing up forwards (trunk flexion); left z > 0 is abduction.
JOINT_RANGES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    # name: ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) in degrees
    "Hips": ((-30, 30), (-30, 30), (-30, 30)),
    "Spine": ((-25, 60), (-30, 30), (-25, 25)),
    "Neck": ((-45, 45), (-45, 45), (-45, 45)),
    "Head": ((-45, 45), (-45, 45), (-45, 45)),
    "LeftShoulder": ((-20, 20), (-20, 20), (-10, 30)),
    "LeftArm": ((-180, 60), (-70, 90), (-30, 180)),
    "LeftForeArm": ((-150, 0), (-80, 80), (-10, 10)),
    "LeftUpLeg": ((-120, 30), (-45, 45), (-30, 45)),
    "LeftLeg": ((-5, 140), (-15, 15), (-10, 10)),
    "LeftFoot": ((-20, 50), (-35, 35), (-25, 25)),
    "LeftToe": ((-70, 40), (-10, 10), (-10, 10)),
}
"""Anatomical Euler-angle ranges (degrees, ``ZXY`` order: ``R = Rz Rx Ry``) per joint, left side."""


# ------------------------------------------------------------------------------------------
# Skeleton
# ------------------------------------------------------------------------------------------

# Winter (2009) Fig. 4.1, fractions of height H: hip joint 0.530, knee 0.285, ankle 0.039,
# shoulder 0.818, chin 0.870, elbow 0.630, wrist 0.485; upper arm 0.186, forearm 0.146,
# hand 0.108, thigh 0.245, shank 0.246, foot length 0.152, shoulder width 0.259.
_THIGH, _SHANK, _ANKLE_H = 0.245, 0.246, 0.039
_HEEL_BACK, _MTP_FWD, _MTP_H, _TOE_FWD = 0.030, 0.080, 0.012, 0.040


def synthetic_skeleton(
    height: float = 1.75,
    *,
    leg: float = 1.0,
    arm: float = 1.0,
    trunk: float = 1.0,
    shoulder_width: float = 1.0,
    hip_width: float = 1.0,
    foot: float = 1.0,
) -> Skeleton:
    """The 18-joint synthetic skeleton of a person ``height`` metres tall.

    Bone lengths are Winter's anthropometric fractions of height (hip joint at 0.530 H, knee
    0.285 H, ankle 0.039 H, shoulder 0.818 H, elbow 0.630 H, foot length 0.152 H, ...), each
    group optionally scaled by a factor near 1 (one subject's proportions). Rest pose: standing,
    arms hanging, facing +Z, Y up, left = +X; metres. End Sites: head top, hand centres (children
    of the forearms), toe tips (children of the toes).

    **Arguments:**

    - `height`: body height in metres.
    - `leg`, `arm`, `trunk`, `shoulder_width`, `hip_width`, `foot`: scale factors of those
      segment groups (1 = Winter's proportions).

    **Returns:** a :class:`jaxgait.Skeleton` with joints :data:`SYNTHETIC_JOINTS`.

    ```python
    skeleton = jaxgait.synthetic_skeleton(1.80)
    ```
    """
    if not (0.5 < float(height) < 2.5):
        raise ConfigurationError(f"height must be in metres (0.5 - 2.5), got {height!r}")
    h = float(height)
    thigh, shank, ankle_h = _THIGH * leg * h, _SHANK * leg * h, _ANKLE_H * h * foot
    hip_joint = 0.5 * 0.100 * hip_width * h
    off = np.zeros((18, 3))
    off[_J["Spine"]] = (0, 0.100 * trunk * h, 0)
    off[_J["Neck"]] = (0, 0.170 * trunk * h, 0)
    off[_J["Head"]] = (0, 0.050 * trunk * h, 0)
    for sx, side in ((1.0, "Left"), (-1.0, "Right")):
        off[_J[side + "Shoulder"]] = (sx * 0.020 * h, 0.155 * trunk * h, 0.0)
        off[_J[side + "Arm"]] = (sx * 0.110 * shoulder_width * h, 0.010 * h, -0.005 * h)
        off[_J[side + "ForeArm"]] = (0.0, -0.186 * arm * h, 0.0)
        off[_J[side + "UpLeg"]] = (sx * hip_joint, -0.020 * h, 0.0)
        off[_J[side + "Leg"]] = (0.0, -thigh, 0.0)
        off[_J[side + "Foot"]] = (0.0, -shank, 0.0)
        off[_J[side + "Toe"]] = (0.0, -(ankle_h - _MTP_H * h * foot), _MTP_FWD * foot * h)
    es_par = (_J["Head"], _J["LeftForeArm"], _J["RightForeArm"], _J["LeftToe"], _J["RightToe"])
    es_off = np.array(
        [
            (0, 0.130 * trunk * h, 0.01 * h),
            (0, -(0.146 + 0.054) * arm * h, 0),
            (0, -(0.146 + 0.054) * arm * h, 0),
            (0, -_MTP_H * h * foot, _TOE_FWD * foot * h),
            (0, -_MTP_H * h * foot, _TOE_FWD * foot * h),
        ]
    )
    return Skeleton(SYNTHETIC_JOINTS, _PARENTS, off, es_par, es_off)


def _heel(skel: Skeleton) -> np.ndarray:
    """Heel contact point in the foot frame (under the heel, at sole level)."""
    toe = skel.offsets[_J["LeftToe"]]
    foot_len = toe[2] + skel.end_site_offsets[3, 2]
    ankle_h = -toe[1] - skel.end_site_offsets[3, 1]
    return np.array([0.0, -ankle_h, -_HEEL_BACK / (_MTP_FWD + _TOE_FWD) * foot_len])


# ------------------------------------------------------------------------------------------
# Rotations (numpy, host side)
# ------------------------------------------------------------------------------------------


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    rows = [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)]
    return np.stack(rows, -2)


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    rows = [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)]
    return np.stack(rows, -2)


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    rows = [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)]
    return np.stack(rows, -2)


def _euler(ang):
    """``ang[..., (x, y, z)]`` in radians -> ``Rz(z) @ Rx(x) @ Ry(y)`` (BVH ``ZXY`` order)."""
    return _rz(ang[..., 2]) @ _rx(ang[..., 0]) @ _ry(ang[..., 1])


def _to_euler(m):
    """Inverse of :func:`_euler` (x in [-pi/2, pi/2]); returns ``[..., (x, y, z)]``."""
    x = np.arcsin(np.clip(m[..., 2, 1], -1.0, 1.0))
    y = np.arctan2(-m[..., 2, 0], m[..., 2, 2])
    z = np.arctan2(-m[..., 0, 1], m[..., 1, 1])
    return np.stack([x, y, z], -1)


def _matrix_to_expmap(m):
    """Rotation matrices -> exponential maps with angle in [0, pi] (via quaternions)."""
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    w = 0.5 * np.sqrt(np.maximum(1.0 + tr, 1e-12))
    # Gait rotations stay far below pi (trace > -1), so the w-pivot formula is well conditioned.
    v = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    ) / (4.0 * w[..., None])
    n = np.linalg.norm(v, axis=-1)
    ang = 2.0 * np.arctan2(n, w)
    scale = np.where(n > 1e-12, ang / np.maximum(n, 1e-300), 2.0 / w)
    return v * scale[..., None]


# ------------------------------------------------------------------------------------------
# Gait curves
# ------------------------------------------------------------------------------------------

_K = 8  # harmonics of the fitted Fourier series


def _fit_fourier(keys):
    """Least-squares Fourier series (``_K`` harmonics) of a periodic piecewise-linear curve."""
    keys = np.asarray(keys, float)
    xp = np.concatenate([keys[:, 0], [keys[0, 0] + 100.0]]) / 100.0
    fp = np.concatenate([keys[:, 1], [keys[0, 1]]])
    u = np.linspace(0.0, 1.0, 400, endpoint=False)
    y = np.interp(u, xp, fp)
    basis = _fourier_basis(u)
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return coef


def _fourier_basis(u):
    k = np.arange(1, _K + 1)
    ang = 2.0 * np.pi * np.asarray(u)[..., None] * k
    return np.concatenate([np.ones(np.shape(u) + (1,)), np.cos(ang), np.sin(ang)], -1)


# Template gait phase u in percent of the cycle (0 = heel strike, toe off at 60).
# Hip flexion (thigh relative to pelvis, degrees) at slow / normal / fast walking.
_HIP_KEYS = {
    "slow": [(0, 25), (10, 23), (20, 16), (30, 8), (40, 1), (50, -5), (56, -7), (62, -3),
             (68, 5), (75, 15), (82, 23), (88, 27), (94, 27), (100 - 1e-3, 25.2)],
    "normal": [(0, 30), (10, 28), (20, 20), (30, 10), (40, 1), (50, -8), (56, -11), (62, -6),
               (68, 5), (75, 18), (82, 28), (88, 33), (94, 33), (100 - 1e-3, 30.2)],
    "fast": [(0, 36), (10, 34), (20, 25), (30, 13), (40, 1), (50, -11), (56, -15), (62, -9),
             (68, 5), (75, 21), (82, 33), (88, 39), (94, 39), (100 - 1e-3, 36.2)],
}
# Knee flexion (degrees): loading-response bump and peak swing flexion grow with speed.
_KNEE_KEYS = {
    "slow": [(0, 3), (6, 7), (13, 10), (22, 8), (32, 5), (42, 4), (50, 9), (56, 20), (60, 30),
             (66, 46), (72, 56), (76, 56), (82, 46), (88, 28), (94, 10)],
    "normal": [(0, 4), (6, 12), (13, 18), (22, 14), (32, 7), (42, 5), (50, 12), (56, 26),
               (60, 37), (66, 53), (71, 62), (75, 62), (82, 48), (88, 28), (94, 9)],
    "fast": [(0, 6), (6, 18), (13, 25), (22, 20), (32, 10), (42, 7), (50, 16), (56, 31),
             (60, 42), (66, 58), (71, 68), (75, 68), (82, 52), (88, 30), (94, 10)],
}
# Ankle plantarflexion (+) in swing (local angle, degrees; only 60-100 % is used).
_ANKLE_SWING_KEYS = [(0, 0), (60, 14), (66, 8), (72, -2), (80, -8), (90, -6), (97, -2)]

_HIP_C = {k: _fit_fourier(v) for k, v in _HIP_KEYS.items()}
_KNEE_C = {k: _fit_fourier(v) for k, v in _KNEE_KEYS.items()}
_ANKLE_SWING_C = _fit_fourier(_ANKLE_SWING_KEYS)


def _quad(sigma, slow, normal, fast):
    """Quadratic through (-1, slow), (0, normal), (1, fast) evaluated at ``sigma``."""
    slow, normal, fast = (np.asarray(x, float) for x in (slow, normal, fast))
    return normal + 0.5 * sigma * (fast - slow) + 0.5 * sigma**2 * (fast + slow - 2 * normal)


def _warp(phi, stance):
    """Smooth monotone periodic warp of the true phase onto the template phase (toe off -> 0.6)."""
    s2 = math.sin(2 * math.pi * stance)
    alpha = 2 * math.pi * (0.6 - stance) / s2
    return phi + alpha * np.sin(2 * np.pi * phi) / (2 * np.pi)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# ------------------------------------------------------------------------------------------
# Subjects
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticSubject:
    """One synthetic walker: body, preferred speeds and personal style parameters.

    Speeds are those the subject *aims* at (the walks' measured speeds differ a little, since
    stride length comes out of the joint angles); ``speed_bias`` shifts the subject's speed
    parameter ``sigma`` (a brisk walker uses more hip range at every instruction).
    """

    name: str
    height: float
    leg: float
    arm: float
    trunk: float
    shoulder_width: float
    hip_width: float
    foot: float
    speed_bias: float  # added to sigma of every style
    style_spread: float  # how differently slow / fast are from normal (x sigma)
    cadence_factor: float
    stance_bias: float  # added to the stance fraction
    hip_gain: float
    knee_gain: float
    arm_gain: float
    elbow_gain: float
    pelvis_gain: float
    lean: float  # degrees of extra trunk lean
    pelvic_tilt: float  # degrees
    arm_abduction: float  # degrees
    toe_out: float  # degrees
    hip_adduction: float  # degrees, mean in stance
    seed: tuple[int, ...] = field(repr=False, default=())
    harmonics: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0,)))

    def skeleton(self) -> Skeleton:
        """This subject's :func:`synthetic_skeleton`."""
        return synthetic_skeleton(
            self.height, leg=self.leg, arm=self.arm, trunk=self.trunk,
            shoulder_width=self.shoulder_width, hip_width=self.hip_width, foot=self.foot,
        )

    def attrs(self) -> dict:
        """Scalar parameters (for a database take's attributes)."""
        out = {}
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            if isinstance(v, (int, float, str)):
                out["subject_" + k] = v
        return out


_N_HARM = 24  # per-subject harmonic perturbations (channels x 2 harmonics x cos/sin)


def _seed_from_key(key) -> tuple[int, ...]:
    """A tuple of ints from a JAX key (typed or raw uint32), to seed numpy."""
    import jax

    try:
        data = jax.random.key_data(key)
    except (TypeError, ValueError):
        data = key
    arr = np.asarray(data).astype(np.uint64).ravel()
    if arr.size == 0:
        raise ConfigurationError("key must be a JAX PRNG key, e.g. jax.random.key(0)")
    return tuple(int(x) for x in arr)


def _rng(seed: tuple[int, ...], *extra: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(list(seed) + [int(e) for e in extra]))


def _subject_from_seed(seed: tuple[int, ...], index: int) -> SyntheticSubject:
    r = _rng(seed, 1, index)
    height = float(np.clip(r.normal(1.74, 0.09), 1.55, 1.95))

    def f(sd):
        return float(np.exp(r.normal(0.0, sd)))

    return SyntheticSubject(
        name=f"s{index + 1:02d}",
        height=height,
        leg=f(0.025), arm=f(0.025), trunk=f(0.02), shoulder_width=f(0.04),
        hip_width=f(0.05), foot=f(0.03),
        speed_bias=float(np.clip(r.normal(0.0, 0.12), -0.25, 0.25)),
        style_spread=float(np.clip(r.normal(1.0, 0.08), 0.8, 1.2)),
        cadence_factor=f(0.04),
        stance_bias=float(np.clip(r.normal(0.0, 0.008), -0.015, 0.015)),
        hip_gain=f(0.05), knee_gain=f(0.05), arm_gain=f(0.2), elbow_gain=f(0.2),
        pelvis_gain=f(0.2),
        lean=float(r.normal(0.0, 2.0)),
        pelvic_tilt=float(r.normal(8.0, 2.5)),
        arm_abduction=float(r.normal(7.0, 2.0)),
        toe_out=float(r.normal(6.0, 2.5)),
        hip_adduction=float(r.normal(0.0, 1.0)),
        seed=tuple(seed) + (index,),
        harmonics=r.normal(0.0, 1.0, _N_HARM),
    )


def synthetic_subject(index: int = 0, *, key) -> SyntheticSubject:
    """Draw the synthetic subject number ``index`` (same key and index -> same subject).

    Height ~ N(1.74, 0.09) m clipped to [1.55, 1.95]; segment groups scaled by a few percent;
    personal gains, posture offsets and harmonic perturbations of the joint curves.

    **Arguments:**

    - `index`: subject number (0-based); subjects of one key are independent of each other and
      of how many are drawn.
    - `key`: a JAX PRNG key.

    **Returns:** a :class:`SyntheticSubject`.

    ```python
    subject = jaxgait.synthetic_subject(3, key=jax.random.key(0))
    ```
    """
    return _subject_from_seed(_seed_from_key(key), int(index))


# ------------------------------------------------------------------------------------------
# One take
# ------------------------------------------------------------------------------------------


@dataclass
class _Take:
    motion: Motion
    boundaries: np.ndarray
    labels: tuple[str, ...]
    contacts: np.ndarray
    attrs: dict


def _style_sigma(style: str, subject: SyntheticSubject) -> float:
    if style not in SYNTHETIC_STYLES:
        raise ConfigurationError(
            f"unknown synthetic style {style!r}; use one of {tuple(SYNTHETIC_STYLES)}"
        )
    return SYNTHETIC_STYLES[style] * subject.style_spread + subject.speed_bias


def _make_take(subject: SyntheticSubject, style: str, fps: float, n_steps: int | None,
               rng: np.random.Generator) -> _Take:
    skel = subject.skeleton()
    sigma = float(np.clip(_style_sigma(style, subject) + rng.normal(0.0, 0.02), -1.5, 1.5))
    h = subject.height
    leg_len = (_THIGH + _SHANK) * subject.leg * h + _ANKLE_H * h * subject.foot
    # Cadence: steps/s ~ (v / v0)^0.45 at fixed leg length; between subjects ~ sqrt(g / leg).
    v_rel = 1.0 + 0.33 * sigma  # 0.67 slow, 1 normal, 1.33 fast (relative speed)
    step_freq = 1.86 * v_rel**0.5 * math.sqrt(0.92 / leg_len) * subject.cadence_factor
    step_freq *= 1.0 + rng.normal(0.0, 0.006)
    stride_t = 2.0 / step_freq
    stance = float(_quad(sigma, 0.635, 0.61, 0.585)) + subject.stance_bias
    if n_steps is None:
        n_steps = int(rng.integers(7, 10))
    if n_steps < 3:
        raise ConfigurationError(f"n_steps must be >= 3 (start, cyclic, stop), got {n_steps}")
    first = int(rng.integers(0, 2))  # 0: left foot swings first
    # --- gait clock s(t) (steps), amplitude a(t) ---------------------------------------------
    # Standing until t_go; ds/dt ramps from 0 to `rate` over `ramp` s (a slower first step);
    # from s = n - 0.15 the clock eases out (quadratic, C1) to rest at s = n + 0.08, so the
    # closing foot still lands at about half the walking rate (it does not hover).
    t_go = float(rng.uniform(0.4, 0.8))
    rate = 2.0 / stride_t  # steps per second
    n = n_steps
    ramp = 0.3
    s1, span = n - 0.15, 0.23
    t1 = t_go + ramp / 2 + s1 / rate
    dur = 2.0 * span / rate
    n_frames = int(math.ceil((t1 + dur + float(rng.uniform(0.5, 0.8))) * fps))
    t = np.arange(n_frames) / fps
    tau = np.clip(t - t_go, 0.0, None)
    s_lin = np.where(tau < ramp, rate * tau**2 / (2 * ramp), rate * (tau - ramp / 2))
    uu = np.clip((t - t1) / dur, 0.0, 1.0)
    s = np.where(t < t1, s_lin, s1 + span * (1.0 - (1.0 - uu) ** 2))
    a = _smoothstep(s / 1.2) * (1.0 - _smoothstep((s - (n - 1.35)) / 1.43))
    # the legs keep their gait amplitude longer: the closing step is still a real swing
    a_leg = _smoothstep(s / _A_START) * (1.0 - _smoothstep((s - (n - 0.6)) / 0.7))

    # heel strikes: first frame with s >= k
    hs = np.array([int(np.argmax(s >= k)) for k in range(1, n + 1)])
    if np.any(np.diff(hs) < 2) or hs[-1] <= 0:
        raise ConfigurationError("fps too low for the synthetic walker (steps of < 2 frames)")
    feet_first = (first, 1 - first)  # (foot striking at odd k, foot striking at even k)
    strike_foot = np.array([feet_first[(k - 1) % 2] for k in range(1, n + 1)])
    # leg phases (cycles): the foot striking at odd k has phase s/2 + 1/2, the other s/2
    phase = np.zeros((2, n_frames))
    phase[feet_first[0]] = s / 2 + 0.5
    phase[feet_first[1]] = s / 2
    # take-to-take variability of phase offsets: none (keeps strikes on integer s)
    u = np.stack([_warp(np.mod(phase[i], 1.0), stance) for i in range(2)])  # template phase

    # --- joint angles (degrees), left-side conventions, right mirrored ----------------------
    take_noise = rng.normal(0.0, 1.0, 16)
    ang = np.zeros((n_frames, 18, 3))
    harm = subject.harmonics
    sub_h = lambda i, uu_, amp: amp * (harm[2 * i] * np.cos(2 * np.pi * uu_ + harm[2 * i + 1])
                                       + 0.5 * harm[(2 * i + 5) % _N_HARM]
                                       * np.cos(4 * np.pi * uu_ + harm[(2 * i + 7) % _N_HARM]))
    # leg-curve shapes follow the speed parameter inside the fitted range only (the quadratic
    # blend would exaggerate them beyond it); speed itself keeps the whole sigma
    shape = float(np.clip(sigma, -1.1, 1.1))
    hip_c = _quad(shape, _HIP_C["slow"], _HIP_C["normal"], _HIP_C["fast"])
    knee_c = _quad(shape, _KNEE_C["slow"], _KNEE_C["normal"], _KNEE_C["fast"])
    tilt = subject.pelvic_tilt + float(_quad(sigma, -0.5, 0.0, 1.0)) + 0.5 * take_noise[0]
    lean = float(_quad(sigma, 1.0, 3.0, 7.0)) + subject.lean + 0.5 * take_noise[1]
    stand = {"tilt": subject.pelvic_tilt - 1.0, "lean": 1.0 + subject.lean}
    pel_rot_a = float(_quad(sigma, 3.0, 5.0, 7.5)) * subject.pelvis_gain
    pel_obl_a = float(_quad(sigma, 2.5, 4.0, 5.5)) * subject.pelvis_gain
    arm_a = float(_quad(sigma, 7.0, 15.0, 26.0)) * subject.arm_gain * (1 + 0.05 * take_noise[2])
    arm_m = float(_quad(sigma, -2.0, -4.0, -7.0))
    elb_m = float(_quad(sigma, 14.0, 20.0, 34.0)) * subject.elbow_gain
    elb_a = float(_quad(sigma, 4.0, 8.0, 14.0)) * subject.elbow_gain

    swing_curves = np.zeros((2, n_frames, 4))  # hip (x, y, z), knee x; degrees

    def stand_blend(gait, standing, amp=a):
        return standing + amp * (gait - standing)

    for side in range(2):
        name = _SIDES[side]
        mir = 1.0 if side == 0 else -1.0  # mirror y and z for the right side
        ui = u[side]
        basis = _fourier_basis(ui)
        hip = subject.hip_gain * (basis @ hip_c - 10.0) + 10.0 + sub_h(0, ui, 1.2)
        hip += 0.4 * take_noise[3 + side]
        knee = subject.knee_gain * (basis @ knee_c) + sub_h(1, ui, 1.0)
        knee = np.maximum(knee, 1.0)
        hip_std = tilt + 0.0  # standing: thigh vertical
        jl = _J[name + "UpLeg"]
        ang[:, jl, 0] = -stand_blend(hip, stand["tilt"], a_leg)
        # hip adduction in stance (loading response), abduction in swing
        abd = -(subject.hip_adduction + 1.5) - 4.0 * np.cos(2 * np.pi * (ui - 0.15)) * (
            1.0 + 0.2 * sigma) + sub_h(2, ui, 0.5)
        ang[:, jl, 2] = mir * stand_blend(abd, -1.0 - subject.hip_adduction, a_leg)
        hip_rot = -2.0 + 4.0 * np.cos(2 * np.pi * (ui - 0.1)) + sub_h(3, ui, 0.5)
        ang[:, jl, 1] = mir * stand_blend(hip_rot, -2.0)
        ang[:, _J[name + "Leg"], 0] = stand_blend(knee, 2.0, a_leg)
        # a swinging leg always makes a full swing (clearance), whatever the step's length
        swing_curves[side] = np.stack([-hip, mir * hip_rot, mir * abd, knee], -1)
        # arms: the left arm swings forward with the right leg (phase of the other leg)
        uo = np.mod(phase[1 - side] + 0.03, 1.0)
        flex = arm_m + arm_a * np.cos(2 * np.pi * uo) + sub_h(4 + side, uo, 0.8)
        ja = _J[name + "Arm"]
        ang[:, ja, 0] = -stand_blend(flex, 0.0)
        ang[:, ja, 2] = mir * (subject.arm_abduction + a * (1.0 + 0.05 * arm_a * np.cos(
            2 * np.pi * uo + 1.0)))
        ang[:, ja, 1] = mir * (5.0 + sub_h(6, uo, 1.0) * a)
        elb = elb_m + elb_a * np.cos(2 * np.pi * (uo - 0.06)) + sub_h(7, uo, 0.8)
        ang[:, _J[name + "ForeArm"], 0] = -stand_blend(elb, 10.0)
        js = _J[name + "Shoulder"]
        ang[:, js, 2] = mir * (0.4 * arm_a / 15 * np.cos(4 * np.pi * uo) * a)
        ang[:, js, 1] = mir * (-0.1 * arm_a * np.cos(2 * np.pi * uo) * a)
        _ = hip_std
    left_phi = phase[0]
    # pelvis (root, world): tilt, obliquity (swing side drops), rotation (swing side forward)
    ul = np.mod(left_phi, 1.0)
    pel_tilt = tilt + 1.2 * np.cos(4 * np.pi * (ul - 0.1))
    ang[:, 0, 0] = stand_blend(pel_tilt, stand["tilt"])
    ang[:, 0, 2] = a * (pel_obl_a * np.cos(2 * np.pi * (ul - 0.15)) + sub_h(8, ul, 0.4))
    pel_yaw = -pel_rot_a * np.cos(2 * np.pi * (ul - 0.02)) + sub_h(9, ul, 0.5)
    ang[:, 0, 1] = a * pel_yaw
    # trunk: lean forward (more with speed), counter-rotation, lateral balance
    ang[:, 1, 0] = stand_blend(lean - pel_tilt + 1.0 * np.cos(4 * np.pi * (ul - 0.2)),
                               stand["lean"] - stand["tilt"])
    ang[:, 1, 1] = a * (-1.5 * pel_yaw + sub_h(10, ul, 0.5))
    ang[:, 1, 2] = -0.6 * ang[:, 0, 2]
    ang[:, 2, 0] = -0.4 * (ang[:, 1, 0] + ang[:, 0, 0]) + 0.5 * take_noise[5]
    ang[:, 2, 1] = a * (0.3 * pel_yaw)
    ang[:, 3, 0] = -0.4 * (ang[:, 1, 0] + ang[:, 0, 0]) + sub_h(11, ul, 0.5) * a + 2.0
    ang[:, 3, 1] = a * (0.2 * pel_yaw)
    ang *= _DEG

    # --- legs: footprints, prescribed root path, analytic leg IK ----------------------------
    swing_ankle = (_fourier_basis(np.stack(u)) @ _ANKLE_SWING_C) * _DEG  # (2, T) radians
    feet = _FootDesign(
        u_ff=float(_quad(shape, 0.10, 0.08, 0.065)),
        u_ho=float(_quad(shape, 0.35, 0.29, 0.23)),
        p_to=min(float(_quad(shape, 46.0, 52.0, 58.0)) * _PTO, 64.0) * _DEG,
        land=float(_quad(shape, 10.0, 14.0, 18.0)) * _DEG,
        toe_out=subject.toe_out * _DEG,
    )
    contact = np.mod(u, 1.0) < 0.6
    # standing at both ends: both feet down before the first toe off and after the last strike
    for side in range(2):
        swing_idx = np.flatnonzero(~contact[side])
        contact[side, : swing_idx[0]] = True
        contact[side, hs[strike_foot == side][-1]:] = True
    # step length from the target speed: v = step length x step frequency, so that stride
    # length grows ~ v ** 0.55 and cadence ~ v ** 0.45 (Grieve & Gear 1966)
    speed_target = 1.30 * v_rel * math.sqrt(leg_len / 0.92) * subject.cadence_factor
    step_len = speed_target / step_freq * (1.0 + rng.normal(0.0, 0.005))
    sway = float(_quad(sigma, 0.028, 0.022, 0.017)) * subject.pelvis_gain**0.5
    motion_root, ang = _solve_legs(skel, ang, swing_curves * _DEG, a_leg, s, u, contact, hs,
                                   strike_foot, swing_ankle, feet, step_len, sway, rng)
    # exp maps, root starting at the origin of the ground plane
    rot = _matrix_to_expmap(_euler(ang))
    root = motion_root - np.array([motion_root[0, 0], 0.0, motion_root[0, 2]])
    motion = Motion(skel, fps, root, rot)
    boundaries = np.concatenate([[0], hs[:-1], [n_frames]]).astype(np.int64)
    names = ("left", "right")
    labels = tuple(
        ("start_" if i == 0 else "stop_" if i == n - 1 else "") + names[strike_foot[i]]
        for i in range(n)
    )
    # speed over the steady part (between the 2nd and the second-to-last strike); a 3-step
    # walk has no such part (they are the same strike): from its first to its last strike
    i0, i1 = (hs[1], hs[-2]) if hs[-2] > hs[1] else (hs[0], hs[-1])
    speed = float(np.linalg.norm(root[i1, [0, 2]] - root[i0, [0, 2]]) / ((i1 - i0) / fps))
    attrs = dict(subject.attrs())
    attrs.update(
        sigma=sigma, step_frequency=step_freq, stance_fraction=stance, speed=speed,
        generator="jaxgait.synthetic",
    )
    return _Take(motion, boundaries, labels, contact.T.copy(), attrs)


def _leg_chain(skel, side):
    name = _SIDES[side]
    j_hip = _J[name + "UpLeg"]
    return j_hip, j_hip + 1, j_hip + 2, j_hip + 3


@dataclass(frozen=True)
class _FootDesign:
    """Stance-foot pitch profile (Perry's rockers), in template phase ``u`` (toe off at 0.6)."""

    u_ff: float  # foot flat (end of the heel rocker)
    u_ho: float  # heel off (start of the forefoot rocker)
    p_to: float  # foot pitch at toe off (heel up), radians
    land: float  # foot pitch at heel strike (toes up), radians
    toe_out: float  # foot progression angle, radians

    def pitch(self, u, a):
        """World pitch of the foot about its own X axis (> 0: heel up, < 0: toes up)."""
        uu = np.mod(u, 1.0)
        rock = -self.land * (1.0 - np.clip(uu / self.u_ff, 0.0, 1.0)) ** 2
        rise = self.p_to * (np.clip((uu - self.u_ho) / (0.6 - self.u_ho), 0.0, 1.0)) ** _RISE
        # swing frames get the landing pose: the "virtual" stance of the coming footprint
        return a * np.where(uu >= 0.6, -self.land, np.where(uu < self.u_ff, rock, rise))


def _hermite(c0, m0, c1, m1, tau):
    """Cubic Hermite on ``tau`` in [0, 1] with values ``c0, c1`` and slopes ``m0, m1``."""
    t2, t3 = tau * tau, tau * tau * tau
    return ((2 * t3 - 3 * t2 + 1) * c0 + (t3 - 2 * t2 + tau) * m0 + (-2 * t3 + 3 * t2) * c1
            + (t3 - t2) * m1)


def _root_progress(s, n):
    """Forward pelvis progress in step lengths: 0 standing, ``s - 1/2`` walking, ``n - 1`` at
    the end; its derivative in ``s`` is a smoothstep up over the first step and down over the
    last, so the pelvis accelerates and decelerates smoothly (C1 in the clock)."""

    def g(x):  # integral of the smoothstep
        return x**3 - 0.5 * x**4

    c0 = np.clip(s, 0.0, 1.0)
    cn = np.clip(s - (n - 1), 0.0, 1.0)
    return g(c0) + np.clip(s - 1.0, 0.0, n - 2.0) + cn - g(cn)


# Tuning of the leg solver (fractions): how far (in step lengths) the walking pelvis leads the
# midpoint of the footprints; how much of the unloading foot's heel rise follows from its knee
# curve (the rest is the prescribed rocker profile); the part of a swing over which the toe-off
# mismatch between the stance solution and the swing curves decays.
_LEAD = 0.04
_FOLLOW = 0.15
_SPLIT = 0.45
_PTO = 1.15
_RISE = 1.3
_A_START = 1.2
_DELTA = 0.13
_DORSI = 16.0  # degrees of ankle dorsiflexion at which the heel must rise


def _solve_legs(skel, ang, swing_curves, a, s, u, contact, hs, strike_foot, swing_ankle, feet,
                step_len, sway, rng):
    """Root path and leg angles: stance legs by analytic IK, swing legs by the curves.

    The root (pelvis) moves along +Z at ``step_len`` per step of the clock, sways laterally
    towards the stance foot and has the height at which the weight-bearing leg has its knee
    curve's flexion. Every stance foot has a fixed footprint; its world orientation is the
    rocker profile of ``feet`` pivoting about the heel (landing) or the toe joint (heel rise),
    so the ankle position is known, and hip and knee follow from two-link IK in the plane
    given by the hip's rotation curve. Swing legs play the Fourier curves plus a cubic
    Hermite correction that meets the stance solutions at toe off and heel strike in value
    and rate (C1), so the landing foot arrives exactly on its footprint.
    """
    n_frames = ang.shape[0]
    n = len(hs)
    offs = skel.offsets
    heel = _heel(skel)
    toe_joint = offs[_J["LeftToe"]].copy()
    ankle_h = -heel[1]
    jh0 = _J["LeftUpLeg"]
    thigh, shank = -offs[jh0 + 1, 1], -offs[jh0 + 2, 1]
    local = _euler(ang)
    r_pel = local[:, 0]
    side_sign = np.array([1.0, -1.0])  # left = +X
    # --- root path --------------------------------------------------------------------------
    stance_b = 1 - strike_foot[0]  # stance foot of the first step
    root = np.zeros((n_frames, 3))
    # walking, the pelvis leads the midpoint of the feet a little (the leading shank is near
    # vertical at heel strike, the trailing foot is on its toes)
    root[:, 2] = step_len * (_root_progress(s, n) + _LEAD * a)
    root[:, 0] = a * sway * side_sign[stance_b] * np.sin(np.pi * s)
    # --- footprints (flat-foot ankle positions), per foot and frame ---------------------------
    half_width = 0.75 * abs(offs[_J["LeftUpLeg"], 0])
    prints = np.zeros((2, n + 1, 3))  # footprint 0: standing; k: strike k of the foot
    prints[:, :, 1] = ankle_h
    for f in range(2):
        prints[f, :, 0] = side_sign[f] * half_width
    strike_z = step_len * np.minimum(np.arange(1, n + 1), n - 1.0)
    strike_z = strike_z + rng.normal(0.0, 0.004, n) * (np.arange(1, n + 1) < n - 1)
    flat_ankle = np.zeros((2, n_frames, 3))
    for f in range(2):
        ks = np.flatnonzero(strike_foot == f)  # strike indices (0-based) of this foot
        pts = np.concatenate([prints[f, :1], np.column_stack(
            [prints[f, ks + 1, 0], prints[f, ks + 1, 1], strike_z[ks]])])
        # footprint in use at each frame: the last strike at or before it (the next one in
        # swing, so that swing frames carry the coming landing as a virtual stance)
        idx = np.searchsorted(hs[ks], np.arange(n_frames), side="right")
        swing = ~contact[f]
        idx = np.where(swing, np.minimum(idx + 1, len(ks)), idx)
        flat_ankle[f] = pts[idx]
    # --- stance feet: orientation and ankle positions ----------------------------------------
    # the feet roll at full amplitude from the first step on (no flat-footed first stance)
    a_pitch = _smoothstep(s / 0.5) * (a > 0) * np.where(s > 1.0, a, 1.0)
    pitch = feet.pitch(u, a_pitch[None])  # (2, T)
    r_flat = np.stack([_ry(np.full(n_frames, side_sign[f] * feet.toe_out)) for f in range(2)])
    r_foot = r_flat @ _rx(pitch)
    pivot = np.where((pitch < 0)[..., None], heel, toe_joint)  # (2, T, 3)
    ankle = flat_ankle + np.einsum("ftab,ftb->fta", r_flat - r_foot, pivot)
    # --- root height: the weight-bearing leg has its knee curve's flexion -----------------------
    hip_off = np.einsum("tab,fb->fta", r_pel, offs[[jh0, jh0 + 4]])
    knee_curve = np.maximum(ang[:, [jh0 + 1, jh0 + 5], 0].T, 2.0 * _DEG)  # (2, T)

    def hip_height(ankle_pos, knee_angle):
        """Root height at which a leg with this ankle position has this knee flexion."""
        reach = np.sqrt(thigh**2 + shank**2 + 2 * thigh * shank * np.cos(knee_angle))
        horiz = root[None, :, [0, 2]] + hip_off[..., [0, 2]] - ankle_pos[..., [0, 2]]
        h2 = np.sum(horiz**2, -1)
        vert = np.sqrt(np.maximum(reach**2 - h2, (0.5 * reach) ** 2))
        return ankle_pos[..., 1] + vert - hip_off[..., 1]

    # swing frames (virtual stance on the coming footprint) use the knee flexion of the landing
    ar = np.where(contact, np.arange(n_frames)[None], n_frames - 1)
    next_contact = np.minimum.accumulate(ar[:, ::-1], axis=1)[:, ::-1]
    knee_curve = np.where(contact, knee_curve, np.take_along_axis(knee_curve, next_contact, 1))
    delta = _DELTA
    uu = np.mod(u, 1.0)
    # true gait phase of each leg (heel strikes of the other leg at exactly 1/2)
    true_phase = s[None] / 2 + 0.5 * (np.arange(2) == strike_foot[0])[:, None]
    v = np.mod(true_phase + 2 * delta, 1.0)  # the landing leg takes the weight by its strike
    weight = _smoothstep(v / (2 * delta)) - _smoothstep((v - 0.5) / (2 * delta))
    # a swing leg's "virtual" height is the one it will have at its coming heel strike, so the
    # pelvis descends smoothly to where the landing leg reaches its footprint
    height = hip_height(ankle, knee_curve)
    height = np.where(contact, height, np.take_along_axis(height, next_contact, 1))
    height = np.sum(weight * height, 0)
    root[:, 1] = height
    hip_w = root[None] + hip_off
    # --- pre-swing: the heel rise follows from the knee curve ---------------------------------
    # From late stance on, the unloading leg keeps its knee curve's flexion and the foot pivots
    # about the toe joint to wherever that puts the ankle (the heel rises as the knee flexes):
    # |hip - (mtp + R_flat Rx(p) q)| = reach  <=>  P cos p + Q sin p = K, solved for p.
    mtp = flat_ankle + np.einsum("ftab,b->fta", r_flat, toe_joint)
    h_loc = np.einsum("ftba,ftb->fta", r_flat, hip_w - mtp)  # hip in the flat-foot frame
    q = -toe_joint
    reach = np.sqrt(thigh**2 + shank**2 + 2 * thigh * shank * np.cos(knee_curve))
    kk = 0.5 * (np.sum(h_loc**2, -1) + q @ q - reach**2)
    pp = h_loc[..., 1] * q[1] + h_loc[..., 2] * q[2]
    qq = h_loc[..., 2] * q[1] - h_loc[..., 1] * q[2]
    phi = np.arctan2(qq, pp)
    acos = np.arccos(np.clip(kk / np.hypot(pp, qq), -1.0, 1.0))
    sol = np.stack([phi - acos, phi + acos])
    sol = np.mod(sol + np.pi, 2 * np.pi) - np.pi
    solved = np.where(np.abs(sol[0] - pitch) < np.abs(sol[1] - pitch), sol[0], sol[1])
    solved = 0.5 * (solved + np.sqrt(solved**2 + (2.0 * _DEG) ** 2)) - 1.0 * _DEG  # >= ~0
    late = (np.mod(true_phase, 1.0) >= 0.5 - 2 * delta - 0.01) & (uu < 0.6) & contact
    follow = (1.0 - weight) * _FOLLOW
    pitch = np.where(late, (1.0 - follow) * pitch + follow * a_pitch[None] * solved, pitch)
    r_foot = r_flat @ _rx(pitch)
    pivot = np.where((pitch < 0)[..., None], heel, toe_joint)
    ankle = flat_ankle + np.einsum("ftab,ftb->fta", r_flat - r_foot, pivot)
    # --- analytic two-link IK of both legs at every frame ------------------------------------
    hip_rot = ang[:, [jh0, jh0 + 4], 1].T  # hip internal rotation curves
    hint = np.einsum("tab,ftb->fta", r_pel, _ry(hip_rot)[..., :, 2])

    def two_link(ankle, r_foot):
        """Knee flexion, hip and ankle Euler angles placing the ankle at ``ankle``."""
        e = ankle - hip_w
        d = np.linalg.norm(e, axis=-1)
        knee = np.arccos(np.clip((d**2 - thigh**2 - shank**2) / (2 * thigh * shank), -1, 1))
        beta = np.arccos(np.clip((thigh**2 + d**2 - shank**2) / (2 * thigh * d), -1.0, 1.0))
        dhat = e / d[..., None]
        nrm = hint - np.sum(hint * dhat, -1, keepdims=True) * dhat
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        t_dir = np.cos(beta)[..., None] * dhat + np.sin(beta)[..., None] * nrm
        z_ax = -np.sin(beta)[..., None] * dhat + np.cos(beta)[..., None] * nrm
        y_ax = -t_dir
        r_thigh = np.stack([np.cross(y_ax, z_ax), y_ax, z_ax], -1)
        r_shank = r_thigh @ _rx(knee)
        hip_ik = _to_euler(np.swapaxes(r_pel, -1, -2)[None] @ r_thigh)  # (2, T, 3)
        return knee, hip_ik, _to_euler(np.swapaxes(r_shank, -1, -2) @ r_foot)

    knee, hip_ik, ankle_ik = two_link(ankle, r_foot)
    # The heel comes off the ground when the ankle reaches its dorsiflexion limit: wherever
    # the flat / rising foot would need more than `_DORSI` degrees, raise the heel (about the
    # toe joint) by the excess (a soft maximum: smooth in time).
    excess = -_DORSI * _DEG - ankle_ik[..., 0]
    soft = 1.5 * _DEG
    raise_by = soft * np.logaddexp(0.0, excess / soft)
    rolling = contact & (uu >= feet.u_ff) & (uu < 0.6)
    pitch = np.where(rolling, pitch + raise_by, pitch)
    r_foot = r_flat @ _rx(pitch)
    pivot = np.where((pitch < 0)[..., None], heel, toe_joint)
    ankle = flat_ankle + np.einsum("ftab,ftb->fta", r_flat - r_foot, pivot)
    knee, hip_ik, ankle_ik = two_link(ankle, r_foot)
    toe_ik = -np.maximum(pitch, 0.0)  # the toes stay flat on the ground in heel rise
    # --- assemble: stance = IK, swing = curves + C1 Hermite correction ------------------------
    for f in range(2):
        jh, jk, ja, jt = _leg_chain(skel, f)
        st = np.concatenate([hip_ik[f], knee[f][:, None], ankle_ik[f], toe_ik[f][:, None]], -1)
        sw = np.concatenate([swing_curves[f], swing_ankle[f][:, None],
                             np.zeros((n_frames, 3))], -1)
        out = np.where(contact[f][:, None], st, sw)
        c = contact[f].astype(int)
        offs_idx = np.flatnonzero(np.diff(c) == -1)  # last contact frame before a swing
        for i0 in offs_idx:
            i1 = i0 + 1 + int(np.argmax(contact[f, i0 + 1:]))
            gap = i1 - i0
            tau = (np.arange(i0 + 1, i1) - i0) / gap
            c0, c1 = st[i0] - sw[i0], st[i1] - sw[i1]
            m0 = ((st[i0] - st[i0 - 1]) - (sw[i0] - sw[i0 - 1])) * gap
            m0[7] = 0.0  # the toes: no overshoot into extension after toe off
            m1 = ((st[i1 + 1] - st[i1]) - (sw[i1 + 1] - sw[i1])) * gap
            # the toe-off mismatch decays over the first part of the swing, the landing one
            # builds up over the last part (value and rate matched at both ends)
            w0, w1 = _SPLIT, 1.0 - _SPLIT
            zero = np.zeros_like(c0)
            w_to = np.full(8, w0)
            w_to[7] = 0.8  # the toes extend longer (clearance just after toe off)
            tau_to = np.clip(tau[:, None] / w_to, 0, 1)
            out[i0 + 1:i1] += _hermite(c0, m0 * w_to, zero, zero, tau_to)
            out[i0 + 1:i1] += _hermite(zero, zero, c1, m1 * w1,
                                       np.clip((tau - w0) / w1, 0, 1)[:, None])
        ang[:, jh] = out[:, 0:3]
        ang[:, jk] = 0.0
        ang[:, jk, 0] = out[:, 3]
        ang[:, ja] = out[:, 4:7]
        ang[:, jt] = 0.0
        ang[:, jt, 0] = out[:, 7]
    # --- swing clearance: wherever a swinging foot would touch the floor, dorsiflex the ankle
    # (toe tip) or flex the hip (heel, just before landing) by the (soft) shortfall ---------------
    tip_off = skel.end_site_offsets[3]
    margin, width = 0.004, 0.003

    def shortfall(height):
        lift = width * np.logaddexp(0.0, (margin - height) / width) - width * math.log(2.0)
        return np.maximum(lift, 0.0)

    for _ in range(3):
        rw, pw = compose_transforms(skel.parents, _euler(ang), offs, root, np)
        for f in range(2):
            jh, _, ja, jt = _leg_chain(skel, f)
            tip = pw[:, jt] + np.einsum("tab,b->ta", rw[:, jt], tip_off)
            lever = np.maximum(np.linalg.norm((tip - pw[:, ja])[:, [0, 2]], axis=-1), 0.1)
            ang[:, ja, 0] -= np.where(contact[f], 0.0, shortfall(tip[:, 1]) / lever)
            heel_w = pw[:, ja] + np.einsum("tab,b->ta", rw[:, ja], heel)
            lever = np.maximum(np.linalg.norm((heel_w - pw[:, jh])[:, [0, 2]], axis=-1), 0.2)
            ang[:, jh, 0] -= np.where(contact[f], 0.0, shortfall(heel_w[:, 1]) / lever)
    return root, ang


def _check_fps(fps):
    fps = float(fps)
    if not (5.0 <= fps <= 1000.0):
        raise ConfigurationError(f"fps must be in [5, 1000], got {fps}")
    return fps


def synthetic_take(
    subject: SyntheticSubject | int = 0,
    style: str = "normal",
    *,
    take: int = 0,
    fps: float = 30.0,
    n_steps: int | None = None,
    key,
):
    """One synthetic walk (stand, start, cyclic steps, stop) and its true step segmentation.

    See the module docstring for the model. The same ``key``, subject, style and take number
    give the same walk.

    **Arguments:**

    - `subject`: a :class:`SyntheticSubject` or a subject index (drawn with ``key``).
    - `style`: ``"slow"``, ``"normal"`` or ``"fast"`` (:data:`SYNTHETIC_STYLES`).
    - `take`: take number (a different walk of the same subject and style).
    - `fps`: frames per second.
    - `n_steps`: number of steps including start and stop (>= 3); 7 to 9 at random if None.
    - `key`: a JAX PRNG key.

    **Returns:** ``(motion, steps)``: a :class:`jaxgait.Motion` (root starting at the origin,
    walking along +Z) and the true step segmentation (``boundaries`` ``(steps + 1,)``,
    ``labels``, ``contacts`` ``(frames, 2)`` [left, right]) as a ``StepSegmentation``.

    ```python
    motion, steps = jaxgait.synthetic_take(0, "fast", key=jax.random.key(0))
    ```
    """
    motion, steps, _ = _synthetic_take_with_attrs(subject, style, take=take, fps=fps,
                                                  n_steps=n_steps, key=key)
    return motion, steps


def _synthetic_take_with_attrs(subject, style, *, take, fps, n_steps, key, seed=None):
    seed = _seed_from_key(key) if seed is None else seed
    if not isinstance(subject, SyntheticSubject):
        subject = _subject_from_seed(seed, int(subject))
    fps = _check_fps(fps)
    _style_sigma(style, subject)  # validates the style name
    style_idx = list(SYNTHETIC_STYLES).index(style)
    rng = _rng(subject.seed or seed, 2, style_idx, int(take))
    tk = _make_take(subject, style, fps, n_steps, rng)
    return tk.motion, _segmentation(tk), tk.attrs


def _segmentation(tk: _Take):
    from ._steps import StepSegmentation

    return StepSegmentation(boundaries=tk.boundaries, labels=tk.labels, contacts=tk.contacts)


def synthetic_database(
    path: str | os.PathLike,
    *,
    n_subjects: int = 41,
    styles: tuple[str, ...] = ("slow", "normal", "fast"),
    takes_per_style: int = 3,
    fps: float = 30.0,
    key,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write a synthetic gait database shaped like the paper's eNTERFACE'08 set.

    ``n_subjects`` subjects (``s01``, ``s02``, ...) x ``styles`` x ``takes_per_style`` takes, each
    a walk from standing to standing with its true step segmentation; the subject's parameters
    and the take's measured speed (m/s, steady part) are stored as take attributes.

    **Arguments:**

    - `path`: the HDF5 file to write (atomically).
    - `n_subjects`, `styles`, `takes_per_style`: the database's shape (41 x slow / normal /
      fast x 3 like the paper by default).
    - `fps`: frames per second.
    - `key`: a JAX PRNG key (same key -> same database).
    - `overwrite`: replace an existing file.
    - `progress`: show a tqdm progress bar.

    **Returns:** the path written.

    ```python
    path = jaxgait.synthetic_database("walks.h5", key=jax.random.key(0))
    ```
    """
    from .._progress import progress_bar as tqdm
    from ..io.database import GaitDatabase

    if int(n_subjects) < 1 or int(takes_per_style) < 1:
        raise ConfigurationError("n_subjects and takes_per_style must be >= 1")
    for st in styles:
        if st not in SYNTHETIC_STYLES:
            raise ConfigurationError(
                f"unknown synthetic style {st!r}; use one of {tuple(SYNTHETIC_STYLES)}"
            )
    seed = _seed_from_key(key)
    fps = _check_fps(fps)
    path = Path(path)
    total = int(n_subjects) * len(styles) * int(takes_per_style)
    t0 = time.perf_counter()
    with GaitDatabase.create(path, overwrite=overwrite) as db:
        with tqdm(total=total, desc="synthetic walks", disable=not progress) as bar:
            for i in range(int(n_subjects)):
                subject = _subject_from_seed(seed, i)
                for st in styles:
                    for tk in range(int(takes_per_style)):
                        motion, steps, attrs = _synthetic_take_with_attrs(
                            subject, st, take=tk, fps=fps, n_steps=None, key=None, seed=seed
                        )
                        db.add_take(motion, steps, subject=subject.name, style=st, take=tk,
                                    attrs=attrs)
                        bar.update(1)
    _ = t0
    return path
