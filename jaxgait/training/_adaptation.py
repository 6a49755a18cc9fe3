"""Adapting the average model to groups of takes: :class:`AdaptationConfig`, :func:`adapt` (one
group), :func:`adapt_all` (every group, padded to one shape and mapped in vmapped chunks, compiled
once), :func:`select_model`. The transform maths is in :mod:`._transforms`, adaptive training in
:mod:`._sat`, the whole paper pipeline in :mod:`._pipeline`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._buckets import round_up
from .._types import Array, Blocking, Regression
from ..data._takes import TrainingTake, as_training_takes, convert_takes
from ..data._validation import validate_training_takes
from ..errors import ConfigurationError
from ..model._model import GaitModel
from ._em import MIN_DURATION_VARIANCE, max_duration_for, stride_scale_of
from ._statistics import TakeBatch, gait_statistics, make_batch
from ._transforms import (
    DURATION_PRIOR_WEIGHT,
    MAP_DURATION_TAU,
    MAP_TAU,
    MIN_CLASS_OCCUPANCY,
    PRIOR_WEIGHT,
    GaitTransform,
    apply_transform,
    block_size_of,
    fit_cmllr,
    fit_duration_transform,
    identity_transform,
    map_update,
)

__all__ = [
    "AdaptationConfig",
    "adapt",
    "adapt_all",
    "adapt_all_details",
    "AdaptationDetails",
    "select_model",
]


# ------------------------------------------------------------------------------- adaptation
@dataclass(frozen=True)
class AdaptationConfig:
    """Options of the adaptation (static: changing one recompiles).

    - `blocking`: feature blocks of the CMLLR transform: "joint" (3x3 per joint and window,
      the default: cheap and natural for exp maps), "window" (static/delta/delta-delta) or
      "full".
    - `regression`: "global" or "step" (CSMAPLR tree root -> step models by occupancy).
    - `prior_weight`: CSMAPLR prior weight (frames); `duration_prior_weight`: for durations.
    - `min_class_occupancy`: frames a step-model class needs for its own transform.
    - `rounds`: EM rounds of transform estimation.
    - `map_tau`, `map_duration_tau`: MAP prior weights (``None``: no MAP);
      `map_variances`: also MAP-update the variances (off by default: with a few takes per
      group they overfit, held-out likelihood drops).
    - `max_duration`: longest state duration (frames); ``None`` (the default): from the takes
      being adapted (``max_duration_for``), and at least 2.5 x the model's longest mean state
      duration.
    - `variance_floor_ratio`: adapted variances are floored per dimension at this ratio of
      the smallest variance the average model has in that dimension.
    - `solver_tolerance`, `solver_max_steps`: of the optimistix BFGS transform fits (default
      tolerance: 1e-4 for float32 models, which BFGS reaches in float32 arithmetic, 1e-8 for
      float64); a fit also counts as converged when its Newton decrement is at the dtype's
      resolution (:func:`jaxgait.training._solvers.converged`), and the others are reported.
    """

    max_duration: int | None = None
    blocking: Blocking = "joint"
    regression: Regression = "step"
    prior_weight: float = PRIOR_WEIGHT
    duration_prior_weight: float = DURATION_PRIOR_WEIGHT
    min_class_occupancy: float = MIN_CLASS_OCCUPANCY
    rounds: int = 3
    map_tau: float | None = MAP_TAU
    map_duration_tau: float = MAP_DURATION_TAU
    map_variances: bool = False
    min_duration_variance: float = MIN_DURATION_VARIANCE
    variance_floor_ratio: float = 0.1
    solver_tolerance: float | None = None
    solver_max_steps: int = 100


def _tolerance(config: AdaptationConfig, model: GaitModel) -> float:
    if config.solver_tolerance is not None:
        return float(config.solver_tolerance)
    return 1e-4 if jnp.finfo(model.mean.dtype).bits <= 32 else 1e-8


def _fit_transform(average, stats, config: AdaptationConfig, init):
    a, bias, n_bad = fit_cmllr(
        average,
        stats,
        regression=config.regression,
        prior_weight=config.prior_weight,
        min_class_occupancy=config.min_class_occupancy,
        init=init,
        rtol=_tolerance(config, average),
        atol=_tolerance(config, average),
        max_steps=config.solver_max_steps,
    )
    ds, db, n_bad_d = fit_duration_transform(
        average, stats, regression=config.regression, prior_weight=config.duration_prior_weight,
        tolerance=_tolerance(config, average), max_steps=config.solver_max_steps,
    )
    return GaitTransform(a, bias, ds, db, n_bad + n_bad_d)


def adapt_group(average: GaitModel, batch: TakeBatch, config: AdaptationConfig):
    """Adapt ONE model to ONE group of takes: transform EM rounds, then MAP."""
    bsz = block_size_of(average, config.blocking)
    ident = identity_transform(average, config.blocking)

    floor = config.variance_floor_ratio * jnp.min(average.variance, axis=(0, 1))

    def transformed(transform):
        model = apply_transform(average, transform)
        return eqx.tree_at(lambda x: x.variance, model, jnp.maximum(model.variance, floor))

    def one_round(transform, _):
        model = transformed(transform)
        stats = gait_statistics(model, batch, max_duration=config.max_duration, block_size=bsz)
        new = _fit_transform(average, stats, config, transform)
        return new, stats.log_likelihood / stats.n_frames  # a group has frames (validated)

    transform, lls = jax.lax.scan(one_round, ident, None, length=config.rounds)
    model = transformed(transform)
    stats = gait_statistics(model, batch, max_duration=config.max_duration)
    if config.map_tau is not None:
        model = map_update(
            model,
            stats,
            tau=config.map_tau,
            duration_tau=config.map_duration_tau,
            min_duration_variance=config.min_duration_variance,
            variances=config.map_variances,
        )
        model = eqx.tree_at(lambda x: x.variance, model, jnp.maximum(model.variance, floor))
    lls = jnp.concatenate([lls, (stats.log_likelihood / stats.n_frames)[None]])
    return model, transform, lls


def _bank_of(average: GaitModel, params) -> GaitModel:
    """A bank sharing ``average``'s skeleton, from stacked (mean, var, dur mean, dur var)."""
    mean, _, _, _ = params
    g = len(mean)  # groups
    offsets = jnp.broadcast_to(average.offsets, (g,) + average.offsets.shape)
    es = jnp.broadcast_to(average.end_site_offsets, (g,) + average.end_site_offsets.shape)
    frames = jnp.broadcast_to(average.source_frames, (g,) + average.source_frames.shape)
    scale = jnp.broadcast_to(average.stride_scale, (g,))
    return eqx.tree_at(
        lambda x: (x.mean, x.variance, x.duration_mean, x.duration_variance, x.offsets,
                   x.end_site_offsets, x.source_frames, x.stride_scale),
        average,
        (*params, offsets, es, frames, scale),
    )


