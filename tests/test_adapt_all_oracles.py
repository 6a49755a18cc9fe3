"""adapt / adapt_all / adaptive_training against oracles composed from their tested pieces.

The pieces (posterior statistics, CMLLR / CSMAPLR and duration fits, MAP) have their own
oracles in test_training_oracles.py and test_adaptation.py. What these tests check is the
rest, which no other fast test ran: the EM rounds of a group's adaptation (the variance floor,
the warm starts, the per-round likelihoods, the MAP step), every group of a chunked, padded
``adapt_all`` adapted exactly as alone, its bank, its progress reports, and the canonical
M-step of adaptive training: the statistics of ``A o + b`` and of ``(d - delta) / alpha``
summed over groups by plain loops, then the closed-form update. All float64, on three
subjects of a known two-step-model HSMM whose features and durations each subject sees
through its own affine maps.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _gait_fakes import sample_alternating_take

import jaxgait
from jaxgait import AdaptationConfig, GaitTransform, apply_transform
from jaxgait.errors import ConfigurationError, ConvergenceWarning
from jaxgait.internal import (
    TrainingTake,
    fit_cmllr,
    fit_duration_transform,
    gait_statistics,
    identity_transform,
    make_batch,
    map_update,
)
from jaxgait.internal import _adaptation_module as _ad
from jaxgait.internal import _progress_module as _progress

STATIC = ((1.0,),)  # one window: the features are the static values themselves
NAMES = ("a", "b")
MEAN = np.array([[[3.0, -2.0, 1.0], [4.5, 0.5, -3.0], [-1.0, 3.5, 2.0], [2.0, 2.0, -4.0],
                  [-3.5, -1.0, 0.5]],
                 [[-2.5, 4.0, -1.5], [0.5, -3.5, 3.0], [5.0, 1.0, 1.0], [-4.0, -2.5, -2.0],
                  [1.5, 4.5, 3.5]]])
SD = np.broadcast_to(np.array([0.15, 0.25, 0.2]), MEAN.shape).copy()
SD[0, 0] = 1e-4  # one nearly constant state: SAT's default variance floor binds there
DM = np.array([[3.0, 5.0, 4.0, 6.0, 3.5], [4.5, 3.0, 5.5, 4.0, 6.5]])
DV = np.array([[1.0, 2.0, 1.5, 2.5, 1.2], [1.8, 1.0, 2.2, 1.5, 3.0]])
MAX_D = 24
# each subject: features o = A^-1 (x - b) of the known model's x; durations alpha d + delta
SUBJECTS = {
    "s0": (np.array([[1.3, 0.1, 0.0], [0.0, 0.8, 0.05], [0.1, 0.0, 1.1]]),
           np.array([0.6, -0.4, 0.3]), 1.25, 0.5),
    "s1": (np.array([[0.75, 0.0, 0.1], [0.05, 1.25, 0.0], [0.0, -0.1, 0.9]]),
           np.array([-0.5, 0.5, -0.2]), 0.8, 0.0),
    "s2": (np.eye(3), np.zeros(3), 1.0, 0.0),
}
TAKES_PER_SUBJECT = (3, 3, 2)


def _take(rng, a, b, alpha, delta) -> TrainingTake:
    return sample_alternating_take(rng, MEAN, SD, DM, DV, MAX_D, feature_map=(a, b),
                                   duration_map=(alpha, delta))


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(21)
    names = ("j0",)
    skel = jaxgait.Skeleton(names, (-1,), rng.normal(size=(1, 3)))
    model = jaxgait.GaitModel(DM.copy(), DV.copy(), MEAN.copy(), np.broadcast_to(
        np.array([0.15, 0.25, 0.2]) ** 2, MEAN.shape).copy(), skel, fps=30.0,
        step_names=NAMES, windows=STATIC)
    groups = {k: [_take(rng, *SUBJECTS[k]) for _ in range(n)]
              for k, n in zip(SUBJECTS, TAKES_PER_SUBJECT)}
    frames = 32 * -(-max(t.n_frames for g in groups.values() for t in g) // 32)
    batches = {k: make_batch(g, windows=STATIC, dtype=jnp.float64, n_frames=frames, n_steps=4,
                             n_takes=3) for k, g in groups.items()}
    return dict(model=model, groups=groups, batches=batches)


_statistics = eqx.filter_jit(gait_statistics)
_fit_cmllr = eqx.filter_jit(fit_cmllr)
_fit_durations = eqx.filter_jit(fit_duration_transform)


def _adapt_oracle(average, batch, cfg):
    """One group's adaptation from the pieces: ``rounds`` times the statistics under the
    current adapted model (variances floored at ``variance_floor_ratio`` x the average's
    smallest per dimension), the CMLLR and duration transforms re-fitted from the current
    one; then the statistics of the final model and, with ``map_tau``, MAP and the floor.
    Returns (model, transform, log-likelihood per frame after each round and at the end,
    whether the floor bound)."""
    floor = cfg.variance_floor_ratio * np.asarray(average.variance).min(axis=(0, 1))
    bound = []

    def adapted(t):
        m = apply_transform(average, t)
        bound.append(bool((np.asarray(m.variance) < floor).any()))
        return m.replace(variance=jnp.maximum(m.variance, floor))

    tol = cfg.solver_tolerance
    t = identity_transform(average, cfg.blocking)
    lls = []
    for _ in range(cfg.rounds):
        stats = _statistics(adapted(t), batch, max_duration=cfg.max_duration, block_size=3)
        lls.append(float(stats.log_likelihood) / float(stats.n_frames))
        a, bias, bad_a = _fit_cmllr(average, stats, regression=cfg.regression,
                                    prior_weight=cfg.prior_weight,
                                    min_class_occupancy=cfg.min_class_occupancy, init=t,
                                    rtol=tol, atol=tol, max_steps=cfg.solver_max_steps)
        ds, db, bad_d = _fit_durations(average, stats, regression=cfg.regression,
                                       prior_weight=cfg.duration_prior_weight, tolerance=tol,
                                       max_steps=cfg.solver_max_steps)
        t = GaitTransform(a, bias, ds, db, bad_a + bad_d)
    model = adapted(t)
    stats = _statistics(model, batch, max_duration=cfg.max_duration)
    lls.append(float(stats.log_likelihood) / float(stats.n_frames))
    if cfg.map_tau is not None:
        model = map_update(model, stats, tau=cfg.map_tau, duration_tau=cfg.map_duration_tau,
                           min_duration_variance=cfg.min_duration_variance,
                           variances=cfg.map_variances)
        model = model.replace(variance=jnp.maximum(model.variance, floor))
    return model, t, np.array(lls), any(bound)


CFG = AdaptationConfig(max_duration=MAX_D, regression="step", rounds=2, prior_weight=5.0,
                       min_class_occupancy=30.0, variance_floor_ratio=0.9,
                       solver_tolerance=1e-9)


def _close(x, y, rtol=1e-6, atol=1e-9, what=""):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol,
                               err_msg=what)


def test_adapt_all_adapts_every_group_as_the_oracle_does(problem, monkeypatch):
    """Three groups in chunks of two (the second chunk padded with a copy): each group's
    model, transform and per-round likelihoods are the oracle's; the bank shares the average
    skeleton; the progress bar and the callback count each real group once; ``adapt`` of one
    group is that group's model."""
    avg, groups = problem["model"], problem["groups"]
    bars = []

    class Bar:
        def __init__(self, total, **kwargs):
            self.total, self.n, self.closed = total, 0, False
            bars.append(self)

        def update(self, k):
            self.n += k

        def close(self):
            self.closed = True

    monkeypatch.setattr(_progress, "progress_bar", Bar)
    reported = []
    details = jaxgait.adapt_all_details(avg, None, groups=groups, config=CFG, group_chunk=2,
                                        progress=True,
                                        callback=lambda done, total: reported.append(
                                            (done, total)))
    assert details.keys == list(groups)
    assert reported == [(1, 3), (2, 3), (3, 3)]  # the padding copy is not counted
    assert [(b.total, b.n, b.closed) for b in bars] == [(3, 3, True)]
    bank = details.bank
    assert bank.batch_shape == (3,)
    for name in ("offsets", "end_site_offsets", "source_frames"):
        got = np.asarray(getattr(bank, name))
        assert got.shape == (3, *np.shape(getattr(avg, name))), name
        _close(got, np.broadcast_to(np.asarray(getattr(avg, name)), got.shape), what=name)
    _close(bank.stride_scale, np.full(3, float(avg.stride_scale)))
    floors = []
    for i, key in enumerate(details.keys):
        model, t, lls, bound = _adapt_oracle(avg, problem["batches"][key], CFG)
        floors.append(bound)
        for name in ("mean", "variance", "duration_mean", "duration_variance"):
            _close(getattr(bank[i], name), getattr(model, name), what=f"{key} {name}")
        for name in ("A", "bias", "duration_scale", "duration_bias"):
            _close(getattr(details.transforms, name)[i], getattr(t, name),
                   what=f"{key} transform {name}")
        assert int(details.transforms.n_unconverged[i]) == int(t.n_unconverged) == 0
        _close(details.loglik_per_round[i], lls, rtol=1e-9, what=f"{key} log-likelihoods")
    assert any(floors)  # the variance floor of the adapted models took part
    one = jaxgait.adapt(avg, groups["s1"], config=CFG)
    for name in ("mean", "variance", "duration_mean", "duration_variance"):
        _close(getattr(one, name), getattr(bank[1], name), rtol=1e-8, what=f"adapt {name}")


