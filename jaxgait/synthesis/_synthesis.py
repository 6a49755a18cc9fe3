"""Synthesis of walks from a gait model (paper section 4): durations, MLPG, root trajectory.

A walk of ``n_steps`` steps reads ``start_<first>, <other>, <first>, ..., stop_<last>``: the
step models' 5-state chains are concatenated, every state gets a duration, the frame-level
sequence of Gaussian means and variances is built, ONE maximum-likelihood parameter generation
(MLPG) over the whole walk turns it into a smooth static trajectory (so steps join smoothly,
the deltas tie neighbouring frames together), the static features are the joints' exponential
maps, and the root's translation is rebuilt from the feet (:mod:`jaxgait.motion._root`).

Durations (:func:`state_durations`):

- ``"mean"`` (default): the duration pdf means.
- ``"rate"``: HTS's rate control ``d_s = m_s + rho * v_s`` with
  ``rho = (total_frames - sum m) / sum v``; ``speed_factor`` ``f`` sets
  ``total_frames = sum(m) / f`` (``f > 1`` is quicker).
- explicit: an array of ``steps * states`` durations.

Two paths share one jittable core, :func:`synthesize_arrays`:

- the **integer path** (default, for rendering): whole frames, rounded on the cumulative times
  (:func:`integer_durations`, at least one frame per state); frame ``t``
  belongs to state ``s`` when ``ends[s-1] <= t < ends[s]`` with ``ends = cumsum(d)``. The walk
  may be padded to a static ``n_frames`` (for jit and batches): frames past the walk's end are
  decoupled from it (every window row with a tap there gets precision zero), so padding never
  changes the walk, and hold the last pose.
- the **relaxed path** (``relaxed=True``, for gradients): continuous durations
  ``d = 1 + softplus(4 (d - 1)) / 4``, and soft state boundaries: frame ``t``'s responsibility
  for state ``s`` is
  ``r_ts = sigmoid((t + 1/2 - ends[s-1]) / tau) - sigmoid((t + 1/2 - ends[s]) / tau)``
  (the last state is open ended: the walker stands after the walk), and the frame-level mean and
  variance are ``sum_s r_ts mu_s`` and ``sum_s r_ts v_s``. With integer durations and
  ``tau -> 0`` it is the integer path; for ``tau > 0`` every output (poses, root, speed)
  is smooth in the durations and so in ``interp``. The default ``tau = 0.25`` frame keeps the
  relaxed speed within ~1% of the integer path's (soft boundaries blur poses and blend the two
  feet's velocities at a hand-over, which shortens strides: ``tau = 1`` loses ~9% of the speed
  of a slow walk) while its derivative stays well defined.

Variability: with a ``key``, state durations are drawn from their Gaussians (clipped at one
frame) and the trajectory is drawn from the trajectory model: MLPG is linear in the means, so
``mlpg(mu + sqrt(v) * z, v)`` with ``z ~ N(0, I)`` is a sample of ``N(c_bar, (W^T P W)^-1)``,
the trajectory HMM's distribution of static trajectories. Repeated steps then differ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._buckets import round_up, walk_frames
from .._types import Array, ArrayLike, Bool, DurationRule, FirstFoot, Float, Int, PRNGKeyArray
from ..errors import ConfigurationError, ShapeError
from ..hsmm._features import window_valid_mask
from ..hsmm._mlpg import mlpg
from ..model._model import GaitModel
from ..motion._kinematics import world_transforms_numpy
from ..motion._motion import Motion
from ..motion._root import (
    boundary_responsibilities,
    foot_joints,
    foot_points,
    root_trajectory,
    stance_foot_slip,
    stance_from_boundaries,
)
from ._contacts import (
    CONTACT_TOLERANCE,
    CONTACT_WEIGHT,
    CONTACT_WEIGHTS,
    contact_residuals,
    enforce_contacts,
)
from ._limits import JointLimits, apply_joint_limits

__all__ = [
    "walk_labels",
    "state_durations",
    "integer_durations",
    "synthesize_arrays",
    "synthesize",
    "SynthesisArrays",
    "SynthesizedWalk",
]

_SOFT_MIN_SHARPNESS = 4.0


# ----------------------------------------------------------------------------- labels
def walk_labels(
    n_steps: int,
    first_foot: FirstFoot = "left",
    step_names: Sequence[str] | None = None,
    trained_steps: Sequence[str] | None = None,
) -> np.ndarray:
    """Step-model indices of a walk: ``start_<first>``, alternating cyclic steps, ``stop_<last>``.

    ``walk_labels(4)`` is ``start_left, right, left, stop_right`` as indices into
    :data:`jaxgait.STEP_MODELS` (or ``step_names``); a step is named after its swinging foot.
    With ``trained_steps`` (a model's :attr:`GaitModel.trained_steps`) only trained step models
    are used: without a trained ``start_<first>`` the walk starts with the cyclic step
    ``<first>``, without a trained ``stop_<last>`` it ends with the cyclic step ``<last>``
    (e.g. a cyclic walk ``left, right, left, ...`` from data that starts and ends mid-walk).
    ``n_steps >= 2``.
    """
    from ..data._steps import STEP_MODELS

    names = tuple(step_names) if step_names is not None else STEP_MODELS
    if first_foot not in ("left", "right"):
        raise ConfigurationError(f"first_foot must be 'left' or 'right', got {first_foot!r}")
    if int(n_steps) != n_steps or n_steps < 2:
        raise ConfigurationError(f"n_steps must be an integer >= 2 (start + stop), got {n_steps}")
    trained = set(names if trained_steps is None else trained_steps)
    other = "right" if first_foot == "left" else "left"
    feet = [first_foot if i % 2 == 0 else other for i in range(int(n_steps))]
    missing = [f for f in set(feet[1:-1]) | {feet[0], feet[-1]} if f not in trained]
    if missing and trained_steps is not None:
        raise ShapeError(
            f"the model has no trained cyclic step model {sorted(missing)} (trained: "
            f"{sorted(trained)}); a walk needs the cyclic 'left' and 'right' steps"
        )
    start = f"start_{feet[0]}" if f"start_{feet[0]}" in trained else feet[0]
    stop = f"stop_{feet[-1]}" if f"stop_{feet[-1]}" in trained else feet[-1]
    seq = [start] + feet[1:-1] + [stop]
    try:
        return np.asarray([names.index(s) for s in seq], dtype=np.int32)
    except ValueError as e:
        raise ShapeError(f"the model's step names {names} lack a step of {seq}: {e}") from None


_SAID: set = set()


def model_walk_labels(model: GaitModel, n_steps: int, first_foot: FirstFoot = "left") -> np.ndarray:
    """:func:`walk_labels` with the model's trained step models (says once when it has to
    leave out the start or stop step)."""
    labels = walk_labels(n_steps, first_foot, model.step_names, model.trained_steps)
    names = [model.step_names[i] for i in labels]
    plain = not names[0].startswith("start_") or not names[-1].startswith("stop_")
    key = (model.trained_steps, names[0].startswith("start_"), names[-1].startswith("stop_"))
    if plain and key not in _SAID:
        _SAID.add(key)
        import warnings

        wanted = ([f"start_{names[0]}"] if not names[0].startswith("start_") else []) + (
            [f"stop_{names[-1]}"] if not names[-1].startswith("stop_") else [])
        hint = ""
        other = "right" if first_foot == "left" else "left"
        if f"start_{first_foot}" in wanted and f"start_{other}" in model.trained_steps:
            hint = f"; first_foot={other!r} starts with the trained start_{other}"
        warnings.warn(
            f"the model has no trained {' or '.join(wanted)} step model (trained: "
            f"{', '.join(model.trained_steps)}): synthesizing the walk {names[0]}, ..., "
            f"{names[-1]} from trained step models only{hint}",
            stacklevel=3,
        )
    return labels


def _swing_is_left(labels: Int[ArrayLike, " steps"], step_names: tuple[str, ...]) -> Array:
    table = jnp.asarray([n.endswith("left") for n in step_names])
    return table[jnp.asarray(labels)]


# -------------------------------------------------------------------------- durations
def state_durations(
    model: GaitModel,
    labels: Int[ArrayLike, " steps"],
    *,
    rule: DurationRule = "mean",
    total_frames: Float[ArrayLike, ""] | None = None,
    speed_factor: Float[ArrayLike, ""] | None = None,
) -> Float[Array, " states"]:
    """Continuous state durations (frames) of a walk's chain: pdf means, or HTS rate control.

    ``m_s`` is the mean of the duration pmf the model was trained with
    (:func:`duration_pmf_mean`: the Gaussian truncated to ``1 .. model.max_duration`` and
    discretised), which is the Gaussian's mean parameter only when the pdf sits well inside
    that support. ``rule="mean"``: ``d_s = m_s``. ``rule="rate"``: ``d_s = m_s + rho v_s`` with
    ``rho = (total_frames - sum_s m_s) / sum_s v_s``; ``speed_factor`` ``f`` gives
    ``total_frames = sum_s m_s / f``. Jit-able and differentiable; round with
    :func:`integer_durations` for the integer path.

    **Arguments:**

    - `model`: a single :class:`GaitModel`.
    - `labels`: `(steps,)` step-model indices (:func:`walk_labels`).
    - `rule`: ``"mean"`` or ``"rate"``.
    - `total_frames` / `speed_factor`: the target of ``"rate"`` (exactly one).

    **Returns:** `(states,)` durations, ``states = steps * model.n_states``.

    ```python
    d = state_durations(model, walk_labels(6), rule="rate", speed_factor=1.2)
    ```
    """
    chain = model.chain(labels)
    m, v = duration_pmf_mean(chain.duration_mean, chain.duration_variance,
                             model.max_duration), chain.duration_variance
    if rule == "mean":
        if total_frames is not None or speed_factor is not None:
            raise ConfigurationError("total_frames / speed_factor need rule='rate'")
        return m
    if rule != "rate":
        raise ConfigurationError(f"rule must be 'mean' or 'rate', got {rule!r}")
    if (total_frames is None) == (speed_factor is None):
        raise ConfigurationError("rule='rate' needs exactly one of total_frames or speed_factor")
    total = jnp.sum(m) / speed_factor if total_frames is None else jnp.asarray(total_frames)
    rho = (total - jnp.sum(m)) / jnp.sum(v)
    return m + rho * v


def duration_pmf_mean(
    mean: Float[ArrayLike, "*states"], variance: Float[ArrayLike, "*states"],
    max_duration: int | None,
) -> Float[Array, "*states"]:
    """The mean of the duration pmf training fitted: ``sum_d d p(d)`` over ``d = 1 ..
    max_duration`` (the Gaussian discretised and truncated to that support, see
    :func:`jaxgait.duration_log_pmf`); the Gaussian's own mean when ``max_duration`` is None.
    Differentiable in both parameters."""
    from ..hsmm._duration import duration_log_pmf

    mean = jnp.asarray(mean)
    if max_duration is None:
        return mean
    p = jnp.exp(duration_log_pmf(mean, jnp.asarray(variance, mean.dtype), int(max_duration)))
    d = jnp.arange(1, int(max_duration) + 1, dtype=mean.dtype)
    return jnp.sum(p * d, axis=-1)


def integer_durations(durations: Float[ArrayLike, " states"]) -> Int[Array, " states"]:
    """Whole-frame state durations, at least one frame each, rounded on the cumulative times.

    ``ends = round(cumsum(max(d, 1)))`` and ``d_int = diff([0, ends])``: every boundary is the
    nearest frame to its continuous time, so step and walk durations are within one frame of
    the continuous ones (rounding every state separately can move a 5-state step by 2.5
    frames, 10% of a fast step). Each increment of the cumulative sum is >= 1, so every
    ``d_int >= 1``.
    """
    d = jnp.maximum(jnp.asarray(durations), 1)
    ends = jnp.round(jnp.cumsum(d)).astype(jnp.int32)
    return jnp.diff(ends, prepend=jnp.zeros((1,), jnp.int32))


def soft_durations(d: Array) -> Array:
    # a smooth ``max(d, 1)``: equal to d (to 1e-7) for d >= 5, at least 1 everywhere.
    return 1.0 + jax.nn.softplus(_SOFT_MIN_SHARPNESS * (d - 1.0)) / _SOFT_MIN_SHARPNESS


# ------------------------------------------------------------------------------ core
class SynthesisArrays(eqx.Module):
    """The arrays of a synthesized walk (jit-side result of :func:`synthesize_arrays`).

    - `rotations`: `(frames, joints, 3)` exponential maps (padding holds the last pose).
    - `root_positions`: `(frames, 3)` metres.
    - `n_valid`: `()` frames of the walk (integer path) or its continuous length (relaxed).
    - `step_ends`: `(steps,)` end frame of every step (continuous on the relaxed path).
    - `stance`: `(frames, 2)` stance weights [left, right].
    - `speed`: `()` walking speed over the steady steps, m/s.
    """

    rotations: Float[Array, "frames joints 3"]
    root_positions: Float[Array, "frames 3"]
    n_valid: Array
    step_ends: Float[Array, " steps"]
    stance: Float[Array, "frames 2"]
    speed: Float[Array, ""]


def steady_speed(
    root_positions: Float[Array, "frames 3"],
    step_ends: Float[Array, " steps"],
    fps: float,
    temperature: float | None = None,
) -> Float[Array, ""]:
    """Horizontal speed (m/s) along the path over the steady steps (all but the first and last).

    With ``r_ti`` the membership of the interval ``[t, t + 1)`` in step ``i`` (one-hot, or the
    sigmoid memberships of :func:`jaxgait.motion._root.boundary_responsibilities` with
    ``temperature``), step ``i``'s displacement is ``d_i = sum_t r_ti (root[t+1] - root[t])_xz``
    and ``speed = fps * sum_{i=1}^{n-2} |d_i| / sum_t sum_{i=1}^{n-2} r_ti``: the path between
    step boundaries, as :func:`jaxgait.walking_speed` measures it.
    """
    ends = step_ends.astype(root_positions.dtype)
    n = root_positions.shape[0] - 1
    resp = boundary_responsibilities(ends, n, temperature, offset=0.5)[:, 1:-1]  # (T-1, S-2)
    vel = root_positions[1:] - root_positions[:-1]
    disp = jnp.einsum("ts,tc->sc", resp, vel)
    dist = jnp.sum(jnp.sqrt(disp[:, 0] ** 2 + disp[:, 2] ** 2 + 1e-30))
    return fps * dist / jnp.maximum(jnp.sum(resp), 1.0)


@eqx.filter_jit
def synthesize_arrays(
    model: GaitModel,
    labels: Int[ArrayLike, " steps"],
    durations: Float[ArrayLike, " states"],
    *,
    n_frames: int,
    relaxed: bool = False,
    temperature: float = 0.25,
    key: PRNGKeyArray | None = None,
    limits: JointLimits | None = None,
    contacts: bool = False,
    contact_weight: Float[ArrayLike, ""] | None = None,
) -> SynthesisArrays:
    """The jittable synthesis core: one walk of a single model as padded arrays.

    Frame-level Gaussians from the state durations (hard or soft boundaries, see the module
    docstring), one MLPG over the whole walk, optional joint limits, the root trajectory from
    the stance feet and the steady walking speed. ``n_frames`` is static; on the integer path it
    must be at least ``sum(integer_durations(durations))`` (checked with ``eqx.error_if``).

    **Arguments:**

    - `model`: a single :class:`GaitModel`.
    - `labels`: `(steps,)` step-model indices (:func:`walk_labels`), ``steps >= 3`` for a speed.
    - `durations`: `(states,)` state durations (frames), ``states = steps * model.n_states``.
    - `n_frames`: static number of output frames.
    - `relaxed`: soft state boundaries and continuous durations (differentiable in durations).
    - `temperature`: softness of the relaxed boundaries, frames.
    - `key`: draw the trajectory from the trajectory model instead of its mean.
    - `limits`: clamp the exponential maps into these :class:`JointLimits`.
    - `contacts`: move MLPG's trajectory the least (in its own metric) that keeps the stance
      foot the lowest foot (:func:`jaxgait.internal.enforce_contacts`; static).
    - `contact_weight`: that correction's penalty weight ``lambda`` (default
      :data:`jaxgait.synthesis._contacts.CONTACT_WEIGHT`; pass an array, so that other
      weights reuse the compiled walk).

    **Returns:** :class:`SynthesisArrays`.

    ```python
    out = synthesize_arrays(model, labels, state_durations(model, labels), n_frames=256)
    ```
    """
    mean, var, ends, tau = frame_gaussians(model, labels, durations, n_frames=n_frames,
                                           relaxed=relaxed, temperature=temperature, key=key)
    static = mlpg(mean, var, windows=model.windows)  # (T, D): one banded solve over the walk
    if contacts:
        stance = walk_stance(model, labels, ends, n_frames, tau)
        weight = CONTACT_WEIGHT if contact_weight is None else contact_weight
        static = enforce_contacts(model, static, var, stance, ends[-1], weight=weight)
    return finish_walk(model, labels, static, ends, tau=tau, limits=limits)


def walk_stance(model: GaitModel, labels, ends, n_frames: int, tau) -> Float[Array, "frames 2"]:
    """`(frames, 2)` stance weights [left, right] of a walk from its state end times."""
    step_ends = ends[model.n_states - 1 :: model.n_states]
    return stance_from_boundaries(step_ends, _swing_is_left(jnp.asarray(labels), model.step_names),
                                  n_frames, tau)


def frame_gaussians(
    model: GaitModel,
    labels: Int[ArrayLike, " steps"],
    durations: Float[ArrayLike, " states"],
    *,
    n_frames: int,
    relaxed: bool = False,
    temperature: float = 0.25,
    key: PRNGKeyArray | None = None,
) -> tuple[Float[Array, "frames feat"], Float[Array, "frames feat"], Float[Array, " states"],
           float | None]:
    """The first stage of :func:`synthesize_arrays`: MLPG's frame-level means and variances.

    Returns ``(mean, variance, ends, tau)``: the `(frames, feat)` Gaussians (padding decoupled on
    the integer path), the `(states,)` cumulative state end times and the boundary temperature
    (None on the integer path). :func:`jaxgait.synthesize_batch` runs this stage per walk, one
    MLPG over all walks at once, then :func:`finish_walk` per walk.
    """
    labels = jnp.asarray(labels)
    chain = model.chain(labels)
    dtype = chain.mean.dtype
    ends, tau = walk_ends(model, labels, durations, n_frames=n_frames, relaxed=relaxed,
                          temperature=temperature)
    if relaxed:
        resp = boundary_responsibilities(ends, n_frames, tau)  # (T, S)
        mean = resp @ chain.mean
        var = resp @ chain.variance
    else:
        # one-hot responsibilities: the product is a row gather (the same numbers; measured 5x
        # cheaper than the (frames, states) matmul, benchmarks/README.md bench_synthesis)
        state = state_of_frame(ends, n_frames)
        mean, var = chain.mean[state], chain.variance[state]
    if key is not None:
        mean = mean + jnp.sqrt(var) * jax.random.normal(key, mean.shape, dtype)
    if not relaxed:
        n_w = len(model.windows)
        split = lambda x: x.reshape(n_frames, n_w, -1)  # noqa: E731
        mean, var = decouple_padding(split(mean), split(var),
                                     *padding_masks(n_frames, model.windows, ends[-1]))
        mean, var = mean.reshape(n_frames, -1), var.reshape(n_frames, -1)
    return mean, var, ends, tau


def walk_ends(
    model: GaitModel,
    labels: Int[ArrayLike, " steps"],
    durations: Float[ArrayLike, " states"],
    *,
    n_frames: int,
    relaxed: bool = False,
    temperature: float = 0.25,
) -> tuple[Float[Array, " states"], float | None]:
    """Cumulative state end times of a walk (whole frames, or the soft durations when
    ``relaxed``) and the boundary temperature (None on the integer path)."""
    n_states = len(labels) * model.n_states
    d = jnp.asarray(durations, dtype=model.mean.dtype)
    if d.shape != (n_states,):
        raise ShapeError(
            f"durations must have shape ({n_states},) (steps x states of the walk); got {d.shape}"
        )
    if relaxed:
        d = soft_durations(d)
        tau: float | None = float(temperature)
    else:
        d = integer_durations(d).astype(d.dtype)
        tau = None
    ends = jnp.cumsum(d)
    if not relaxed:
        ends = eqx.error_if(
            ends, ends[-1] > n_frames, "synthesize_arrays: n_frames is shorter than the walk"
        )
    return ends, tau


def padding_masks(
    n_frames: int, windows, n_valid: Float[Array, ""]
) -> tuple[Bool[Array, "frames windows"], Bool[Array, "frames windows"]]:
    """Which ``(frame, window)`` rows the integer path decouples from a walk of ``n_valid``
    frames padded to ``n_frames``: ``static_pad`` (padded frames' static rows: a unit prior,
    solved to 0, then replaced by the last pose) and ``inert`` (rows with a tap past the walk's
    end that would be valid for the full length: they would couple, so precision zero)."""
    valid = window_valid_mask(n_frames, windows, n_valid=n_valid.astype(jnp.int32))
    full = window_valid_mask(n_frames, windows)
    pad_frame = jnp.arange(n_frames) >= n_valid
    static_pad = jnp.zeros_like(valid).at[:, 0].set(pad_frame)
    inert = (~valid) & full & (~static_pad)
    return static_pad, inert


def decouple_padding(mean, var, static_pad, inert):
    """Apply :func:`padding_masks` (`(frames, windows)`, broadcast over the trailing axes of
    `(frames, windows, ...)` means and variances)."""
    extra = (None,) * (mean.ndim - static_pad.ndim)
    static_pad, inert = static_pad[(...,) + extra], inert[(...,) + extra]
    var = jnp.where(static_pad, 1.0, jnp.where(inert, jnp.inf, var))
    mean = jnp.where(static_pad | inert, 0.0, mean)
    return mean, var


def state_of_frame(ends: Float[Array, " states"], n_frames: int) -> Int[Array, " frames"]:
    """The state of every frame on the integer path: ``s`` with ``ends[s-1] <= t + 1/2 <
    ends[s]`` (frames past the walk stay in the last state), the index of the one-hot row of
    :func:`jaxgait.motion._root.boundary_responsibilities`."""
    t = jnp.arange(n_frames, dtype=ends.dtype) + 0.5
    return jnp.sum(t[:, None] >= ends[None, :-1], axis=1)


def finish_walk(
    model: GaitModel,
    labels: Int[ArrayLike, " steps"],
    static: Float[Array, "frames static_feat"],
    ends: Float[Array, " states"],
    *,
    tau: float | None,
    limits: JointLimits | None = None,
) -> SynthesisArrays:
    """The last stage of :func:`synthesize_arrays`: poses from MLPG's static trajectory, the
    held last pose (integer path), joint limits, stance, root trajectory and speed."""
    labels = jnp.asarray(labels)
    n_frames = static.shape[0]
    n_valid = ends[-1]
    rotations = static.reshape(n_frames, model.n_joints, 3)
    if tau is None:
        last = jnp.maximum(n_valid.astype(jnp.int32) - 1, 0)
        hold = jnp.arange(n_frames) >= n_valid
        rotations = jnp.where(hold[:, None, None], rotations[last][None], rotations)
    if limits is not None:
        rotations = apply_joint_limits(rotations, limits)
    step_ends = ends[model.n_states - 1 :: model.n_states]
    stance = walk_stance(model, labels, ends, n_frames, tau)
    feet = foot_joints(model.joint_names, model.parents, model.end_site_parents, feet=model.feet)
    points = foot_points(model.parents, model.offsets, model.end_site_parents,
                         model.end_site_offsets, rotations, feet)
    root = root_trajectory(points, stance)
    # the recordings' stance feet slid by (stride_scale - 1) of their path: so does the walk
    root = root * jnp.stack([model.stride_scale, jnp.ones_like(model.stride_scale),
                             model.stride_scale])
    speed = steady_speed(root, step_ends, model.fps, tau)
    return SynthesisArrays(rotations, root, n_valid, step_ends, stance, speed)


# ------------------------------------------------------------------------------ host
@dataclass(frozen=True)
class SynthesizedWalk:
    """A synthesized walk with what it was made of (host side).

    - `motion`: the :class:`Motion` on the model's skeleton.
    - `boundaries`: `(steps + 1,)` step boundaries in frames (``[0, ..., frames]``).
    - `labels`: the step names.
    - `durations`: `(states,)` state durations used (frames).
    - `speed`: steady walking speed along the path, m/s (every step but the first and last).
    - `slip`: `(steps,)` stance-foot horizontal slip per step, metres (independent FK oracle).

    A walk knows its steps, so nothing downstream re-detects them: :func:`jaxgait.walking_speed`,
    :func:`jaxgait.estimate_interp`, :func:`jaxgait.estimate_mix`, :func:`jaxgait.write_bvh` and
    the renderers take it as it is. It also reads like its :class:`Motion` (``skeleton``,
    ``fps``, ``rotations``, ``root_positions``, ``n_frames``, ``positions()``), and
    :attr:`steps` is its :class:`jaxgait.StepSegmentation` (contacts: the stance foot).
    """

    motion: Motion
    boundaries: np.ndarray
    labels: tuple[str, ...]
    durations: np.ndarray
    speed: float
    slip: np.ndarray

    @property
    def steps(self):
        from ..data._steps import StepSegmentation

        contacts = np.zeros((self.motion.n_frames, 2), bool)
        for i, lab in enumerate(self.labels):  # a step is named after its swinging foot
            contacts[self.boundaries[i]:self.boundaries[i + 1], 0 if lab.endswith("right")
                     else 1] = True
        return StepSegmentation(np.asarray(self.boundaries, np.int64), self.labels, contacts)

    @property
    def skeleton(self):
        return self.motion.skeleton

    @property
    def fps(self) -> float:
        return self.motion.fps

    @property
    def rotations(self) -> np.ndarray:
        return self.motion.rotations

    @property
    def root_positions(self) -> np.ndarray:
        return self.motion.root_positions

    @property
    def n_frames(self) -> int:
        return self.motion.n_frames

    @property
    def duration(self) -> float:
        return self.motion.duration

    @property
    def length_unit(self) -> str:
        return self.motion.length_unit

    @property
    def length_scale(self):
        return self.motion.length_scale

    def positions(self) -> np.ndarray:
        """World joint positions `(frames, joints, 3)` (see :meth:`Motion.positions`)."""
        return self.motion.positions()

    def __repr__(self) -> str:
        return (f"SynthesizedWalk({len(self.labels)} steps {self.labels[0]} .. "
                f"{self.labels[-1]}, {self.motion.n_frames} frames at {self.motion.fps:g} fps, "
                f"{self.speed:.2f} m/s)")


# frame x state tables (state of each frame, soft boundaries) are the largest arrays of a walk
_MAX_FRAME_STATE_CELLS = 250_000_000  # ~1 GB in float32


def _check_walk_size(n_frames: int, n_states: int, n_steps: int) -> None:
    """Refuse a walk whose frame x state tables would not fit (a clear error, not an
    allocation failure): about 3000 steps at once at 30 fps."""
    cells = int(n_frames) * int(n_states)
    if cells > _MAX_FRAME_STATE_CELLS:
        raise ConfigurationError(
            f"a walk of {n_steps} steps ({n_frames} frames x {n_states} states) needs about "
            f"{4 * cells / 1e9:.1f} GB for its frame x state tables (limit "
            f"{4 * _MAX_FRAME_STATE_CELLS / 1e9:.0f} GB): synthesize fewer steps at once, e.g. "
            "consecutive walks of a few hundred steps"
        )


def _resolve_durations(model, labels, durations, total_frames, speed_factor):
    if isinstance(durations, str):
        return state_durations(model, labels, rule=durations, total_frames=total_frames,
                               speed_factor=speed_factor)
    d = jnp.asarray(durations, dtype=model.mean.dtype)
    n = len(labels) * model.n_states
    if d.shape != (n,):
        raise ShapeError(f"explicit durations must have shape ({n},); got {d.shape}")
    return d


def measure_slip(
    motion: Motion, boundaries: Int[ArrayLike, " steps_plus_1"], labels: Sequence[str],
    *, feet=None,
) -> np.ndarray:
    """Stance-foot horizontal slip per step (metres) of a motion with known step boundaries.

    The stance foot of a step is the one its name does not give. Its candidate contact points
    (a heel point rigidly under the ankle at the ankle's rest height above the foot's lowest rest
    point, the toe joint, the toe tip) are computed in world coordinates by a float64 numpy
    forward kinematics, independent of the jitted root reconstruction, and the horizontal travel
    of the lowest one is summed over the step (:func:`jaxgait.motion._root.stance_foot_slip`).
    """
    skel = motion.skeleton
    feet = foot_joints(skel.names, skel.parents, skel.end_site_parents, feet=feet)
    rest_rot, rest_pos = world_transforms_numpy(skel, np.zeros((1, 3)),
                                                np.zeros((1, skel.n_joints, 3)))
    rot_w, pos_w = world_transforms_numpy(skel, motion.root_positions, motion.rotations)
    es_off = skel.end_site_offsets
    cands = []
    for ankle, toe, tip in feet:
        rest_low = []
        if toe is not None:
            rest_low.append(rest_pos[0, toe, 1])
        if tip is not None:
            par = skel.end_site_parents[tip]
            rest_low.append((rest_pos[0, par] + rest_rot[0, par] @ es_off[tip])[1])
        h = rest_pos[0, ankle, 1] - min(rest_low) if rest_low else 0.0
        heel = pos_w[:, ankle] + rot_w[:, ankle] @ np.array([0.0, -h, 0.0])
        toe_p = pos_w[:, toe] if toe is not None else heel
        if tip is not None:
            par = skel.end_site_parents[tip]
            tip_p = pos_w[:, par] + rot_w[:, par] @ es_off[tip]
        else:
            tip_p = toe_p
        cands.append(np.stack([heel, toe_p, tip_p], axis=1))
    swing = np.asarray([str(n).endswith("left") for n in labels])
    return stance_foot_slip(np.stack(cands, axis=1), boundaries, swing)


@eqx.filter_jit
def _worst_contact(model: GaitModel, feet, rotations, stance, n_valid) -> Array:
    """The largest contact residual (metres) over a walk's first `n_valid` frames, on the
    padded arrays (one compilation per frame bucket, as the synthesis itself)."""
    r = contact_residuals(model, feet, rotations, stance)
    valid = jnp.arange(rotations.shape[0]) < n_valid
    return jnp.max(jnp.where(valid[:, None], r, -jnp.inf))


def escalate_contact_weight(run, excess, weights):
    """The contact correction as a penalty method with a growing weight: ``run(w)`` for each
    weight of `weights` in turn, until ``excess(result) <= 0`` (the stance foot nowhere more
    than the tolerance above the other); the result with the least excess when none gets
    there (a larger weight is not always better for a fixed number of Gauss-Newton steps).
    Every try starts from MLPG's trajectory: started from the smaller weight's solution,
    Gauss-Newton stays in that solution's basin (measured on Bandai-Namco groupA)."""
    best = None
    for weight in weights:
        tried = run(weight)
        e = excess(tried)
        if best is None or e < best[0]:
            best = (e, tried)
        if e <= 0:
            break
    return best[1]