# Progress of a running adapt_all: the compiled program calls _group_done once per group (a
# host callback, the same function in every compilation, so nothing recompiles); it reports to
# the innermost sink pushed here by adapt_all_details, and does nothing when there is none.
_GROUP_SINKS: list[Callable[[], None]] = []


def _group_done(_) -> None:
    if _GROUP_SINKS:
        _GROUP_SINKS[-1]()


@eqx.filter_jit
def _adapt_groups(average, batches: TakeBatch, config: AdaptationConfig, group_chunk: int):
    def one(b):
        # only non-empty arrays cross lax.map (zero-size leaves break its batching reshape)
        model, transform, lls = adapt_group(average, b, config)
        jax.debug.callback(_group_done, lls)  # after the group's last round
        return (model.mean, model.variance, model.duration_mean, model.duration_variance), (
            transform, lls
        )

    params, (transforms, lls) = map_groups(one, batches, group_chunk)
    return _bank_of(average, params), transforms, lls


def check_group_chunk(group_chunk) -> None:
    """``group_chunk`` (groups vmapped at once) must be a positive integer."""
    if isinstance(group_chunk, bool) or not isinstance(group_chunk, int | np.integer) \
            or group_chunk < 1:
        raise ConfigurationError(
            f"group_chunk must be a positive integer (groups adapted at once), got "
            f"{group_chunk!r}")