def test_adapt_all_counts_the_fits_that_stopped_early(problem):
    """One solver step: fits stop early, and each group's count is the oracle's (the feature
    fits' plus the duration fits'), warned with the groups that have one named."""
    avg, groups = problem["model"], problem["groups"]
    cfg = AdaptationConfig(**{**CFG.__dict__, "solver_max_steps": 1, "rounds": 1})
    with pytest.warns(ConvergenceWarning, match="adapt_all: optimistix stopped") as rec:
        details = jaxgait.adapt_all_details(avg, None, groups=groups, config=cfg)
    counts = [int(_adapt_oracle(avg, problem["batches"][k], cfg)[1].n_unconverged)
              for k in groups]
    assert max(counts) > 1  # more than one fit of a group stopped early
    assert [int(c) for c in details.transforms.n_unconverged] == counts
    bad = [(k, c) for k, c in zip(groups, counts) if c > 0]
    message = str(rec[0].message)
    assert f"in {sum(counts)} transform fits of {len(bad)} of 3 groups" in message, message
    assert "(" + ", ".join(f"{k}: {c}" for k, c in bad) + ")" in message, message


def test_report_unconverged_names_each_group_with_a_count():
    """A count of one is reported, zero is not; more than eight groups are cut with '...'."""
    with pytest.warns(ConvergenceWarning) as rec:
        _ad.report_unconverged(np.array([0, 1, 3]), ["a", "b", "c"], "adapt_all")
    message = str(rec[0].message)
    assert "in 4 transform fits of 2 of 3 groups (b: 1, c: 3)" in message, message
    with pytest.warns(ConvergenceWarning) as rec:
        _ad.report_unconverged(np.ones((10, 1)), [f"g{i}" for i in range(10)], "x")
    message = str(rec[0].message)
    assert "of 10 of 10 groups (g0: 1," in message and "g7: 1 ...)" in message, message
    assert "g8" not in message
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _ad.report_unconverged(np.zeros(3), ["a", "b", "c"], "x")  # nothing to say


