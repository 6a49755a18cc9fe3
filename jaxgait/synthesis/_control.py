"""Speed control: measure walking speed, fit interp to a target speed, estimate interp / weights.

- :func:`walking_speed`: horizontal root speed over the steady part of a walk (every step but
  the first and the last), metres per second; :func:`step_duration_statistics` likewise for
  step durations.
- :func:`fit_interp_to_speed`: the interp whose synthesized walk has a target speed, by a Newton
  root find (optimistix) on ``speed(interp) - target`` through the relaxed, differentiable
  synthesis path (:func:`relaxed_speed`). The speed of the relaxed path is smooth in interp,
  the integer path's is piecewise constant in the durations, so Newton needs the relaxation.
- :func:`estimate_interp` / :func:`estimate_mix`: the interp (weights) that best explain an
  observed walk, by maximum likelihood under the HSMM of the interpolated model,

      interp_hat = argmax_t log p(O | labels, interpolate(a, b, t)),

  where ``log p`` is the HSMM likelihood summed over every state segmentation (the core's
  ``hsmm_log_likelihood``), so durations and poses both count and no alignment has to be chosen.
  This is the objective counterpart of the paper's interpolation-recognition test (7.2): the
  model family is exactly the one the walks were made from, and ML is consistent there. The 1-D
  objective is scanned on a coarse grid (vmapped, one compiled call) to find the basin and then
  refined with BFGS (optimistix); the weights of :func:`estimate_mix` are parametrised as
  ``w = (1 - sum(u), u)`` so that they always sum to one, and BFGS starts from uniform weights.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._buckets import round_up
from .._types import Array, ArrayLike, FirstFoot, Float, Int, Objective, Variances
from ..errors import ConfigurationError, ShapeError
from ..hsmm._features import delta_features
from ..model._model import GaitModel
from ..motion._motion import Motion
from ._interpolation import interpolate, mix
from ._synthesis import soft_durations, state_durations, synthesize_arrays, walk_labels

__all__ = [
    "walking_speed",
    "step_durations",
    "step_duration_statistics",
    "relaxed_speed",
    "fit_interp_to_speed",
    "estimate_interp",
    "estimate_mix",
    "SpeedFit",
]


def _boundaries_of(motion: Motion, steps) -> np.ndarray:
    if steps is None:
        from ..data._steps import detect_steps

        steps = detect_steps(motion)
    b = np.asarray(getattr(steps, "boundaries", steps), dtype=np.int64)
    if b.ndim != 1 or b.shape[0] < 4:
        raise ShapeError(
            f"step boundaries must be (steps + 1,) with at least 3 steps (start, one steady step, "
            f"stop); got {b.shape}"
        )
    if np.any(np.diff(b) < 0) or b[0] < 0 or b[-1] > motion.n_frames:
        raise ShapeError(f"step boundaries must increase within 0 .. {motion.n_frames}; got {b}")
    return b


def walking_speed(motion, steps=None) -> float:
    """Walking speed along the path over the steady part of a walk, metres per second.

    ``speed = fps * sum_{i=1}^{n-2} |root_xz[b_{i+1}] - root_xz[b_i]| / (b_{n-1} - b_1)``: the
    root's path, measured step by step between the step boundaries ``b`` (heel strikes), over
    every step but the first and the last (the start and stop steps of a walk that has them).
    Measured along the path, a curved walk (a turn, a figure-eight) reports the speed the walker
    walks, not its net displacement over time.

    **Arguments:**

    - `motion`: a :class:`Motion`, or a :class:`jaxgait.SynthesizedWalk` (which knows its steps).
    - `steps`: the motion's step segmentation (anything with ``.boundaries``) or the boundaries
      `(steps + 1,)`; default: the walk's own steps, or ``jaxgait.detect_steps(motion)`` for a
      recorded Motion.

    **Returns:** a float, m/s.

    ```python
    walking_speed(take.motion, take.steps)
    ```
    """
    if hasattr(motion, "motion") and hasattr(motion, "boundaries"):  # a SynthesizedWalk
        steps = motion.boundaries if steps is None else steps
        motion = motion.motion
    b = _boundaries_of(motion, steps)
    lo, hi = int(b[1]), int(b[-2])
    if hi <= lo:
        raise ShapeError(f"the steady part of the walk is empty (boundaries {b})")
    pts = motion.root_positions[np.minimum(b[1:-1], motion.n_frames - 1)]
    d = np.diff(pts, axis=0)
    return float(np.sum(np.hypot(d[:, 0], d[:, 2])) * motion.fps / (hi - lo))


def step_durations(boundaries: Int[ArrayLike, " steps_plus_1"], fps: float) -> np.ndarray:
    """Duration of every step in seconds, ``diff(boundaries) / fps``."""
    b = np.asarray(getattr(boundaries, "boundaries", boundaries), dtype=np.float64)
    return np.diff(b) / float(fps)


def step_duration_statistics(boundaries, fps: float) -> dict[str, float]:
    """Mean, standard deviation, min and max of the steady steps' durations (seconds)."""
    d = step_durations(boundaries, fps)[1:-1]
    if d.size == 0:
        raise ShapeError("no steady steps (need at least 3 steps)")
    return {"mean": float(d.mean()), "std": float(d.std()), "min": float(d.min()),
            "max": float(d.max()), "n_steps": int(d.size)}


