"""Training the average gait model: features, initialisation, embedded HSMM EM (HERest -H).

Data flow: takes (motion + step segmentation) -> :func:`take_features` -> padded
:class:`TakeBatch` -> initial model from the segmentation (uniform split of each step into the
model's states, HInit-like) -> embedded EM: every take's label sequence becomes one
left-to-right chain (:meth:`GaitModel.chain`), its posteriors come from
:func:`jaxgait.hsmm_posterior`, sufficient statistics are summed over takes
(:class:`GaitStatistics`) and the closed-form updates give the next model.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._buckets import round_up
from .._types import Array
from .._version import __version__
from ..data._takes import TrainingTake, as_training_takes
from ..errors import ConfigurationError, TrainingDataError
from ..hsmm._duration import duration_log_pmf
from ..hsmm._features import delta_features_numpy
from ..model._model import HTS_WINDOWS, GaitModel
from ..motion._motion import Skeleton
from ._solvers import converged
from ._statistics import GaitStatistics, TakeBatch, gait_statistics, make_batch, take_features

__all__ = [
    "take_features",
    "TrainingTake",
    "TakeBatch",
    "GaitStatistics",
    "EMProgress",
    "initial_model",
    "fit_average_model",
    "train_average_model",
    "gait_statistics",
    "model_log_likelihood",
]

MIN_OCCUPANCY = 1.0
"""Frames (summed state posterior): a state seen in no more than this keeps its parameters in
an M-step, observations and durations alike (the default of every training entry point)."""
MIN_DURATION_VARIANCE = 1.0
"""Frames^2: the smallest state-duration variance training fits (one frame's spread: the
durations are whole frames)."""


# ---------------------------------------------------------------------------------- M-step
def _duration_q(mean, var, hist, max_duration):
    """sum_d hist[d] log p(d; mean, var) for ONE state."""
    # one state as a (1,) states axis: (1, max_duration) log pmf, summed against (max_duration,)
    return jnp.sum(hist * duration_log_pmf(mean[None], var[None], max_duration))


def update_durations(
    duration_mean: Array,
    duration_variance: Array,
    hist: Array,
    *,
    min_duration_variance: float,
    min_count: float,
) -> Array:
    """Duration M-step for ONE state: the best of {old, moments, optimistix BFGS} by Q.

    The Gaussian moment estimate is HTS's update; because durations are a discretised
    Gaussian normalised over ``1 .. max_dur``, it is not the exact maximiser, so the exact
    auxiliary function is maximised with BFGS from there, and the old parameters are kept if
    neither improves it (a generalised EM step: the likelihood cannot decrease). Also returns
    whether BFGS stopped before its tolerance (its iterate then competes as it is).
    """
    max_duration = len(hist)  # one state's (max_duration,) histogram
    dtype = duration_mean.dtype
    d = jnp.arange(1, max_duration + 1, dtype=dtype)
    count = hist.sum()
    safe = jnp.maximum(count, 1e-12)
    m_mom = jnp.sum(hist * d) / safe
    v_mom = jnp.maximum(jnp.sum(hist * d * d) / safe - m_mom**2, min_duration_variance)

    def neg_q(p, _):
        m, log_excess = p
        v = min_duration_variance + jnp.exp(log_excess)
        return -_duration_q(m, v, hist, max_duration) / safe

    y0 = (m_mom, jnp.log(jnp.maximum(v_mom - min_duration_variance, 1e-3)))
    tol = 1e-5 if jnp.finfo(dtype).bits <= 32 else 1e-8  # reachable in the model's dtype
    sol = optx.minimise(  # outcome returned and counted in EMProgress.unconverged_durations
        neg_q, optx.BFGS(rtol=tol, atol=tol), y0, max_steps=64, throw=False
    )
    m_opt = sol.value[0]
    v_opt = min_duration_variance + jnp.exp(sol.value[1])
    cands_m = jnp.stack([duration_mean, m_mom, m_opt])
    cands_v = jnp.stack([jnp.maximum(duration_variance, min_duration_variance), v_mom, v_opt])
    # A state whose durations are spread over the whole support has a flat auxiliary function
    # in the variance as it grows (the pmf tends to the uniform one), so BFGS wanders off to
    # 1e16 and runs that differ by rounding (one device or a mesh) end far apart. Beyond
    # (10 max_duration)^2 the pmf is uniform within 0.5 %: cap there (Q is unchanged at that
    # precision, and the model stays finite and reproducible).
    cands_v = jnp.minimum(cands_v, jnp.asarray((10.0 * max_duration) ** 2, dtype))
    qs = jax.vmap(lambda m, v: _duration_q(m, v, hist, max_duration))(cands_m, cands_v)
    qs = jnp.where(jnp.isfinite(qs), qs, -jnp.inf)
    best = jnp.argmax(qs)
    use = count > min_count
    return (
        jnp.where(use, cands_m[best], duration_mean),
        jnp.where(use, cands_v[best], duration_variance),
        use & ~converged(neg_q, sol, None),
    )


def observation_update(
    model: GaitModel,
    stats: GaitStatistics,
    variance_floor: Array,
    *,
    min_occupancy: float = MIN_OCCUPANCY,
) -> tuple[Array, Array]:
    """The means and variances of the closed-form M-step (see :func:`maximise`); states seen
    in no more than ``min_occupancy`` frames keep the model's. Shared by EM and by the
    canonical update of adaptive training (there on the transformed statistics)."""
    occ = stats.occupancy[..., None]
    have = occ > min_occupancy
    safe = jnp.maximum(occ, 1e-12)
    mean = stats.first / safe
    var = jnp.maximum(stats.second / safe - mean**2, variance_floor)
    return jnp.where(have, mean, model.mean), jnp.where(have, var, model.variance)


def maximise(
    model: GaitModel,
    stats: GaitStatistics,
    variance_floor: Array,
    *,
    min_occupancy: float = MIN_OCCUPANCY,
    min_duration_variance: float = MIN_DURATION_VARIANCE,
) -> GaitModel:
    """Closed-form EM update of one model from its statistics (states without data unchanged).

    Returns the new model (:func:`maximise_reporting` also returns how many states' duration
    BFGS stopped before its tolerance, see :func:`update_durations`).

    .. math::
        \\mu_s = \\frac{\\sum_t\\gamma_t(s) o_t}{\\sum_t\\gamma_t(s)},\\quad
        \\sigma^2_s = \\max\\Big(\\frac{\\sum_t\\gamma_t(s) o_t^2}{\\sum_t\\gamma_t(s)} - \\mu_s^2,
        \\ \\text{floor}\\Big)
    """
    return maximise_reporting(model, stats, variance_floor, min_occupancy=min_occupancy,
                              min_duration_variance=min_duration_variance)[0]


def maximise_reporting(
    model: GaitModel,
    stats: GaitStatistics,
    variance_floor: Array,
    *,
    min_occupancy: float = MIN_OCCUPANCY,
    min_duration_variance: float = MIN_DURATION_VARIANCE,
) -> tuple[GaitModel, Array]:
    """:func:`maximise`, and the number of states whose duration fit did not converge."""
    mean, var = observation_update(model, stats, variance_floor, min_occupancy=min_occupancy)
    upd = jax.vmap(
        jax.vmap(
            lambda m, v, h: update_durations(
                m, v, h, min_duration_variance=min_duration_variance, min_count=min_occupancy
            )
        )
    )
    dm, dv, bad = upd(model.duration_mean, model.duration_variance, stats.duration)
    new = eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance),
        model,
        (mean.astype(model.mean.dtype), var.astype(model.variance.dtype), dm, dv),
    )
    return new, jnp.sum(bad)


@eqx.filter_jit
def _em_step(model, batch, variance_floor, max_duration, min_occupancy, min_duration_variance,
             mesh=None):
    stats = gait_statistics(model, batch, max_duration=max_duration, mesh=mesh)
    new, n_bad = maximise_reporting(
        model,
        stats,
        variance_floor,
        min_occupancy=min_occupancy,
        min_duration_variance=min_duration_variance,
    )
    return new, stats, n_bad


@eqx.filter_jit
def _log_likelihood(model, batch, max_duration, mesh=None):
    stats = gait_statistics(model, batch, max_duration=max_duration, mesh=mesh)
    return stats.log_likelihood, stats.n_frames, stats.n_failed


def model_log_likelihood(
    model: GaitModel,
    takes: Sequence[TrainingTake] | TakeBatch,
    *,
    max_duration: int,
    pad_frames: int | None = None,
    pad_steps: int | None = None,
) -> tuple[float, float]:
    """Total and per-frame log-likelihood of takes under a model (forward-backward).

    **Arguments:**

    - `model`: one GaitModel; `takes`: prepared takes or a batch.
    - `max_duration`: longest state duration (frames).
    - `pad_frames`, `pad_steps`: pad to these sizes (one compilation for many calls).

    **Returns:** ``(total, per_frame)`` as floats; takes impossible under the model count as
    ``-inf``.
    """
    if not isinstance(takes, TakeBatch):
        takes = make_batch(takes, dtype=model.mean.dtype, windows=model.windows,
                           n_frames=pad_frames, n_steps=pad_steps)
    ll, nf, failed = _log_likelihood(model, takes, int(max_duration))
    if float(failed) > 0:
        return -math.inf, -math.inf
    return float(ll), float(ll) / max(float(nf), 1.0)


# ---------------------------------------------------------------------------- initialisation
def max_duration_for(takes: Sequence[TrainingTake], n_states: int, *, factor: float = 2.5) -> int:
    """A ``max_duration`` that covers the data: ``factor`` x the longest uniform state segment.

    Uses the longest step of the takes divided by ``n_states`` (the uniform-split state
    duration), times ``factor``, rounded up to a multiple of 4.
    """
    longest = max(int(np.max(np.diff(t.boundaries))) for t in takes)
    return round_up(max(math.ceil(factor * longest / n_states), 1), 4)


def initial_model(
    takes: Sequence[TrainingTake],
    skeleton: Skeleton,
    *,
    fps: float,
    n_states: int = 5,
    step_names: Sequence[str] | None = None,
    windows=HTS_WINDOWS,
    variance_floor_fraction: float = 0.01,
    min_duration_variance: float = MIN_DURATION_VARIANCE,
    min_variance: float = 1e-6,
    dtype=jnp.float32,
) -> GaitModel:
    """Initial model from the step segmentation: each step split uniformly into ``n_states``.

    Frame t of step i (frames ``[b_i, b_{i+1})``, length ``L``) goes to state
    ``floor(n_states * (t - b_i) / L)``; state means/variances are the moments of their frames
    (variance floored at ``variance_floor_fraction`` x the global variance), state durations the
    moments of the segment lengths. A step model without data gets the global mean/variance
    and the average state duration (and is reported by the EM as empty).
    """
    from ..data._steps import STEP_MODELS

    step_names = tuple(STEP_MODELS if step_names is None else step_names)
    n_m = len(step_names)
    feats, states, dur_ids, dur_len = [], [], [], []
    for t in takes:
        f = np.asarray(take_features_np(t.static, windows))
        b = np.asarray(t.boundaries)
        for i, lab in enumerate(np.asarray(t.labels)):
            lo, hi = int(b[i]), int(b[i + 1])
            n = hi - lo
            if n < n_states:
                raise TrainingDataError(
                    f"take {t.key}: step {i} ({step_names[int(lab)]}) has {n} frames, fewer "
                    f"than the {n_states} states of a step model; fix or drop the take"
                )
            s = (n_states * np.arange(n)) // n
            feats.append(f[lo:hi])
            states.append(int(lab) * n_states + s)
            counts = np.bincount(s, minlength=n_states)
            dur_ids.append(int(lab) * n_states + np.arange(n_states))
            dur_len.append(counts)
    x = np.concatenate(feats).astype(np.float64)
    sid = np.concatenate(states)
    n_tot = n_m * n_states
    cnt = np.bincount(sid, minlength=n_tot).astype(np.float64)
    s1 = np.zeros((n_tot, x.shape[1]))
    s2 = np.zeros((n_tot, x.shape[1]))
    np.add.at(s1, sid, x)
    np.add.at(s2, sid, x * x)
    gmean, gvar = x.mean(0), x.var(0)
    floor = np.maximum(variance_floor_fraction * gvar, min_variance)
    have = cnt > 1
    safe = np.maximum(cnt, 1)[:, None]
    mean = np.where(have[:, None], s1 / safe, gmean)
    var = np.where(have[:, None], np.maximum(s2 / safe - (s1 / safe) ** 2, floor), gvar + floor)
    did = np.concatenate(dur_ids)
    dl = np.concatenate(dur_len).astype(np.float64)
    dc = np.bincount(did, minlength=n_tot).astype(np.float64)
    d1 = np.bincount(did, weights=dl, minlength=n_tot)
    d2 = np.bincount(did, weights=dl * dl, minlength=n_tot)
    avg = dl.mean()
    dm = np.where(dc > 0, d1 / np.maximum(dc, 1), avg)
    dv = np.where(
        dc > 1, np.maximum(d2 / np.maximum(dc, 1) - dm**2, min_duration_variance),
        max(dl.var(), min_duration_variance),
    )
    shape = (n_m, n_states)
    return GaitModel(
        jnp.asarray(dm.reshape(shape), dtype),
        jnp.asarray(dv.reshape(shape), dtype),
        jnp.asarray(mean.reshape(shape + (-1,)), dtype),
        jnp.asarray(var.reshape(shape + (-1,)), dtype),
        skeleton,
        fps=fps,
        step_names=step_names,
        windows=windows,
    )


def take_features_np(static: np.ndarray, windows=HTS_WINDOWS) -> np.ndarray:
    """The delta features of a take on the host
    (:func:`jaxgait.hsmm._features.delta_features_numpy`)."""
    return delta_features_numpy(static, windows)


def global_variance_floor(batch: TakeBatch, fraction: float, min_variance: float = 1e-6) -> Array:
    """``fraction`` x the per-dimension variance of all valid frames of the batch, and at least
    ``min_variance`` (dimensions that never move, e.g. a fixed joint, would otherwise get a
    zero variance and infinite precisions)."""
    valid = (jnp.arange(batch.observations.shape[1])[None] < batch.n_frames[:, None])
    valid = valid & (batch.weight[:, None] > 0)
    w = valid[..., None].astype(batch.observations.dtype)
    n = jnp.maximum(w.sum((0, 1)), 1)
    m = (w * batch.observations).sum((0, 1)) / n
    v = (w * (batch.observations - m) ** 2).sum((0, 1)) / n
    return jnp.maximum(fraction * v, min_variance).astype(batch.observations.dtype)


# ------------------------------------------------------------------------------------- EM
def stride_scale_of(takes: Sequence[TrainingTake]) -> float:
    """``sum(recorded path) / sum(rebuilt path)`` of takes (1 when nothing was measured).

    The root of a synthesized walk is rebuilt from its stance feet; recordings whose stance
    feet slide travel further than that. This ratio, measured on the training takes
    themselves, scales the synthesized root's horizontal motion so that a model walks at the
    speed of its recordings (:attr:`GaitModel.stride_scale`)."""
    rec = sum(float(getattr(t, "recorded_path", 0.0)) for t in takes)
    reb = sum(float(getattr(t, "rebuilt_path", 0.0)) for t in takes)
    return rec / reb if reb > 0 and rec > 0 else 1.0


def resolve_feet(skeleton: Skeleton, feet=None):
    """``((left ankle, left toe?), (right ankle, right toe?))`` joint names of a skeleton."""
    from ..motion._feet import foot_joints

    try:
        fj = foot_joints(skeleton.names, skeleton.parents, skeleton.end_site_parents, feet=feet)
    except ConfigurationError:
        if feet is not None:
            raise
        return None  # not a legged skeleton (e.g. test data): synthesis will say so
    return tuple(
        tuple(skeleton.names[i] for i in (ankle, toe) if i is not None) for ankle, toe, _ in fj
    )


@dataclass(frozen=True)
class EMProgress:
    """What the EM reports after each iteration (given to the ``callback``)."""

    iteration: int
    log_likelihood: float
    per_frame: float
    relative_improvement: float
    empty_states: tuple[tuple[str, int], ...]
    failed_takes: int
    unconverged_durations: int = 0
    """States whose duration BFGS stopped before its tolerance in this iteration's M-step."""