def test_group_progress_goes_to_the_innermost_sink():
    calls = []
    _ad._GROUP_SINKS.extend([lambda: calls.append("outer"), lambda: calls.append("inner")])
    try:
        _ad._group_done(None)
    finally:
        del _ad._GROUP_SINKS[-2:]
    assert calls == ["inner"]
    _ad._group_done(None)  # no sink: nothing happens


@pytest.mark.parametrize("chunk", [0, -1, 1.5, True])
def test_group_chunk_must_be_a_positive_integer(problem, chunk):
    with pytest.raises(ConfigurationError, match="group_chunk"):
        jaxgait.adapt_all(problem["model"], None, groups=problem["groups"], config=CFG,
                          group_chunk=chunk)
    with pytest.raises(ConfigurationError, match="group_chunk"):
        jaxgait.adaptive_training(problem["model"], problem["groups"], config=CFG,
                                  group_chunk=chunk)


def _sat_oracle(canonical, batches, cfg, floor):
    """One SAT iteration by plain loops: each group's transform (its adaptation without MAP),
    the statistics under the transformed canonical model, those of A o + b per block row and
    of (d - delta) / alpha per state summed over groups, then the closed-form update (states
    seen in at most one frame / occurrence keep theirs; the variance floor, the duration
    variance floor and the one-frame duration mean floor)."""
    no_map = AdaptationConfig(**{**cfg.__dict__, "map_tau": None})
    m_, n_, f_ = canonical.mean.shape
    occ = np.zeros((m_, n_))
    s1 = np.zeros((m_, n_, f_))
    s2 = np.zeros((m_, n_, f_))
    d0 = np.zeros((m_, n_))
    d1 = np.zeros((m_, n_))
    d2 = np.zeros((m_, n_))
    ll = frames = 0.0
    for batch in batches:
        _, t, _, _ = _adapt_oracle(canonical, batch, no_map)
        stats = _statistics(apply_transform(canonical, t), batch, max_duration=cfg.max_duration,
                            block_size=3)
        x = np.asarray(stats.blocks)  # (M, N, blocks, 4, 4): sums of gamma [o; 1][o; 1]^T
        a, b = np.asarray(t.A), np.asarray(t.bias)  # (M, blocks, 3, 3), (M, blocks, 3)
        ll += float(stats.log_likelihood)
        frames += float(stats.n_frames)
        chi = np.asarray(stats.duration)
        alpha, delta = np.asarray(t.duration_scale), np.asarray(t.duration_bias)
        for m in range(m_):
            for s in range(n_):
                occ[m, s] += x[m, s, 0, 3, 3]
                for blk in range(x.shape[2]):
                    for r in range(3):
                        w = np.append(a[m, blk, r], b[m, blk, r])  # row r of [A b]
                        s1[m, s, 3 * blk + r] += w @ x[m, s, blk, :, 3]
                        s2[m, s, 3 * blk + r] += w @ x[m, s, blk] @ w
                for d in range(1, chi.shape[-1] + 1):
                    y = (d - delta[m]) / alpha[m]
                    d0[m, s] += chi[m, s, d - 1]
                    d1[m, s] += chi[m, s, d - 1] * y
                    d2[m, s] += chi[m, s, d - 1] * y * y
    mean, var = np.array(canonical.mean), np.array(canonical.variance)
    dm, dv = np.array(canonical.duration_mean), np.array(canonical.duration_variance)
    bound = False
    for m in range(m_):
        for s in range(n_):
            if occ[m, s] > 1.0:
                mean[m, s] = s1[m, s] / occ[m, s]
                raw = s2[m, s] / occ[m, s] - mean[m, s] ** 2
                bound |= bool((raw < floor).any())
                var[m, s] = np.maximum(raw, floor)
            if d0[m, s] > 1.0:
                dm[m, s] = max(d1[m, s] / d0[m, s], 1.0)
                dv[m, s] = max(d2[m, s] / d0[m, s] - (d1[m, s] / d0[m, s]) ** 2,
                               cfg.min_duration_variance)
    new = canonical.replace(mean=jnp.asarray(mean), variance=jnp.asarray(var),
                            duration_mean=jnp.asarray(dm), duration_variance=jnp.asarray(dv))
    return new, ll / frames, bound