def map_groups(fn, batches: TakeBatch, group_chunk: int):
    """``fn`` over the leading groups axis: vmapped ``group_chunk`` at a time (at most all the
    groups), scanned over chunks. Never vmaps over a size-1 axis (XLA:CPU in jax 0.10
    segfaults on the vmapped while loops of the fit there): chunks of one group are scanned
    unbatched, and the groups are padded with copies of the first ones to a multiple of the
    chunk rather than leaving a remainder. The chunking changes only speed and memory, never
    the results."""
    n = len(batches.weight)  # groups
    tree = jax.tree_util.tree_map
    chunk = min(group_chunk, n)
    if chunk == 1:
        return jax.lax.map(fn, batches)
    if chunk == n:
        return jax.vmap(fn)(batches)
    extra = -n % chunk  # < chunk <= n
    padded = tree(lambda x: jnp.concatenate([x, x[:extra]]), batches)
    out = jax.lax.map(fn, padded, batch_size=chunk)
    return tree(lambda x: x[:n], out)


def stack_batches(
    groups: Sequence[Sequence[TrainingTake]], windows, dtype, pad=None
) -> TakeBatch:
    t = round_up(max(tk.n_frames for g in groups for tk in g), 32)
    steps = round_up(max(len(tk.labels) for g in groups for tk in g), 4)
    # at least 3 takes per group (weight-0 copies): XLA:CPU (jax 0.10.2) segfaults running the
    # groups-vmapped adaptation when the inner takes axis has size 2
    k = max(3, max(len(g) for g in groups))
    if pad is not None:  # (frames, steps, takes) fixed by the caller: one compilation
        t, steps, k = max(t, pad[0]), max(steps, pad[1]), max(k, pad[2])
    batches = [
        make_batch(g, windows=windows, dtype=dtype, n_frames=t, n_steps=steps, n_takes=k)
        for g in groups
    ]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *batches)


def adapt(
    average_model: GaitModel,
    takes,
    *,
    config: AdaptationConfig | None = None,
    pad: tuple[int, int, int] | None = None,
) -> GaitModel:
    """Adapt the average model to one subject x style's takes (CSMAPLR + durations + MAP).

    A few EM rounds: posteriors under the current adapted model, transform re-fitted with
    optimistix on the auxiliary function, then MAP on top of the transformed model.

    **Arguments:**

    - `average_model`: one GaitModel (the average / canonical model).
    - `takes`: a sequence of :class:`TrainingTake` or of database ``Take`` objects
      (``.motion``, ``.steps``).
    - `config`: an :class:`AdaptationConfig` (default: its defaults; the longest state
      duration then comes from the takes).
    - `pad`: ``(frames, steps, takes)`` to pad to at least: calls with the same padding and
      config (e.g. a loop over subjects) share one compilation.

    **Returns:** the adapted GaitModel.

    ```python
    slow = jaxgait.adapt(average, [db.load(k) for k in db.takes(subject="s03", style="slow")])
    ```
    """
    details = _adapt_groups_of(average_model, {"the takes": takes}, config=config, pad=pad,
                               group_chunk=1, progress=False, callback=None,
                               what="adapt")
    return details.bank[0]


def resolve_config(average, groups, config) -> AdaptationConfig:
    """``config`` (default: ``AdaptationConfig()``) with its ``max_duration`` resolved."""
    if config is None:
        config = AdaptationConfig()
    if not isinstance(config, AdaptationConfig):
        raise ConfigurationError(
            f"config must be an AdaptationConfig, got {type(config).__name__}: e.g. "
            "config=jaxgait.AdaptationConfig(rounds=2, map_tau=None)")
    if config.max_duration is None:
        max_duration = max(
            max_duration_for([t for g in groups for t in g], average.n_states),
            round_up(2.5 * float(jnp.max(average.duration_mean)), 4),
        )
        config = dataclasses.replace(config, max_duration=int(max_duration))
    return config


def to_training_takes(takes, model: GaitModel) -> list[TrainingTake]:
    """Database takes (``.motion``, ``.steps``) into the model's convention; TrainingTakes kept."""
    raw = [t for t in takes if not isinstance(t, TrainingTake)]
    converted = iter(convert_takes(raw, step_names=model.step_names, model=model)[0]
                     if raw else [])
    return [t if isinstance(t, TrainingTake) else next(converted) for t in takes]