def fit_average_model(
    takes: Sequence[TrainingTake],
    skeleton: Skeleton,
    *,
    fps: float,
    max_duration: int | None = None,
    max_iterations: int = 20,
    tolerance: float = 1e-4,
    variance_floor_fraction: float = 0.01,
    min_variance: float = 1e-6,
    min_duration_variance: float = MIN_DURATION_VARIANCE,
    min_occupancy: float = MIN_OCCUPANCY,
    n_states: int = 5,
    init: GaitModel | None = None,
    dtype=jnp.float32,
    callback: Callable[[EMProgress], None] | None = None,
    progress: bool = False,
    feet=None,
    mesh=None,
) -> tuple[GaitModel, list[EMProgress]]:
    """Initialise from the segmentation and run embedded EM; returns the model and history.

    Stops when the relative improvement of the total log-likelihood falls below
    ``tolerance`` or after ``max_iterations``. ``history[k].log_likelihood`` is the likelihood
    of the model *entering* iteration k (the last entry is the returned model's). The model
    records ``max_duration``, the step models the takes contain (``trained_steps``) and the foot
    joints (``feet``: the override given, else those found by name on ``skeleton``). ``mesh``:
    split the E-step's takes over the devices of a one-dimensional
    :class:`jax.sharding.Mesh` (:mod:`jaxgait._sharding`).
    """
    from ..data._validation import validate_training_takes

    for msg in validate_training_takes(
        takes, n_states=init.n_states if init is not None else n_states, model=init
    ):
        warnings.warn(msg, stacklevel=2)
    if max_duration is None:
        max_duration = max_duration_for(takes, n_states)
    model = init if init is not None else initial_model(
        takes, skeleton, fps=fps, n_states=n_states,
        variance_floor_fraction=variance_floor_fraction,
        min_duration_variance=min_duration_variance, min_variance=min_variance, dtype=dtype,
    )
    trained = tuple(
        n for i, n in enumerate(model.step_names)
        if any(int(lab) == i for t in takes for lab in np.asarray(t.labels))
    )
    if init is None:
        settings = {"jaxgait": __version__, "average": {
            "takes": len(takes), "max_iterations": max_iterations, "tolerance": tolerance,
            "variance_floor_fraction": variance_floor_fraction, "min_variance": min_variance,
            "min_duration_variance": min_duration_variance, "n_states": n_states,
            "max_duration": int(max_duration), "joints": len(skeleton.names)}}
        model = model.replace(max_duration=int(max_duration), trained_steps=trained,
                              feet=resolve_feet(skeleton, feet),
                              stride_scale=stride_scale_of(takes),
                              training=json.dumps(settings))
    batch = make_batch(takes, windows=model.windows, dtype=model.mean.dtype)
    floor = global_variance_floor(batch, variance_floor_fraction, min_variance)
    history: list[EMProgress] = []
    bar = None
    if progress:
        from .._progress import progress_bar as tqdm

        # one tick per likelihood evaluated: each EM iteration's, and the final model's
        bar = tqdm(total=max_iterations + 1, desc="EM (average model)", leave=False)
    prev = None
    for it in range(max_iterations + 1):
        if it < max_iterations:
            new, stats, n_bad = _em_step(
                model, batch, floor, int(max_duration), float(min_occupancy),
                float(min_duration_variance), mesh,
            )
        else:  # the last model's likelihood
            ll, nf, failed = _log_likelihood(model, batch, int(max_duration), mesh)
            stats, n_bad = None, 0
        if stats is not None:
            ll, nf, failed = stats.log_likelihood, stats.n_frames, stats.n_failed
            occ = np.asarray(stats.occupancy)
        ll = float(ll)
        rel = math.inf if prev is None else (ll - prev) / max(abs(prev), 1e-30)
        empty = ()
        if stats is not None:
            empty = tuple(
                (model.step_names[m], int(s))
                for m, s in zip(*np.nonzero(occ <= min_occupancy))
            )
        rep = EMProgress(it, ll, ll / max(float(nf), 1.0), rel, empty, int(failed), int(n_bad))
        if rep.unconverged_durations:
            from ..errors import ConvergenceWarning

            warnings.warn(
                f"EM iteration {it}: the duration BFGS of {rep.unconverged_durations} states "
                "stopped before its tolerance; each keeps the best of its old parameters, the "
                "moment estimate and the BFGS iterate by the EM auxiliary function, so the "
                "likelihood still cannot decrease", ConvergenceWarning, stacklevel=2)
        history.append(rep)
        if callback is not None:
            callback(rep)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loglik_per_frame=f"{rep.per_frame:.3f}")
        if int(failed) == batch.n_takes and it == 0:
            raise TrainingDataError(
                "no take is possible under the initial model: increase max_duration "
                f"(now {max_duration})"
            )
        if stats is None or (prev is not None and rel < tolerance):
            break
        prev = ll
        model = new
    if bar is not None:
        bar.close()
    return model, history


