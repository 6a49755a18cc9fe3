"""Walks that change speed: one interp per step, joined by one MLPG; fitted and estimated back.

The paper synthesizes a walk at one constant interp. Here step ``i`` of a walk takes its
duration and observation pdfs from ``interpolate(model_a, model_b, interps[i])`` and the whole
walk is still ONE maximum-likelihood parameter generation, so the deltas of neighbouring steps
tie them together and there is no seam where the speed changes.

How: the walk's steps become the step models of a *walk model* (a :class:`GaitModel` whose
step model ``i`` is step ``i`` of the walk, with its own interpolated pdfs), and the ordinary
synthesis core runs on it with labels ``0 .. n-1``. Everything the core does (durations as pmf
means, MLPG, the root from the stance feet, the relaxed path for gradients) carries over. The
models' ``stride_scale`` (the recordings' own foot slide) is applied per frame, from the step
each frame belongs to.

- :func:`synthesize_profile`: the walk, integer path (rendering) or relaxed (gradients);
- :func:`profile_speeds`: the speed of every step of a relaxed walk, differentiable in interps;
- :func:`fit_speed_profile`: per-step interps that follow a target speed per step, by BFGS
  (optimistix) on ``sum_i ((v_i - target_i) / target_i)^2 + smoothness * sum_i (t_{i+1} - t_i)^2``;
- :func:`estimate_interp_profile`: per-step interps of an observed walk by maximum HSMM
  likelihood of its per-step interpolated chain (the variances held at interp 0.5, as in
  :func:`jaxgait.estimate_interp`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._buckets import round_up, walk_frames
from .._types import Array, ArrayLike, FirstFoot, Float
from ..errors import ConfigurationError, ShapeError
from ..model._model import GaitModel
from ..motion._root import boundary_responsibilities
from ._interpolation import interpolate
from ._synthesis import (
    SynthesizedWalk,
    integer_durations,
    measure_slip,
    model_walk_labels,
    soft_durations,
    state_durations,
    synthesize_arrays,
)

__all__ = [
    "walk_model",
    "synthesize_profile",
    "profile_speeds",
    "profile_frames",
    "SpeedProfileFit",
    "fit_speed_profile",
    "estimate_interp_profile",
]


def walk_model(model_a: GaitModel, model_b: GaitModel, interps, labels):
    """The walk's steps as step models: step ``i`` = step model ``labels[i]`` of
    ``interpolate(a, b, interps[i])``. Differentiable (and vmappable) in ``interps``.

    ``labels`` are static (a tuple of step-model indices). Returns ``(walk model, (steps,)
    stride scales)``: the walk model's own ``stride_scale`` is 1 (it is applied per frame).
    """
    interps = jnp.asarray(interps, model_a.mean.dtype)
    labels = tuple(int(i) for i in np.asarray(labels))
    if interps.shape != (len(labels),):
        raise ShapeError(f"one interp per step: interps {interps.shape}, {len(labels)} steps")
    names = tuple(model_a.step_names[i] for i in labels)
    labels = jnp.asarray(labels)

    def step(t, lab):
        m = interpolate(model_a, model_b, t)
        return (m.duration_mean[lab], m.duration_variance[lab], m.mean[lab], m.variance[lab],
                m.stride_scale)

    dm, dv, mean, var, scale = jax.vmap(step)(interps, labels)
    return model_a.replace(duration_mean=dm, duration_variance=dv, mean=mean, variance=var,
                           step_names=names, trained_steps=names,
                           stride_scale=jnp.ones((), model_a.mean.dtype)), scale


def _profile_core(model_a, model_b, interps, labels, n_frames, relaxed, temperature):
    wm, scale = walk_model(model_a, model_b, interps, labels)
    steps = jnp.arange(len(labels))
    d = state_durations(wm, steps)
    out = synthesize_arrays(wm, steps, d, n_frames=n_frames, relaxed=relaxed,
                            temperature=temperature)
    tau = float(temperature) if relaxed else None
    # each frame's interval moves by its step's stride scale (the recordings' foot slide)
    resp = boundary_responsibilities(out.step_ends.astype(out.root_positions.dtype),
                                     n_frames - 1, tau, offset=0.5)  # (T-1, steps)
    vel = out.root_positions[1:] - out.root_positions[:-1]
    gain = resp @ scale
    vel = vel * jnp.stack([gain, jnp.ones_like(gain), gain], axis=-1)
    root = jnp.concatenate([out.root_positions[:1], out.root_positions[:1]
                            + jnp.cumsum(vel, axis=0)], axis=0)
    root = root.at[:, 1].set(out.root_positions[:, 1])
    disp = jnp.einsum("ts,tc->sc", resp, vel)
    frames = jnp.maximum(jnp.sum(resp, axis=0), 1e-6)
    speeds = model_a.fps * jnp.sqrt(disp[:, 0] ** 2 + disp[:, 2] ** 2 + 1e-30) / frames
    return out, root, d, speeds


@eqx.filter_jit
def _profile_jit(model_a, model_b, interps, labels, n_frames, relaxed, temperature):
    return _profile_core(model_a, model_b, interps, labels, n_frames, relaxed, temperature)


def _labels_for(model_a, n_steps, first_foot) -> tuple[int, ...]:
    """Static step-model indices of a walk (trained step models only)."""
    return tuple(int(i) for i in model_walk_labels(model_a, n_steps, first_foot))


@eqx.filter_jit
def _walk_length(model_a, model_b, interps, labels, relaxed):
    wm, _ = walk_model(model_a, model_b, interps, labels)
    d = state_durations(wm, jnp.arange(len(labels)))
    return jnp.sum(soft_durations(d)) if relaxed else jnp.sum(integer_durations(d))


def _frames_for(model_a, model_b, interps, labels, relaxed) -> int:
    # compiled once per (steps, relaxed): run op by op, this cost seconds per call
    n = _walk_length(model_a, model_b, jnp.asarray(interps, model_a.mean.dtype),
                     tuple(labels), bool(relaxed))
    n = float(n) if relaxed else int(n)
    return round_up(n + 2, 32) if relaxed else walk_frames(n)  # as synthesize pads


def profile_frames(model_a: GaitModel, model_b: GaitModel, interps, *,
                   first_foot: FirstFoot = "left") -> int:
    """A static frame count that holds the relaxed profile walk of ``interps`` (for
    :func:`profile_speeds` under ``jax.grad`` / ``jax.vmap``)."""
    interps = jnp.asarray(interps, model_a.mean.dtype)
    return _frames_for(model_a, model_b, interps,
                       _labels_for(model_a, interps.shape[0], first_foot), True)


def _check(model_a, model_b):
    if model_a.batch_shape or model_b.batch_shape:
        raise ShapeError("speed profiles take two single models (jax.vmap for banks)")


def synthesize_profile(
    model_a: GaitModel,
    model_b: GaitModel,
    interps: Float[ArrayLike, " steps"],
    *,
    first_foot: FirstFoot = "left",
    relaxed: bool = False,
    temperature: float = 0.25,
    pad_to: int | None = None,
) -> SynthesizedWalk:
    """A walk whose speed changes step by step: step ``i`` from ``interpolate(a, b, interps[i])``.

    The step models are the walk's (start and stop steps where ``model_a`` has them trained,
    see :func:`jaxgait.walk_labels`); each step's duration and observation pdfs come from its
    own interp, and ONE MLPG over the whole walk joins the steps smoothly. Differentiable in
    ``interps`` with ``relaxed=True`` (see :func:`profile_speeds`), and vmappable like
    :func:`jaxgait.synthesize_batch` through :func:`profile_speeds`.

    **Arguments:**

    - `model_a`, `model_b`: single models (e.g. a subject's slow and fast models).
    - `interps`: `(steps,)` one interp per step (the walk has that many steps, >= 2).
    - `first_foot`, `relaxed`, `temperature`, `pad_to`: as in :func:`jaxgait.synthesize`.

    **Returns:** a :class:`jaxgait.SynthesizedWalk`; its ``speed`` is the speed along the path
    over the steady steps, and :func:`jaxgait.walking_speed` measures it from the walk.

    ```python
    ramp = jnp.linspace(0.0, 1.0, 12)                    # slow to fast over 12 steps
    walk = jaxgait.synthesize_profile(slow, fast, ramp)
    ```
    """
    _check(model_a, model_b)
    interps = jnp.asarray(interps, model_a.mean.dtype)
    if interps.ndim != 1 or interps.shape[0] < 2:
        raise ShapeError(f"interps must be (steps,) with at least 2 steps; got {interps.shape}")
    labels = _labels_for(model_a, interps.shape[0], first_foot)
    n_frames = _frames_for(model_a, model_b, interps, labels, relaxed) if pad_to is None \
        else int(pad_to)
    out, root, d, _ = _profile_jit(model_a, model_b, interps, labels, n_frames, relaxed,
                                   float(temperature))
    if relaxed:
        n_valid = int(np.ceil(float(out.n_valid)))
    else:
        n_valid = int(out.n_valid)
    if n_valid > n_frames:
        raise ConfigurationError(f"pad_to={pad_to} is shorter than the walk ({n_valid} frames)")
    from ..motion._motion import Motion

    motion = Motion(model_a.skeleton, model_a.fps, np.asarray(root)[:n_valid],
                    np.asarray(out.rotations)[:n_valid])
    ends = np.asarray(out.step_ends, np.float64)
    boundaries = np.concatenate([[0], np.round(ends).astype(int)])
    boundaries[-1] = n_valid
    names = tuple(model_a.step_names[i] for i in labels)
    slip = measure_slip(motion, boundaries, names, feet=model_a.feet)
    from ._control import walking_speed

    speed = walking_speed(motion, boundaries) if len(names) >= 3 else float("nan")
    return SynthesizedWalk(motion, boundaries, names, np.asarray(d), float(speed), slip)


def profile_speeds(
    model_a: GaitModel,
    model_b: GaitModel,
    interps: Float[ArrayLike, " steps"],
    *,
    first_foot: FirstFoot = "left",
    n_frames: int | None = None,
    temperature: float = 0.25,
) -> Float[Array, " steps"]:
    """Speed of every step (m/s) of the relaxed profile walk, differentiable in ``interps``.

    Step ``i``'s speed is ``fps |d_i| / sum_t r_ti`` with ``d_i = sum_t r_ti (root[t+1] -
    root[t])_xz`` and ``r_ti`` the soft membership of interval ``t`` in step ``i``: the root's
    chord over the step divided by its duration. ``jax.grad`` / ``jax.vmap`` apply.

    ```python
    v = jaxgait.profile_speeds(slow, fast, jnp.linspace(0.0, 1.0, 8))   # (8,) m/s
    n = jaxgait.profile_frames(slow, fast, jnp.linspace(-1.0, 2.0, 8))
    grad = jax.grad(lambda t: jaxgait.profile_speeds(slow, fast, t, n_frames=n).sum())
    ```
    """
    _check(model_a, model_b)
    interps = jnp.asarray(interps, model_a.mean.dtype)
    labels = _labels_for(model_a, interps.shape[0], first_foot)
    if n_frames is None:
        if isinstance(interps, jax.core.Tracer):
            raise ConfigurationError(
                "profile_speeds under jax.grad / jax.vmap needs a static n_frames= (e.g. "
                "profile_frames(a, b, interps) computed outside the transformation)")
        n_frames = _frames_for(model_a, model_b, interps, labels, True)
    return _profile_jit(model_a, model_b, interps, labels, int(n_frames), True,
                        float(temperature))[3]


@dataclass(frozen=True)
class SpeedProfileFit:
    """Result of :func:`fit_speed_profile`.

    - `interps`: `(steps,)` the fitted interp of every step.
    - `speeds`: `(steps,)` every step's speed measured on the (integer-path) walk of those
      interps, m/s (``nan`` for the first and last step, whose speed is not steady).
    - `targets`: `(steps,)` the targets.
    - `walk`: that :class:`jaxgait.SynthesizedWalk`.
    - `converged`, `result`, `n_steps_taken`: optimistix's outcome.
    """

    interps: np.ndarray
    speeds: np.ndarray
    targets: np.ndarray
    walk: SynthesizedWalk
    converged: bool
    result: str
    n_steps_taken: int


class _ProfileLoss(eqx.Module):
    n_frames: int = eqx.field(static=True)
    temperature: float = eqx.field(static=True)
    smoothness: float = eqx.field(static=True)

    def __call__(self, t, args):
        a, b, labels, target, weight = args
        v = _profile_core(a, b, t, labels, self.n_frames, True, self.temperature)[3]
        rel = (v - target) / target
        return jnp.sum(weight * rel**2) + self.smoothness * jnp.sum(jnp.diff(t) ** 2)


@eqx.filter_jit
def _fit(loss, t0, args, max_steps, tol):
    return optx.minimise(loss, optx.BFGS(rtol=tol, atol=tol), t0, args, max_steps=max_steps,
                         throw=False)  # the outcome is read by fit_speed_profile


def step_speeds(walk: SynthesizedWalk) -> np.ndarray:
    """Every step's speed of a walk: root chord between its own boundaries / step time (m/s);
    ``nan`` for the first and last step."""
    b = np.asarray(walk.boundaries)
    root = walk.motion.root_positions
    pts = root[np.minimum(b, len(root) - 1)]
    d = np.diff(pts, axis=0)
    v = np.hypot(d[:, 0], d[:, 2]) * walk.motion.fps / np.maximum(np.diff(b), 1)
    v[0] = v[-1] = np.nan
    return v


def fit_speed_profile(
    model_a: GaitModel,
    model_b: GaitModel,
    target_speeds: Float[ArrayLike, " steps"],
    *,
    first_foot: FirstFoot = "left",
    smoothness: float = 1e-3,
    bounds: tuple[float, float] = (-1.5, 2.5),
    temperature: float = 0.25,
    max_steps: int = 100,
    tolerance: float | None = None,
    throw: bool = False,
) -> SpeedProfileFit:
    """Per-step interps whose walk follows a target speed per step, by gradient (optimistix).

    Minimises ``sum_i w_i ((v_i(t) - target_i) / target_i)^2 + smoothness sum_i (t_{i+1} -
    t_i)^2`` over the interps ``t`` with BFGS, where ``v_i`` are the relaxed walk's step speeds
    (:func:`profile_speeds`, gradients through MLPG's adjoint solve) and ``w_i = 1`` for every
    step but the first and the last (a start or stop step's speed is not steady: those steps
    only follow their neighbours through the smoothness term). The start point maps each
    target through the constant-interp speed curve of the two models. The written walk has
    whole-frame step boundaries, which can make a step one frame longer or shorter than the
    relaxed one, so a discrete search then corrects each steady step's interp on that walk,
    keeping the order of neighbouring interps that the relaxed fit has.

    **Arguments:**

    - `model_a`, `model_b`: single models; `target_speeds`: `(steps,)` m/s.
    - `smoothness`: weight of the penalty between neighbouring steps' interps.
    - `bounds`: interps the start point may use (the speed curve is sampled there).
    - `tolerance`: BFGS's rtol and atol on the interps and the loss (default 1e-3 in float32,
      where a step's speed moves by under 0.1 % for such a change of its interp; 1e-6 in float64).
    - `throw`: raise :class:`jaxgait.errors.ConvergenceError` if BFGS does not converge
      (default: a ConvergenceWarning and ``converged=False``).

    **Returns:** :class:`SpeedProfileFit` (``interps``, ``speeds`` measured on the walk).

    **Raises:** :class:`jaxgait.ConfigurationError` for targets outside the speeds the models
    reach over ``bounds`` (the message gives that range).

    ```python
    fit = jaxgait.fit_speed_profile(slow, fast, np.linspace(0.8, 1.4, 10))
    fit.interps, fit.speeds
    ```
    """
    from ._control import relaxed_speed, report_fit

    _check(model_a, model_b)
    target = np.asarray(target_speeds, np.float64)
    if target.ndim != 1 or target.shape[0] < 3:
        raise ShapeError(f"target_speeds must be (steps,) with >= 3 steps; got {target.shape}")
    if not np.all(target > 0):
        raise ConfigurationError("target speeds must be positive (m/s)")
    dtype = model_a.mean.dtype
    labels = _labels_for(model_a, target.shape[0], first_foot)
    grid = np.linspace(bounds[0], bounds[1], 9)
    const_labels = _labels_for(model_a, 6, first_foot)
    n_const = max(_frames_for(model_a, model_b, jnp.full((6,), g, dtype), const_labels, True)
                  for g in (bounds[0], bounds[1]))
    curve = np.array([float(relaxed_speed(model_a, model_b, jnp.asarray(g, dtype),
                                          jnp.asarray(const_labels), n_frames=n_const,
                                          temperature=temperature)) for g in grid])
    order = np.argsort(curve)
    lo, hi = curve.min(), curve.max()
    if target.min() < lo * 0.98 or target.max() > hi * 1.02:
        raise ConfigurationError(
            f"target speeds {target.min():.2f}..{target.max():.2f} m/s are outside what these "
            f"models walk at for interp in [{bounds[0]:g}, {bounds[1]:g}]: {lo:.2f} to "
            f"{hi:.2f} m/s")
    t0 = np.interp(target, curve[order], grid[order])
    n_frames = max(_frames_for(model_a, model_b, jnp.full(target.shape, g, dtype), labels, True)
                   for g in (bounds[0], bounds[1], float(t0.min()), float(t0.max())))
    weight = np.ones_like(target)
    weight[0] = weight[-1] = 0.0
    loss = _ProfileLoss(int(n_frames), float(temperature), float(smoothness))
    args = (model_a, model_b, labels, jnp.asarray(target, dtype), jnp.asarray(weight, dtype))
    tol = tolerance or (1e-3 if jnp.finfo(dtype).bits <= 32 else 1e-6)
    sol = _fit(loss, jnp.asarray(t0, dtype), args, int(max_steps), float(tol))
    interps = np.asarray(sol.value, np.float64)
    ok = bool(sol.result == optx.RESULTS.successful)
    result = "successful" if ok else str(optx.RESULTS[sol.result])
    interps, n_hard = _whole_frame_refinement(model_a, model_b, interps, labels, target, bounds)
    walk = synthesize_profile(model_a, model_b, interps, first_foot=first_foot, pad_to=n_hard)
    fit = SpeedProfileFit(interps, step_speeds(walk), target, walk, ok, result,
                          int(sol.stats["num_steps"]))
    report_fit(ok, f"fit_speed_profile: BFGS did not converge ({result}) after "
                f"{fit.n_steps_taken} steps", throw)
    return fit


_REFINE_STEPS = np.linspace(-0.2, 0.2, 21)  # candidate changes of one step's interp
_REFINE_GOOD = 0.01  # a step within 1 % of its target is left alone


def _whole_frame_refinement(model_a, model_b, interps, labels, target, bounds):
    """Per-step corrections of the relaxed fit for the walk that is written.

    The relaxed walk, which BFGS fits, has continuous step durations; the written walk's step
    boundaries are whole frames (:func:`integer_durations`: the nearest frame to each
    continuous end), so a step can last up to one frame longer or shorter than the relaxed
    one: 6 % of a 16-frame step, and its speed changes by as much. The integer walk's speeds
    are piecewise continuous in the interps, with jumps where a boundary crosses half a frame,
    so this is a discrete search, not a gradient step: two sweeps over the steady steps, left
    to right (a step's change moves every later boundary, which its successors then correct),
    each trying ``interps[i] + _REFINE_STEPS`` and keeping the candidate with the smallest
    worst relative error over this step and the ones before it. A candidate must keep the
    order that the relaxed fit has between the step and each neighbour (a ramp fitted with
    rising interps keeps them rising; where left and right steps differ, the fit's zig-zag is
    kept), and stays within the walk's frame budget.

    Returns ``(interps, n_frames)``: ``n_frames`` pads every candidate walk, so one compiled
    integer-path walk serves the search and the walk written afterwards.
    """
    dtype = model_a.mean.dtype
    t = np.array(interps, np.float64)
    lo = min(bounds[0], float(t.min())) + _REFINE_STEPS[0]
    hi = max(bounds[1], float(t.max())) + _REFINE_STEPS[-1]
    n_frames = max(_frames_for(model_a, model_b, jnp.full(t.shape, g, dtype), labels, False)
                   for g in (lo, hi))
    n_frames = max(n_frames, _frames_for(model_a, model_b, jnp.asarray(t, dtype), labels, False))

    def errors(interps):
        out, _, _, v = _profile_jit(model_a, model_b, jnp.asarray(interps, dtype), labels,
                                    n_frames, False, 0.25)
        if int(out.n_valid) > n_frames:
            return None
        rel = np.abs(np.asarray(v, np.float64) / target - 1.0)
        rel[0] = rel[-1] = 0.0  # the start and stop steps follow their neighbours
        return rel

    rel = errors(t)
    if rel is None:  # the budget covers t itself, so this cannot happen; keep the fit
        return t, n_frames
    order = np.sign(np.diff(t))  # the relaxed fit's shape: rising, falling, left/right zig-zag
    n = t.shape[0]
    for _ in range(2):
        for i in range(1, n - 1):
            if rel[i] <= _REFINE_GOOD:
                continue
            best_score, best_t, best_rel = float(rel[: i + 1].max()), t[i], rel
            for step in _REFINE_STEPS:
                c = t[i] + step
                if (order[i - 1] and np.sign(c - t[i - 1]) != order[i - 1]) or (
                        order[i] and np.sign(t[i + 1] - c) != order[i]):
                    continue
                trial = t.copy()
                trial[i] = c
                r = errors(trial)
                if r is None:
                    continue
                score = float(r[: i + 1].max()) + 0.02 * abs(step)  # ties: the smaller change
                if score < best_score:
                    best_score, best_t, best_rel = score, c, r
            t[i], rel = best_t, best_rel
    return t, n_frames


class _ProfileLikelihood(eqx.Module):
    max_duration: int = eqx.field(static=True)

    def __call__(self, t, args):
        from ..hsmm._forward_backward import hsmm_log_likelihood

        a, b, labels, obs, mask, variance, scale = args
        wm, _ = walk_model(a, b, t, labels)
        wm = eqx.tree_at(lambda m: m.variance, wm, variance)
        chain = wm.chain(jnp.arange(len(labels)))
        ll = hsmm_log_likelihood(chain, obs, max_duration=self.max_duration, mask=mask)
        return -ll / scale


@eqx.filter_jit
def _fit_likelihood(objective, t0, args, max_steps, tol):
    return optx.minimise(objective, optx.BFGS(rtol=tol, atol=tol), t0, args,
                         max_steps=max_steps, throw=False)  # outcome read by the caller


def estimate_interp_profile(
    model_a: GaitModel,
    model_b: GaitModel,
    motion,
    *,
    labels: Sequence[str] | None = None,
    steps=None,
    max_duration: int | None = None,
    max_steps: int = 200,
    throw: bool = False,
) -> np.ndarray:
    """One interp per step of an observed walk, by maximum HSMM likelihood.

    ``t_hat = argmax_t log p(O | chain of walk_model(a, b, t))``: step ``i`` of the chain takes
    its pdfs from ``interpolate(a, b, t_i)``; the observation variances are those of
    ``interpolate(a, b, 0.5)`` for every step (why: see :func:`jaxgait.estimate_interp`). BFGS
    (optimistix) from the walk's constant interp (:func:`jaxgait.estimate_interp`).

    **Arguments:**

    - `model_a`, `model_b`: the two models (interp 0 and 1).
    - `motion`: a SynthesizedWalk, or a recorded Motion with `steps`.
    - `labels`, `steps`: the walk's step names / segmentation, as for
      :func:`jaxgait.estimate_interp` (a SynthesizedWalk carries its own).
    - `max_duration`: the duration support (default: from the models at interps -1.5 and 2.5).
    - `max_steps`: BFGS iterations at most.
    - `throw`: raise when BFGS does not converge (default: warn).

    The objective is always the HSMM likelihood with the variances of interp 0.5 (no
    `objective=`, `variances=` or `bounds=`: the walk's constant interp is its start).

    **Returns:** `(steps,)` interps.

    ```python
    walk = jaxgait.synthesize_profile(slow, fast, jnp.linspace(0.0, 1.0, 8))
    jaxgait.estimate_interp_profile(slow, fast, walk)     # ~ linspace(0, 1, 8)
    ```
    """
    from ._control import (
        _check_memory,
        _max_duration,
        _observations_and_labels,
        estimate_interp,
        report_fit,
    )

    _check(model_a, model_b)
    obs, mask, lab = _observations_and_labels(model_a, motion, labels, steps)
    t_global = estimate_interp(model_a, model_b, motion, labels=labels, steps=steps,
                               max_duration=max_duration)
    ends = [interpolate(model_a, model_b, t) for t in (-1.5, 2.5)]
    max_duration = max_duration or _max_duration([model_a, model_b, *ends], lab,
                                                 int(np.sum(np.asarray(mask))))
    _check_memory(obs, lab, model_a, max_duration, "estimate_interp_profile")

    dtype = model_a.mean.dtype
    lab = tuple(int(i) for i in np.asarray(lab))  # static: the walk model's step names
    wm_half, _ = walk_model(model_a, model_b, jnp.full((len(lab),), 0.5, dtype), lab)
    objective = _ProfileLikelihood(int(max_duration))
    t0 = jnp.full((len(lab),), t_global, dtype)
    scale = jnp.abs(objective(t0, (model_a, model_b, lab, obs, mask, wm_half.variance,
                                   jnp.ones((), dtype)))) + 1.0
    tol = 1e-5 if jnp.finfo(dtype).bits <= 32 else 1e-8
    sol = _fit_likelihood(objective, t0, (model_a, model_b, lab, obs, mask, wm_half.variance,
                                          scale), int(max_steps), tol)
    ok = bool(sol.result == optx.RESULTS.successful)
    result = "successful" if ok else str(optx.RESULTS[sol.result])
    report_fit(ok, f"estimate_interp_profile: BFGS did not converge ({result})", throw)
    return np.asarray(sol.value, np.float64)