def _group_offsets(average: GaitModel, groups) -> tuple[np.ndarray, np.ndarray]:
    """Each group's own bone lengths: the skeleton of its first take that carries one."""
    offs, es = [], []
    for g in groups:
        skel = next((t.skeleton for t in g if getattr(t, "skeleton", None) is not None), None)
        same = skel is not None and skel.names == average.joint_names and \
            skel.end_site_offsets.shape == tuple(average.end_site_offsets.shape)
        offs.append(skel.offsets if same else np.asarray(average.offsets))
        es.append(skel.end_site_offsets if same else np.asarray(average.end_site_offsets))
    return np.stack(offs), np.stack(es)


def adapt_all(
    average_model: GaitModel,
    database,
    *,
    by: Sequence[str] = ("subject", "style"),
    groups: dict | None = None,
    group_chunk: int = 8,
    config: AdaptationConfig | None = None,
    pad: tuple[int, int, int] | None = None,
    progress: bool = False,
    callback: Callable[[int, int], None] | None = None,
) -> tuple[GaitModel, list[tuple]]:
    """Adapt the average model to every group (default: subject x style) in one compiled call.

    Groups are padded to a common shape (takes, frames, steps) and mapped in chunks of
    ``group_chunk`` (vmapped inside a chunk): the adaptation is compiled once, whatever the
    number of groups.

    **Arguments:**

    - `average_model`: one GaitModel.
    - `database`: a GaitDatabase or its path (or ``None`` with ``groups`` given).
    - `by`: the take-key fields that define a group, e.g. ``("subject", "style")`` or
      ``("style",)``.
    - `groups`: instead of a database, ``{key: [TrainingTake, ...]}``.
    - `progress`: a progress bar of the groups adapted (the compiled program reports each
      group as it finishes).
    - `callback`: called as ``callback(done, total)`` after each group.
    - `config`, `pad`: see :func:`adapt` (one :class:`AdaptationConfig` for every group).

    **Returns:** ``(bank, keys)``: a GaitModel with a leading `models` axis and the list of
    group keys (tuples of the ``by`` fields) in bank order: ``bank[keys.index(("s03",
    "slow"))]``. :func:`adapt_all_details` returns the transforms and likelihoods too.

    ```python
    bank, keys = jaxgait.adapt_all(average, "gait.h5")
    ```
    """
    details = adapt_all_details(average_model, database, by=by, groups=groups,
                                group_chunk=group_chunk, config=config, pad=pad,
                                progress=progress, callback=callback)
    return details.bank, details.keys


@dataclass(frozen=True)
class AdaptationDetails:
    """What :func:`adapt_all_details` returns.

    - `bank`: the adapted models (a GaitModel with a leading `models` axis).
    - `keys`: the group keys in bank order.
    - `transforms`: the fitted :class:`GaitTransform` of every group (leading `models` axis).
    - `loglik_per_round`: `(models, rounds)` each group's log-likelihood after every round.
    """

    bank: GaitModel
    keys: list
    transforms: GaitTransform
    loglik_per_round: Array


def adapt_all_details(
    average_model: GaitModel,
    database,
    *,
    by: Sequence[str] = ("subject", "style"),
    groups: dict | None = None,
    group_chunk: int = 8,
    config: AdaptationConfig | None = None,
    pad: tuple[int, int, int] | None = None,
    progress: bool = False,
    callback: Callable[[int, int], None] | None = None,
) -> AdaptationDetails:
    """:func:`adapt_all`, also returning every group's transforms and per-round likelihoods.

    The arguments are :func:`adapt_all`'s.

    **Returns:** an :class:`AdaptationDetails`.

    ```python
    details = jaxgait.adapt_all_details(average, "gait.h5")
    details.loglik_per_round[:, -1]          # each group's final log-likelihood
    ```
    """
    if groups is None:
        groups = _group_database(database, by, average_model)
    return _adapt_groups_of(average_model, groups, config=config, pad=pad,
                            group_chunk=group_chunk, progress=progress, callback=callback,
                            what="adapt_all")