# ------------------------------------------------------------------ relaxed speed
def _relaxed_speed(model_a, model_b, interp, labels, n_frames, temperature):
    m = interpolate(model_a, model_b, interp)
    d = state_durations(m, labels)
    return synthesize_arrays(m, labels, d, n_frames=n_frames, relaxed=True,
                             temperature=temperature).speed


def relaxed_frames(model_a, model_b, labels, lo, hi) -> int:
    # durations are affine in interp, so the longest walk on [lo, hi] is at an end.
    lengths = [float(jnp.sum(soft_durations(state_durations(interpolate(model_a, model_b, t),
                                                             labels)))) for t in (lo, hi)]
    return round_up(max(lengths) + 8, 32)  # a multiple of 32: fewer compilations


@eqx.filter_jit
def relaxed_speed(
    model_a: GaitModel,
    model_b: GaitModel,
    interp: Float[ArrayLike, ""],
    labels: Int[ArrayLike, " steps"],
    *,
    n_frames: int,
    temperature: float = 0.25,
) -> Float[Array, ""]:
    """Steady walking speed (m/s) of the relaxed synthesis of ``interpolate(a, b, interp)``.

    Smooth in ``interp`` (durations enter through soft state boundaries), so ``jax.grad``
    gives ``d speed / d interp``. ``n_frames`` must cover the walk (a few frames more are fine:
    the walker stands after the last step).
    """
    return _relaxed_speed(model_a, model_b, interp, labels, n_frames, temperature)


@dataclass(frozen=True)
class SpeedFit:
    """Result of :func:`fit_interp_to_speed`.

    - `interp`: the interp found; `speed`: the relaxed walk's speed there (m/s).
    - `n_steps_taken`: Newton iterations.
    - `converged`: whether Newton (or the bisection on the bounds it falls back on) reached its
      tolerance; `result`: optimistix's message.
    """

    interp: float
    speed: float
    n_steps_taken: int
    converged: bool = True
    result: str = "successful"


def _outcome(sol) -> tuple[bool, str]:
    """(converged, optimistix's description) of a Solution, on the host."""
    ok = bool(sol.result == optx.RESULTS.successful)
    return ok, "successful" if ok else str(optx.RESULTS[sol.result])


def report_fit(ok: bool, what: str, throw: bool) -> None:
    import warnings

    from ..errors import ConvergenceError, ConvergenceWarning

    if ok:
        return
    if throw:
        raise ConvergenceError(what)
    warnings.warn(what, ConvergenceWarning, stacklevel=3)