def test_adaptive_training_is_the_m_step_of_the_transformed_statistics(problem):
    """Two SAT iterations (the default) in chunks of two groups, the variance floor at its
    default (1e-3 x the starting model's smallest variance per dimension): the canonical
    model and the log-likelihood per frame each iteration reports are the loop oracle's."""
    avg = problem["model"]
    cfg = AdaptationConfig(**{**CFG.__dict__, "variance_floor_ratio": 0.1})
    reported = []
    canonical = jaxgait.adaptive_training(avg, problem["groups"], config=cfg, group_chunk=2,
                                          callback=lambda it, ll: reported.append((it, ll)))
    assert [it for it, _ in reported] == [0, 1]
    floor = 1e-3 * np.asarray(avg.variance).min(axis=(0, 1))
    model, bounds = avg, []
    for it in range(2):
        model, ll, bound = _sat_oracle(model, list(problem["batches"].values()), cfg, floor)
        bounds.append(bound)
        np.testing.assert_allclose(reported[it][1], ll, rtol=1e-9)
    # the default floor binds for the nearly constant state (in the second iteration, once
    # its variance, no longer broad, keeps the neighbours' frames out of its posterior)
    assert any(bounds), bounds
    for name in ("mean", "variance", "duration_mean", "duration_variance"):
        _close(getattr(canonical, name), getattr(model, name), rtol=1e-5, what=name)
    # the durations moved: the subjects' duration transforms are not the identity
    assert np.abs(np.asarray(canonical.duration_mean) - DM).max() > 1e-3