def _contact_excess(model: GaitModel, out: SynthesisArrays, n_frames: int) -> float:
    """How far (metres) a synthesized walk's stance foot stands more than
    ``CONTACT_TOLERANCE`` above the other foot in its worst frame (<= 0: nowhere;
    :func:`jaxgait.internal.contact_residuals`)."""
    if not np.isfinite(np.asarray(out.rotations)[:n_frames]).all():
        return 0.0  # synthesize's own check reports it
    feet = foot_joints(model.joint_names, model.parents, model.end_site_parents, feet=model.feet)
    worst = _worst_contact(model, feet, out.rotations, out.stance, jnp.asarray(n_frames))
    return float(worst) - CONTACT_TOLERANCE


def synthesize(
    model: GaitModel,
    *,
    n_steps: int,
    first_foot: FirstFoot = "left",
    durations: DurationRule | Float[ArrayLike, " states"] = "mean",
    total_frames: float | None = None,
    speed_factor: float | None = None,
    key: PRNGKeyArray | None = None,
    relaxed: bool = False,
    temperature: float = 0.25,
    limits: JointLimits | None = None,
    pad_to: int | None = None,
    contacts: bool | Literal["auto"] = False,
) -> SynthesizedWalk:
    """Synthesize a walk of ``n_steps`` steps from a gait model (paper section 4).

    Labels ``start_<first_foot>``, alternating cyclic steps, ``stop_<last>``; state durations
    (``durations="mean"``, ``"rate"`` with ``total_frames`` or ``speed_factor``, or an explicit
    `(steps * states,)` array), rounded to whole frames; frame-level means and variances; one
    MLPG over the whole walk, ``c = (W^T P W)^-1 W^T P mu``; exponential maps -> joint rotations;
    the root trajectory from the stance feet (the stance foot is fixed until the other foot
    lands). With ``key``, durations and the trajectory are sampled from the model instead
    (variability). ``relaxed=True`` uses the continuous-duration relaxation (soft state
    boundaries with ``temperature`` frames), meant for gradients rather than rendering.

    **Arguments:**

    - `model`: a single :class:`GaitModel` (e.g. ``interpolate(slow, fast, 0.5)``).
    - `n_steps`: number of steps, >= 2 (>= 3 for a steady speed).
    - `first_foot`: ``"left"`` or ``"right"``.
    - `durations`, `total_frames`, `speed_factor`: see :func:`state_durations`.
    - `key`: PRNG key for sampled (varied) walks.
    - `relaxed`, `temperature`: the differentiable relaxation.
    - `limits`: :class:`JointLimits` to clamp poses into.
    - `pad_to`: static frame count to compile for (default: the walk's length padded to a
      power of two up to 1024 frames and to a multiple of 256 above, or to a multiple of 32 on
      the relaxed path, so that walks of similar length share one compilation; the padding does
      not change the walk).
    - `contacts`: keep the stance foot the lowest foot by moving MLPG's trajectory the least, in
      its own metric, that does (:func:`jaxgait.internal.enforce_contacts`): ``True`` always,
      ``"auto"`` when the plain walk's stance foot is more than 1 cm above the other foot in
      some frame, ``False`` (default) never. Where the correction leaves the stance foot more
      than 1 cm above, it is redone with a 10x, then a 100x larger penalty weight (the
      best of the tries is kept). Meant for extrapolations far beyond the data: on
      Bandai-Namco groupA (elderly -> active), 8 steps, the stance foot is the lowest in 54 /
      60 / 74 % of frames at interp -1 / -0.5 / 2 without it and in 97 / 100 / 100 % with it
      (tests/test_realdata.py's models; at 2 only 89 % with those of the paper experiments,
      a local fit). It moves the stance leg, so the speed changes (there 0.17 -> 0.34,
      0.34 -> 0.40, 2.22 -> 2.07 m/s; on the CMU walks at their own models by -1 to +9 %),
      which is why it is not the default.
      The first corrected walk of a frame count compiles the correction (~10-25 s).

    **Returns:** a :class:`SynthesizedWalk`: its :class:`Motion` (``frames = sum of the state
    durations``, on the model's skeleton, walking along +Z from the origin), step boundaries and
    labels, durations, speed and foot slip; write it with ``jaxgait.write_bvh``.

    ```python
    walk = jaxgait.synthesize(jaxgait.interpolate(slow, fast, 0.5), n_steps=6)
    walk.speed, walk.labels                      # m/s along the path, the step models used
    ```
    """
    if model.batch_shape:
        raise ShapeError(f"synthesize takes one model; got a bank {model.batch_shape} "
                         "(use jaxgait.synthesize_batch)")
    if not (isinstance(contacts, bool) or (isinstance(contacts, str) and contacts == "auto")):
        raise ConfigurationError(f"contacts must be True, False or 'auto', got {contacts!r}")
    labels = model_walk_labels(model, n_steps, first_foot)
    d = _resolve_durations(model, labels, durations, total_frames, speed_factor)
    traj_key = None
    if key is not None:
        dur_key, traj_key = jax.random.split(key)
        std = jnp.sqrt(model.chain(labels).duration_variance)
        d = d + std * jax.random.normal(dur_key, d.shape, d.dtype)
    if relaxed:
        n_frames = int(np.ceil(float(jnp.sum(soft_durations(d)))))
    else:
        n_frames = int(jnp.sum(integer_durations(d)))
    # padded so that walks of many lengths share a few compilations (_buckets.walk_frames; the
    # padding does not change the integer path); the relaxed walker stands after its walk, so
    # its padding stays under 32 frames
    if pad_to is not None:
        padded = int(pad_to)
    else:
        padded = round_up(n_frames, 32) if relaxed else walk_frames(n_frames)
    if padded < n_frames:
        raise ConfigurationError(f"pad_to={pad_to} is shorter than the walk ({n_frames} frames)")
    _check_walk_size(padded, len(labels) * model.n_states, n_steps)
    def run(weight=None):
        return synthesize_arrays(
            model, labels, d, n_frames=padded, relaxed=relaxed, temperature=temperature,
            key=traj_key, limits=limits, contacts=weight is not None,
            contact_weight=None if weight is None else jnp.asarray(weight, model.mean.dtype))

    out = None if contacts is True else run()
    excess = lambda o: _contact_excess(model, o, n_frames)  # noqa: E731
    if contacts is True or (contacts == "auto" and excess(out) > 0):
        out = escalate_contact_weight(run, excess, CONTACT_WEIGHTS)
    if not (np.isfinite(np.asarray(out.rotations)).all()
            and np.isfinite(np.asarray(out.root_positions)).all()):
        raise ConfigurationError(
            "the model gives a walk with non-finite poses (NaN or inf): an interp far outside "
            "the data, or a model with non-finite parameters; interpolate within about -2 .. 3"
        )
    skel = model.skeleton
    motion = Motion(skel, model.fps, np.asarray(out.root_positions)[:n_frames],
                    np.asarray(out.rotations)[:n_frames])
    step_ends = np.asarray(out.step_ends, dtype=np.float64)
    boundaries = np.concatenate([[0], np.round(step_ends).astype(int)])
    boundaries[-1] = n_frames
    names = tuple(model.step_names[i] for i in labels)
    slip = measure_slip(motion, boundaries, names, feet=model.feet)
    return SynthesizedWalk(motion, boundaries, names, np.asarray(d), float(out.speed), slip)


synthesize_walk = synthesize  # deprecated alias (0.2); jaxgait.synthesize_walk warns