def fit_interp_to_speed(
    model_a: GaitModel,
    model_b: GaitModel,
    target_speed: float,
    *,
    n_steps: int = 6,
    first_foot: FirstFoot = "left",
    init: float = 0.5,
    bounds: tuple[float, float] = (-2.0, 3.0),
    temperature: float = 0.25,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int = 50,
    throw: bool = True,
) -> SpeedFit:
    """The interp at which the synthesized walk of ``interpolate(a, b, interp)`` has a speed.

    Solves ``relaxed_speed(a, b, interp) = target_speed`` by Newton's method
    (``optimistix.root_find``, derivative by autodiff through the relaxed path), with iterates
    clipped to ``bounds``.

    **Arguments:**

    - `model_a`, `model_b`: the two single models (e.g. slow and fast of one subject).
    - `target_speed`: m/s.
    - `n_steps`, `first_foot`: the walk used to measure the speed.
    - `init`, `bounds`: start and clipping box of the search.
    - `temperature`: softness (frames) of the relaxed state boundaries.
    - `rtol`, `atol`: Newton's tolerances on interp (default: 1e-4 for float32 models, whose
      speed is only resolved to ~1e-6 m/s, 1e-8 for float64).

    - `throw`: raise :class:`jaxgait.errors.ConvergenceError` when Newton does not converge
      (else the :class:`SpeedFit` says so, with a ConvergenceWarning).

    **Returns:** :class:`SpeedFit`.

    **Raises:** :class:`jaxgait.ConfigurationError` when the target is outside the speeds the
    two models reach over ``bounds`` (the message gives that range).

    ```python
    fit = fit_interp_to_speed(slow, fast, 1.4)
    walk = synthesize(interpolate(slow, fast, fit.interp), n_steps=6)
    ```
    """
    if model_a.batch_shape or model_b.batch_shape:
        raise ShapeError("fit_interp_to_speed takes two single models (vmap for banks)")
    labels = jnp.asarray(
        walk_labels(n_steps, first_foot, model_a.step_names, model_a.trained_steps))
    n_frames = relaxed_frames(model_a, model_b, labels, *bounds)
    dtype = model_a.mean.dtype
    target = jnp.asarray(target_speed, dtype)
    default_tol = 1e-4 if jnp.finfo(dtype).bits <= 32 else 1e-8
    rtol = default_tol if rtol is None else rtol
    atol = default_tol if atol is None else atol

    def speed_at(t):
        return float(relaxed_speed(model_a, model_b, jnp.asarray(t, dtype), labels,
                                   n_frames=n_frames, temperature=temperature))

    # Far extrapolation can make a walk undefined (variances so small that MLPG's float32
    # system is singular: NaN, seen at interp -2 on trained synthetic models): such a bound
    # moves towards ``init`` until the speed is defined, and the user is told.
    bounds = tuple(float(b) for b in bounds)
    ends = []
    for i, b in enumerate(bounds):
        v, moved = speed_at(b), b
        for _ in range(8):
            if np.isfinite(v):
                break
            moved = 0.5 * (moved + float(init))
            v = speed_at(moved)
        if not np.isfinite(v):
            raise ConfigurationError(
                f"fit_interp_to_speed: the walk of these two models is undefined (NaN) from "
                f"interp {b:g} to {moved:g}; check the models (jaxgait info) or narrow bounds=")
        if moved != b:
            warnings.warn(
                f"fit_interp_to_speed: the walk is undefined (NaN) at interp {b:g} (variances "
                f"too small for float32 MLPG that far out); searching up to {moved:g} instead",
                stacklevel=2)
            bounds = (moved, bounds[1]) if i == 0 else (bounds[0], moved)
        ends.append(v)
    lo, hi = min(ends), max(ends)
    if not lo <= float(target_speed) <= hi:
        raise ConfigurationError(
            f"a speed of {float(target_speed):g} m/s cannot be reached: these two models walk "
            f"at {lo:.2f} to {hi:.2f} m/s for interp in [{bounds[0]:g}, {bounds[1]:g}] "
            "(widen bounds= to extrapolate further)")
    objective = _SpeedError(n_frames, float(temperature))
    sol = _root_find(objective, (model_a, model_b, labels, target), jnp.asarray(init, dtype),
                     bounds, rtol, atol, max_steps)
    ok, result = _outcome(sol)
    n_steps = int(sol.stats["num_steps"])
    if not ok:
        # The relaxed speed wiggles by about 1 % between interps 0.005 apart (soft durations
        # in float32), where Newton can cycle until max_steps; the target is bracketed by the
        # bounds (checked above), and bisection on that bracket cannot cycle.
        t_b, ok_b, k = _bisect(objective, (model_a, model_b, labels, target), bounds, dtype,
                               rtol, atol, max_steps)
        n_steps += k
        if ok_b:
            sol = eqx.tree_at(lambda x: x.value, sol, jnp.asarray(t_b, dtype))
            ok, result = True, "successful (bisection)"
    t = sol.value
    speed = relaxed_speed(model_a, model_b, t, labels, n_frames=n_frames, temperature=temperature)
    fit = SpeedFit(float(t), float(speed), n_steps, ok, result)
    report_fit(ok, f"fit_interp_to_speed: Newton did not converge, nor bisection ({result}), after "
                f"{fit.n_steps_taken} steps; last interp {fit.interp:.4f} gives "
                f"{fit.speed:.3f} m/s for a target of {float(target_speed):g}", throw)
    return fit