def _adapt_groups_of(average_model, groups: dict, *, config, pad, group_chunk, progress,
                     callback, what: str) -> AdaptationDetails:
    """:func:`adapt_all_details` of ``{key: takes}`` (also :func:`adapt`'s one group)."""
    check_group_chunk(group_chunk)
    keys = list(groups)
    glist = [to_training_takes(groups[k], average_model) for k in keys]
    validate_training_takes([t for g in glist for t in g], n_states=average_model.n_states,
                            model=average_model)
    config = resolve_config(average_model, glist, config)
    batches = stack_batches(glist, average_model.windows, average_model.mean.dtype, pad)
    from .._progress import progress_bar

    total = len(keys)
    bar = progress_bar(total=total, desc="adapting", unit="group", disable=not progress)
    done = [0]

    def sink() -> None:  # once per group (chunks padded with copies report too: capped)
        if done[0] < total:
            done[0] += 1
            bar.update(1)
            if callback is not None:
                callback(done[0], total)

    _GROUP_SINKS.append(sink)
    try:
        bank, transforms, lls = _adapt_groups(
            average_model, batches, config, min(group_chunk, len(keys))
        )
        jax.effects_barrier()  # every callback has run
    finally:
        _GROUP_SINKS.remove(sink)
        bar.close()
    bank = _with_group_offsets(bank, average_model, glist)
    bank = bank.replace(training=training_settings(average_model, adaptation=config.__dict__,
                                           groups=len(keys)))
    report_unconverged(transforms.n_unconverged, keys, what)
    return AdaptationDetails(bank, keys, transforms, lls)


def training_settings(model: GaitModel, **stage) -> str:
    """The model's training record (json) with one more stage's settings."""
    import json

    from .._version import __version__

    record = json.loads(model.training) if model.training else {}
    record["jaxgait"] = __version__
    record.update(stage)
    return json.dumps(record, default=str)


def _with_group_offsets(bank: GaitModel, average: GaitModel, groups) -> GaitModel:
    """Each adapted model gets its group's own limb lengths and stride scale."""
    offs, es = _group_offsets(average, groups)
    scale = np.array([stride_scale_of(g) if any(t.rebuilt_path for t in g)
                      else float(average.stride_scale) for g in groups])
    return eqx.tree_at(lambda m: (m.offsets, m.end_site_offsets, m.stride_scale), bank,
                       (jnp.asarray(offs, bank.offsets.dtype),
                        jnp.asarray(es, bank.end_site_offsets.dtype),
                        jnp.asarray(scale, bank.stride_scale.dtype)))


def _group_database(database, by, model) -> dict:
    takes, _, _ = as_training_takes(database, style=None, model=model)
    groups: dict = {}
    for t in takes:
        k = tuple(getattr(t.key, f) for f in by)
        groups.setdefault(k, []).append(t)
    return groups


def select_model(bank: GaitModel, keys: Sequence[tuple], *key) -> GaitModel:
    """The model of group ``key`` (e.g. ``select_model(bank, keys, "s03", "slow")``)."""
    key = tuple(key)
    try:
        return bank[list(keys).index(key)]
    except ValueError:
        raise ConfigurationError(f"no model for {key}; the bank has {list(keys)[:6]}...") from None


def report_unconverged(n_unconverged, keys, what: str) -> None:
    """Warn (ConvergenceWarning) naming the groups whose transform fits did not converge."""
    import warnings

    from ..errors import ConvergenceWarning

    counts = np.asarray(n_unconverged).ravel()
    bad = [(k, int(c)) for k, c in zip(keys, counts) if c > 0]
    if bad:
        listed = ", ".join(f"{k}: {c}" for k, c in bad[:8]) + (" ..." if len(bad) > 8 else "")
        warnings.warn(
            f"{what}: optimistix stopped before its tolerance in {sum(c for _, c in bad)} "
            f"transform fits of {len(bad)} of {len(counts)} groups ({listed}); their last "
            "iterate is used. Raise solver_max_steps or loosen solver_tolerance "
            "(AdaptationConfig) if the adapted models look wrong.",
            ConvergenceWarning, stacklevel=3)