def test_map_groups_vmaps_chunks_and_never_a_single_group(problem):
    """Chunks of several groups are vmapped (and padded with copies, cut off again); chunks
    of one group, or one group, run unbatched (XLA:CPU crashes on some vmapped while loops
    of size 1); every way gives each group its own result."""
    batches = _ad.stack_batches(list(problem["groups"].values()), STATIC, jnp.float64)
    seen = []

    def fn(b):
        seen.append(type(b.observations).__name__ == "BatchTracer")
        return b.observations.sum() * b.weight.sum()

    want = np.array([float(np.asarray(b.observations).sum() * np.asarray(b.weight).sum())
                     for b in (jax.tree_util.tree_map(lambda x, i=i: x[i], batches)
                               for i in range(3))])
    for chunk, batched in ((1, False), (2, True), (3, True), (8, True)):
        seen.clear()
        out = _ad.map_groups(fn, batches, chunk)
        _close(out, want, rtol=1e-12, what=f"chunk {chunk}")
        assert seen and all(s == batched for s in seen), (chunk, seen)
    one = jax.tree_util.tree_map(lambda x: x[:1], batches)
    seen.clear()
    _close(_ad.map_groups(fn, one, 4), want[:1], rtol=1e-12)
    assert seen == [False]


def test_stack_batches_pads_to_the_callers_shape(problem):
    """``pad=(frames, steps, takes)`` is each axis's minimum; without it the frames round up
    to 32, the steps to 4, and a group has at least 3 takes (weight-0 copies)."""
    groups = list(problem["groups"].values())
    longest = max(t.n_frames for g in groups for t in g)
    plain = _ad.stack_batches(groups, STATIC, jnp.float64)
    assert plain.observations.shape == (3, 3, 32 * -(-longest // 32), 3)
    assert plain.labels.shape == (3, 3, 4)
    np.testing.assert_array_equal(np.asarray(plain.weight), [[1, 1, 1], [1, 1, 1], [1, 1, 0]])
    padded = _ad.stack_batches(groups, STATIC, jnp.float64, pad=(longest + 70, 7, 5))
    assert padded.observations.shape == (3, 5, longest + 70, 3)
    assert padded.labels.shape == (3, 5, 7)
    small = _ad.stack_batches(groups, STATIC, jnp.float64, pad=(1, 1, 1))
    assert small.observations.shape == plain.observations.shape  # never below the data


def test_the_default_longest_duration_covers_the_models_means(problem):
    """``max_duration=None``: at least 2.5 x the model's longest mean state duration (rounded
    up to 4), and at least what the takes need."""
    from jaxgait.internal import max_duration_for

    avg, takes = problem["model"], problem["groups"]["s0"]
    need = max_duration_for(takes, avg.n_states)
    long = avg.replace(duration_mean=avg.duration_mean.at[1, 2].set(30.0))
    assert _ad.resolve_config(long, [takes], None).max_duration == max(need, 76)
    assert need < 76
    assert _ad.resolve_config(avg, [takes], None).max_duration == max(need, 20)


def test_a_bank_refuses_a_model_index_outside_it(problem):
    """``bank[i]`` for i outside the bank raises IndexError (JAX clamps out-of-range indices:
    ``bank[3]`` of 3 models used to return the last one); negative indices and slices work;
    a single model has no models axis to index."""
    one = problem["model"]
    models = [one.replace(mean=one.mean + k) for k in range(3)]
    bank = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *models)
    assert bank.batch_shape == (3,)
    for i in (0, 1, 2, -1, -3, np.int64(2)):
        _close(bank[i].mean, models[int(i)].mean, rtol=0, atol=0)
    assert bank[1:].batch_shape == (2,)
    for bad in (3, -4, np.int32(7)):
        with pytest.raises(IndexError, match="out of range for a bank of 3 models"):
            bank[bad]
    with pytest.raises(IndexError, match="more model indices"):
        bank[0, 0]
    with pytest.raises(IndexError, match="a single model has none"):
        one[0]