def train_average_model(
    database,
    *,
    style: str | None = "normal",
    subjects: Sequence[str] | None = None,
    max_duration: int | None = None,
    max_iterations: int = 20,
    tolerance: float = 1e-4,
    variance_floor_fraction: float = 0.01,
    min_duration_variance: float = MIN_DURATION_VARIANCE,
    dtype=jnp.float32,
    callback: Callable[[EMProgress], None] | None = None,
    progress: bool = True,
    joints: Sequence[str] | None = None,
    feet=None,
    mesh=None,
) -> GaitModel:
    """Train the average (reference) gait model on all subjects' takes of one style.

    HTS's HInit/HRest/HERest -H equivalent: uniform-segmentation initialisation from the step
    labels, then embedded EM over whole takes until the relative log-likelihood improvement is
    below ``tolerance`` or ``max_iterations`` is reached.

    **Arguments:**

    - `database`: a :class:`jaxgait.GaitDatabase` (open), the path of one, or a list of
      Take-like objects (``.key.subject``, ``.key.style``, ``.motion``, ``.steps``).
    - `style`: which style's takes to use (the paper: "normal"); ``None`` for all takes.
    - `subjects`: restrict to these subjects (default all).
    - `max_duration`: longest state duration in frames (default: 2.5 x the longest
      uniform-split state segment of the data, see ``max_duration_for``).
    - `variance_floor_fraction`: variance floor per dimension as a fraction of the global
      variance; `min_duration_variance`: in frames^2.
    - `callback`: called with an :class:`EMProgress` after every iteration;
      `progress`: show a tqdm bar.
    - `joints`: the joints to model (default: :func:`jaxgait.locomotion_joints` of the takes,
      common to all of them; see :mod:`jaxgait.data._prepare`).
    - `feet`: foot joints override, e.g. ``("LeftFoot", "RightFoot")`` (default: by name).
    - `mesh`: a one-dimensional :class:`jax.sharding.Mesh`: the E-step's takes are split over
      its devices (same models as one device up to the order of sums).

    Takes are converted as :mod:`jaxgait.data._prepare` describes: mapped onto one joint set, cut to
    their labelled steps, heading removed per stride, rotations relative to the takes' mean
    pose (the model's ``source_frames``).

    **Returns:** a GaitModel (no leading ``models`` axes).

    ```python
    average = jaxgait.train_average_model("gait.h5", style="normal", max_iterations=3)
    ```
    """
    takes, skeleton, fps = as_training_takes(database, style=style, subjects=subjects,
                                              joints=joints, feet=feet)
    model, _ = fit_average_model(
        takes, skeleton, fps=fps, max_duration=max_duration, max_iterations=max_iterations,
        tolerance=tolerance, variance_floor_fraction=variance_floor_fraction,
        min_duration_variance=min_duration_variance, dtype=dtype, callback=callback,
        progress=progress, feet=feet, mesh=mesh,
    )
    return model