class _SpeedError(eqx.Module):
    """``relaxed_speed(a, b, t) - target`` whose JVP is computed by reverse mode.

    Newton linearises its function in forward mode, but the MLPG solve has a custom VJP (an
    adjoint solve) and no JVP rule; for a scalar input one reverse pass gives the same
    derivative. The models are constants here. A module with static fields, so that repeated
    fits share one compilation.
    """

    n_frames: int = eqx.field(static=True)
    temperature: float = eqx.field(static=True)

    def _value(self, t, args):
        a, b, labels, target = args
        return _relaxed_speed(a, b, t, labels, self.n_frames, self.temperature) - target

    def __call__(self, t, args):
        @jax.custom_jvp
        def value(t, args):
            return self._value(t, args)

        @value.defjvp
        def _jvp(primals, tangents):
            t, args = primals
            v, slope = jax.value_and_grad(self._value)(t, args)
            return v, slope * tangents[0]

        return value(t, args)


def _bisect(fn, args, bounds, dtype, rtol, atol, max_steps):
    """Bisection of ``fn`` (increasing in interp on average) on ``bounds``, on the host:
    ``(interp, converged, steps)``; converged when the bracket is narrower than the tolerance
    (a sign change, even at a jump of ``fn``)."""
    lo, hi = (float(b) for b in bounds)
    f_lo = float(fn(jnp.asarray(lo, dtype), args))
    for k in range(1, int(max_steps) + 1):
        mid = 0.5 * (lo + hi)
        f_mid = float(fn(jnp.asarray(mid, dtype), args))
        if (f_mid < 0) == (f_lo < 0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
        if hi - lo <= atol + rtol * abs(mid):
            return 0.5 * (lo + hi), True, k
    return 0.5 * (lo + hi), False, int(max_steps)


@eqx.filter_jit
def _root_find(fn, args, y0, bounds, rtol, atol, max_steps):
    lo, hi = bounds
    return optx.root_find(
        fn, optx.Newton(rtol=rtol, atol=atol), y0, args,
        options={"lower": jnp.asarray(lo, y0.dtype), "upper": jnp.asarray(hi, y0.dtype)},
        max_steps=max_steps, throw=False,  # the outcome is read by fit_interp_to_speed
    )


# ------------------------------------------------------------------ estimation
def _observations_and_labels(model: GaitModel, motion, labels, steps, return_boundaries=False):
    """Features of an observed walk in the model's convention (see :mod:`jaxgait.data._prepare`)."""
    from ..data._prepare import convert_take
    from ..motion._rig import nearest_rotations

    boundaries = None
    if hasattr(motion, "motion") and hasattr(motion, "boundaries"):  # a SynthesizedWalk
        if labels is None and steps is None:
            labels, boundaries = motion.labels, np.asarray(motion.boundaries)
        motion = motion.motion
    if labels is None:
        if steps is None:
            from ..data._steps import detect_steps

            steps = detect_steps(motion, feet=model.feet)
        labels = getattr(steps, "labels", steps)
        if hasattr(steps, "boundaries"):
            boundaries = np.asarray(steps.boundaries)
    idx = np.asarray([model.step_index(s) if isinstance(s, str) else int(s) for s in labels],
                     dtype=np.int32)
    if boundaries is None:
        boundaries = np.array([0, motion.n_frames])
    frames = nearest_rotations(model.source_frames)
    static, rel, _ = convert_take(motion, boundaries, frames, model.joint_names)
    static = jnp.asarray(static, model.mean.dtype)
    obs = delta_features(static, windows=model.windows)
    # pad to a multiple of 128 frames (masked), so walks of similar length share one compilation
    n = obs.shape[0]
    padded = round_up(n, _PAD)
    obs = jnp.concatenate([obs, jnp.zeros((padded - n, obs.shape[1]), obs.dtype)], axis=0)
    mask = jnp.arange(padded) < n
    if return_boundaries:
        known = len(rel) == len(idx) + 1  # step boundaries of the walk (else only its ends)
        return obs, mask, jnp.asarray(idx), (np.asarray(rel) if known else None)
    return obs, mask, jnp.asarray(idx)


_PAD = 128


def _log_likelihood(model: GaitModel, labels, obs, mask, max_duration):
    from ..hsmm._forward_backward import hsmm_log_likelihood

    return hsmm_log_likelihood(model.chain(labels), obs, max_duration=max_duration, mask=mask)


def _max_duration(model_list, labels, n_frames: int | None = None) -> int:
    """The longest state duration the HSMM must consider: mean + 4 sd over the models the
    search can visit, and never more than a state of the observed walk can last
    (``frames - states + 1``: every other state takes at least one frame). Without that cap an
    extrapolated model (interp -2) asks for durations of thousands of frames."""
    longest = max(float(jnp.max(m.chain(labels).duration_mean + 4 * jnp.sqrt(
        m.chain(labels).duration_variance))) for m in model_list)
    d = round_up(longest, 8)
    if n_frames is not None:
        n_states = len(labels) * model_list[0].n_states
        d = min(d, round_up(max(n_frames - n_states + 1, 1), 8))
    return int(max(d, 8))


_MEMORY_LIMIT = 2e9  # bytes: estimate_* refuse to go beyond (issue: never an allocation failure)


def _check_memory(obs, labels, model: GaitModel, max_duration: int, what: str) -> None:
    """Refuse, with what to change, a likelihood whose working arrays would exceed 2 GB.

    The HSMM forward-backward with its gradient keeps a few ``(frames, states, max_duration)``
    arrays; 8 of them is a measured upper bound (benchmarks/bench_memory.py)."""
    n_states = len(labels) * model.n_states
    need = 8.0 * obs.shape[0] * n_states * max_duration * obs.dtype.itemsize
    if need > _MEMORY_LIMIT:
        raise ConfigurationError(
            f"{what} would need about {need / 1e9:.1f} GB ({obs.shape[0]} frames x {n_states} "
            f"states x max_duration {max_duration}); pass a smaller max_duration= (the "
            "longest state duration to consider, frames) or a shorter walk"
        )


def _with_variance(model: GaitModel, variance) -> GaitModel:
    return eqx.tree_at(lambda m: m.variance, model, variance)


class _InterpObjective(eqx.Module):
    """``-log p(O | interpolate(a, b, t)) / scale`` (max_duration static: one compilation).

    With ``fixed_variance`` the observation variances are those of ``interpolate(a, b, 0.5)``
    for every ``t`` (see :func:`estimate_interp`).
    """

    max_duration: int = eqx.field(static=True)
    fixed_variance: bool = eqx.field(static=True, default=True)

    def __call__(self, t, args):
        a, b, labels, obs, mask, scale = args
        m = interpolate(a, b, t)
        if self.fixed_variance:
            m = _with_variance(m, interpolate(a, b, 0.5).variance)
        return -_log_likelihood(m, labels, obs, mask, self.max_duration) / scale


def _rate_durations(chain_mean, chain_var, step_frames, n_states):
    """State durations that fill each observed step: ``d_s = m_s + rho_i v_s`` with
    ``rho_i = (T_i - sum m) / sum v`` per step (HTS's rate control, per step), smoothly
    kept above one frame."""
    from ._synthesis import soft_durations

    m = chain_mean.reshape(-1, n_states)
    v = chain_var.reshape(-1, n_states)
    rho = (step_frames - m.sum(-1)) / v.sum(-1)
    return soft_durations((m + rho[:, None] * v).reshape(-1))


class _TrajectoryObjective(eqx.Module):
    """``-(log p(step lengths | t) + log N(c; c_bar(t), R^-1)) / scale``.

    The walk's step lengths ``T_i`` are observed (its boundaries); each step's state durations
    fill it by rate control, the frame-level Gaussians follow with soft state boundaries
    (smooth in ``t``), and the static trajectory ``c`` is scored by the trajectory HMM's
    density (:func:`jaxgait.hsmm._mlpg.trajectory_log_density`). The step lengths are scored by
    their Gaussians ``N(T_i; sum_s m_s, sum_s v_s)`` (the step's duration pdf, states
    independent).

    ``c_bar(t)`` is always the MLPG mean of ``interpolate(a, b, t)`` with that model's own
    variances: the trajectory synthesis makes at ``t``. With ``fixed_variance`` only the
    density's precision ``R = W^T P W`` is held at interp 0.5 (its log-determinant would
    otherwise pull towards the tighter extrapolated model). Holding the variances inside
    ``c_bar`` too (before 2026-12-15) scored a walk against a trajectory synthesis never makes
    (the MLPG mean depends on the static / delta variance ratios), and the estimate made up
    for it by over-extrapolating: errors -0.14 at interp -1 and +0.15 at 2 on the 3-subject
    database of tests/test_estimate_trained.py, 0.043 at most with this ``c_bar``.
    """

    fixed_variance: bool = eqx.field(static=True, default=False)
    temperature: float = eqx.field(static=True, default=0.25)

    def __call__(self, t, args):
        from ..hsmm._features import window_valid_mask
        from ..hsmm._mlpg import mlpg, trajectory_log_density
        from ..motion._root import boundary_responsibilities
        from ._synthesis import duration_pmf_mean

        a, b, labels, obs, mask, step_frames, scale = args
        m = interpolate(a, b, t)
        chain = m.chain(labels)
        dm = duration_pmf_mean(chain.duration_mean, chain.duration_variance, m.max_duration)
        dv = chain.duration_variance
        n_s = m.n_states
        step_m = dm.reshape(-1, n_s).sum(-1)
        step_v = dv.reshape(-1, n_s).sum(-1)
        dur_ll = jnp.sum(-0.5 * (step_frames - step_m) ** 2 / step_v - 0.5 * jnp.log(step_v))
        d = _rate_durations(dm, dv, step_frames, n_s)
        n = obs.shape[0]
        resp = boundary_responsibilities(jnp.cumsum(d), n, self.temperature)
        mean = resp @ chain.mean
        var = resp @ chain.variance
        score_var = (resp @ interpolate(a, b, 0.5).chain(labels).variance
                     if self.fixed_variance else var)
        # c_bar(t): MLPG of the walk's frames as synthesis solves it, the padding beyond the
        # walk decoupled (window rows with a tap there carry nothing, padded static rows a unit
        # prior at 0), the same decoupling trajectory_log_density applies with n_valid
        n_valid = jnp.sum(mask)
        n_static = m.n_static
        rows = jnp.repeat(window_valid_mask(n, m.windows, n_valid=n_valid.astype(jnp.int32)),
                          n_static, axis=1)
        pad = (jnp.arange(n) >= n_valid)[:, None] & (jnp.arange(mean.shape[1]) < n_static)
        c_bar = mlpg(jnp.where(pad | ~rows, 0.0, mean),
                     jnp.where(pad, 1.0, jnp.where(rows, var, jnp.inf)), windows=m.windows)
        # log N(c; c_bar, R^-1) = log N(c - c_bar; 0, R^-1): the density of the residual with
        # zero frame means has its own mean at 0 (R from score_var)
        ll = trajectory_log_density(obs[:, :n_static] - c_bar, jnp.zeros_like(mean), score_var,
                                    windows=m.windows, n_valid=n_valid)
        return -(ll + dur_ll) / scale


class _MixObjective(eqx.Module):
    max_duration: int = eqx.field(static=True)
    fixed_variance: bool = eqx.field(static=True, default=True)

    def __call__(self, u, args):
        bank, labels, obs, mask, scale = args
        m = mix(bank, _affine(u), check_sum=False)
        if self.fixed_variance:
            n = bank.batch_shape[0]
            m = _with_variance(m, mix(bank, jnp.full((n,), 1.0 / n, m.mean.dtype)).variance)
        return -_log_likelihood(m, labels, obs, mask, self.max_duration) / scale


def _affine(u):
    return jnp.concatenate([1.0 - jnp.sum(u, keepdims=True), u])


@eqx.filter_jit
def _interp_grid(objective, grid, args):
    # one grid point at a time: the memory of one likelihood, whatever grid_points is
    return jax.lax.map(lambda t: objective(t, args), grid)


@eqx.filter_jit
def _minimise(fn, y0, args, max_steps, rtol, atol):
    # the outcome is read by the caller (estimate_interp / estimate_mix: _outcome, report_fit)
    return optx.minimise(fn, optx.BFGS(rtol=rtol, atol=atol), y0, args, max_steps=max_steps,
                         throw=False)


def _fixed(variances: str) -> bool:
    if variances not in ("fixed", "interpolated"):
        raise ConfigurationError(
            f"variances must be 'fixed' or 'interpolated', got {variances!r}"
        )
    return variances == "fixed"


def estimate_interp(
    model_a: GaitModel,
    model_b: GaitModel,
    motion: Motion,
    *,
    labels: Sequence[str] | Int[ArrayLike, " steps"] | None = None,
    steps=None,
    bounds: tuple[float, float] = (-2.0, 3.0),
    grid_points: int = 21,
    max_duration: int | None = None,
    variances: Variances = "fixed",
    objective: Objective = "auto",
    max_steps: int = 64,
    throw: bool = False,
) -> float:
    """The interp that best explains an observed walk: ``argmax_t log p(O | interpolate(a, b, t))``.

    ``O`` are the delta features of the motion's exponential maps; the HSMM likelihood sums
    over every segmentation of the walk's label sequence. A grid over ``bounds`` finds the
    basin, BFGS (optimistix) refines it.

    **Arguments:**

    - `model_a`, `model_b`: single models.
    - `motion`: the observed walk: a :class:`jaxgait.SynthesizedWalk` (its own steps are
      used), or a recorded :class:`Motion` on any rig with the models' joints (converted into
      the models' convention, see :mod:`jaxgait.data._prepare`).
    - `labels` / `steps`: its step labels (names or indices), or a segmentation with
      ``.labels``; default ``detect_steps(motion)``.
    - `bounds`, `grid_points`: the coarse scan.
    - `max_duration`: longest state duration the HSMM considers (default from the models).
    - `variances`: ``"fixed"`` (default): the observation variances are held at those of
      ``interpolate(a, b, 0.5)`` for every ``t``, so only the means and the duration pdfs
      move with ``t`` (eq. 1 is a statement about means). ``"interpolated"``: the full
      likelihood of ``interpolate(a, b, t)``. Why fixed: a synthesized (MLPG mean) walk has
      residuals far smaller than the model variances, so the full likelihood is dominated by
      its log-determinant term and drifts towards whichever model has the tighter variances
      (measured on trained models: about 0.9 x the true interp, and the wrong basin at -1);
      with fixed variances the recovery error stays under 0.1 over -1 .. 2 (measured
      numbers under `objective`). A *recorded* take varies as much as the training takes, and
      there the full likelihood is the one to maximise: ``objective="hsmm",
      variances="interpolated"`` orders Bandai-Namco dataset-2's takes by their recorded speed
      with Spearman 0.95 / 0.84 / 0.80 in its three actor groups, against 0.92 / 0.74 / 0.79
      with the defaults, which place each take near its own style's model
      (notebooks/speed_ordering.py).
    - `objective`: ``"hsmm"``: the HSMM likelihood above, summed over every segmentation;
      ``"trajectory"``: the trajectory HMM's likelihood (Zen, Tokuda & Kitamura 2007) of the
      walk's static trajectory, ``log N(c; c_bar(t), R(t)^-1)`` with ``R = W^T P W`` and
      ``c_bar`` the MLPG mean of ``interpolate(a, b, t)``, the frame-level pdfs aligned to the
      walk's own step boundaries (per-step rate control), plus the step lengths'
      log-likelihood, computed in O(frames) from MLPG's banded factor
      (:func:`jaxgait.hsmm._mlpg.trajectory_log_density`); ``"auto"`` (default): the trajectory
      objective when the walk's step boundaries are known (a SynthesizedWalk, or ``steps=``
      with boundaries), else the HSMM one. Why: the HSMM objective scores frame means, but an
      MLPG walk is smoothed away from them, more so the further one extrapolates; the
      trajectory objective scores exactly the smoothed trajectory. With ``"fixed"`` variances
      the trajectory objective holds only the density's precision ``R`` at interp 0.5; its
      mean ``c_bar(t)`` is the MLPG mean of ``interpolate(a, b, t)`` with that model's own
      variances, the trajectory synthesis makes. Measured on walks synthesized at -1 .. 2 by
      the adapted slow/fast models of every subject of a 3-subject synthetic database
      (tests/test_estimate_trained.py's): largest recovery error 0.043 (trajectory) against
      0.081 (HSMM); until 2026-12-15 ``c_bar`` was solved with the held variances too,
      and the trajectory objective over-extrapolated to make up for it (0.149 there).
      With ``variances="interpolated"`` the trajectory objective's log det R term pulls
      towards the tighter extrapolated model and lands in the wrong basin (errors up to 2.7,
      measured before that change), so the variances stay fixed by default for both
      objectives.
    - `max_steps`: BFGS iterations; `throw`: raise :class:`jaxgait.errors.ConvergenceError`
      when BFGS stops before its tolerance (default: a ConvergenceWarning, and the iterate).
    - `max_duration` defaults to what the models can visit, capped at what a state of the
      observed walk can last, and the working memory is checked before anything runs (a
      ConfigurationError names what to change beyond 2 GB).

    **Returns:** the estimated interp (float).

    ```python
    t = estimate_interp(slow, fast, synthesize(interpolate(slow, fast, 0.5), n_steps=6))
    ```
    """
    if objective not in ("auto", "hsmm", "trajectory"):
        raise ConfigurationError(
            f"objective must be 'auto', 'hsmm' or 'trajectory', got {objective!r}")
    obs, mask, lab, bounds_obs = _observations_and_labels(model_a, motion, labels, steps,
                                                          return_boundaries=True)
    if objective == "auto":
        objective = "hsmm" if bounds_obs is None else "trajectory"
    dtype = model_a.mean.dtype
    if objective == "trajectory":
        if bounds_obs is None:
            raise ConfigurationError(
                "objective='trajectory' needs the walk's step boundaries: pass a "
                "SynthesizedWalk, or steps= (a segmentation with .boundaries)")
        fn = _TrajectoryObjective(_fixed(variances))
        extra = (jnp.asarray(np.diff(bounds_obs), dtype),)
    else:
        # Default max_duration covers the durations of every model the search can visit.
        ends = [interpolate(model_a, model_b, t) for t in bounds]
        max_duration = max_duration or _max_duration([model_a, model_b, *ends], lab,
                                                     int(np.sum(np.asarray(mask))))
        _check_memory(obs, lab, model_a, max_duration, "estimate_interp")
        fn = _InterpObjective(max_duration, _fixed(variances))
        extra = ()
    grid = jnp.linspace(bounds[0], bounds[1], grid_points, dtype=dtype)
    one = jnp.ones((), dtype)
    vals = _interp_grid(fn, grid, (model_a, model_b, lab, obs, mask, *extra, one))
    best = int(jnp.nanargmin(vals))
    t0 = grid[best]
    scale = jnp.abs(vals[best]) + 1.0
    tol = 1e-5 if jnp.finfo(dtype).bits <= 32 else 1e-8
    sol = _minimise(fn, t0, (model_a, model_b, lab, obs, mask, *extra, scale),
                    int(max_steps), tol, tol)
    t = float(sol.value)
    ok, result = _outcome(sol)
    ok = ok and np.isfinite(t)
    report_fit(ok, f"estimate_interp: BFGS did not converge ({result}); returning "
                f"{t if np.isfinite(t) else float(t0):.4f} (the best grid point is "
                f"{float(t0):.4f})", throw)
    return t if np.isfinite(t) else float(t0)


def estimate_mix(
    model_bank: GaitModel,
    motion: Motion,
    *,
    labels: Sequence[str] | Int[ArrayLike, " steps"] | None = None,
    steps=None,
    max_duration: int | None = None,
    variances: Variances = "fixed",
    max_steps: int = 128,
    throw: bool = False,
) -> np.ndarray:
    """The mixing weights that best explain an observed walk (maximum HSMM likelihood).

    ``w_hat = argmax_w log p(O | mix(bank, w))`` over affine weights ``w = (1 - sum(u), u)``
    (so they sum to one; extrapolation allowed), by BFGS (optimistix) from uniform weights.

    **Arguments:**

    - `model_bank`: a bank with one ``models`` axis.
    - `motion`, `labels`, `steps`, `max_duration`, `variances`, `max_steps`, `throw`: as in
      :func:`estimate_interp` (``"fixed"``: the variances of the equal-weight mix).

    **Returns:** `(models,)` weights summing to one.

    ```python
    w = estimate_mix(bank, walk)   # (9,) weights of the bank's models, summing to one
    ```
    """
    if len(model_bank.batch_shape) != 1:
        raise ShapeError(f"estimate_mix needs a bank with one models axis; got "
                         f"{model_bank.batch_shape}")
    n = model_bank.batch_shape[0]
    obs, mask, lab = _observations_and_labels(model_bank[0], motion, labels, steps)
    max_duration = max_duration or _max_duration([model_bank[i] for i in range(n)], lab,
                                                 int(np.sum(np.asarray(mask))))
    _check_memory(obs, lab, model_bank[0], max_duration, "estimate_mix")
    objective = _MixObjective(max_duration, _fixed(variances))
    dtype = model_bank.mean.dtype
    u0 = jnp.full((n - 1,), 1.0 / n, dtype)
    scale = jnp.abs(objective(u0, (model_bank, lab, obs, mask, jnp.ones((), dtype)))) + 1.0
    tol = 1e-5 if jnp.finfo(dtype).bits <= 32 else 1e-8
    sol = _minimise(objective, u0, (model_bank, lab, obs, mask, scale), int(max_steps), tol, tol)
    w = np.asarray(_affine(sol.value))
    ok, result = _outcome(sol)
    report_fit(ok, f"estimate_mix: BFGS did not converge ({result}); returning its last "
                f"weights {np.round(w, 4).tolist()}", throw)
    return w
