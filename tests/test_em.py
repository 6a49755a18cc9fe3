"""Embedded EM of the average model: statistics vs per-take posteriors, monotone likelihood,
held-out improvement, empty states, variance floors, features."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _gait_fakes import M, N, sample_take, skeleton

import jaxgait
from jaxgait import EMProgress, fit_average_model, hsmm_posterior, take_features
from jaxgait.internal import (
    TrainingTake,
    gait_statistics,
    global_variance_floor,
    initial_model,
    make_batch,
    max_duration_for,
    model_log_likelihood,
    stride_scale_of,
    take_features_np,
)

J = 2


@pytest.fixture(scope="module")
def fake():
    rng = np.random.default_rng(11)
    mean = 0.5 * rng.normal(size=(M, N, 3 * J))
    dur = rng.uniform(2.5, 5, size=(M, N))
    takes = [sample_take(rng, mean, dur, noise=0.2)[0] for _ in range(10)]
    return dict(rng=rng, skel=skeleton(J, rng), takes=takes, mean=mean, dur=dur)


def test_statistics_match_unpadded_posteriors(fake):
    """Padded, vmapped, chunk-scanned statistics == each take alone through hsmm_posterior."""
    takes = fake["takes"][:2]
    model = initial_model(takes, fake["skel"], fps=30.0, dtype=jnp.float64)
    maxd = max_duration_for(takes, N)
    # 3 padded takes (one of weight 0), frames padded by 7, two chunks of 2 (scan + padding)
    batch = make_batch(takes, dtype=jnp.float64, n_frames=max(t.n_frames for t in takes) + 7,
                       n_takes=3)
    stats = eqx.filter_jit(gait_statistics)(model, batch, max_duration=maxd, block_size=3,
                                            chunk=2)
    occ = np.zeros((M, N))
    first = np.zeros((M, N, 9 * J))
    second = np.zeros((M, N, 9 * J))
    blocks = np.zeros((M, N, 3 * J, 4, 4))
    dur = np.zeros((M, N, maxd))
    ll = 0.0
    for t in takes:
        obs = take_features_np(t.static)
        post = hsmm_posterior(model.chain(jnp.asarray(t.labels)), jnp.asarray(obs),
                              max_duration=maxd)
        post = jax.tree_util.tree_map(np.asarray, post)
        g = np.asarray(post.state_occupancy)
        xi = np.concatenate([obs.reshape(len(obs), -1, 3), np.ones((len(obs), 3 * J, 1))], -1)
        for i, lab in enumerate(t.labels):  # plain loops: the oracle
            for n in range(N):
                gs = g[:, i * N + n]
                occ[lab, n] += gs.sum()
                first[lab, n] += gs @ obs
                second[lab, n] += gs @ obs**2
                blocks[lab, n] += np.einsum("t,tbi,tbj->bij", gs, xi, xi)
                dur[lab, n] += np.asarray(post.duration_occupancy)[i * N + n]
        ll += float(post.log_likelihood)
    np.testing.assert_allclose(np.asarray(stats.occupancy), occ, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(stats.first), first, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(stats.second), second, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(stats.blocks), blocks, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(stats.duration), dur, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(float(stats.log_likelihood), ll, rtol=1e-12)
    assert float(stats.n_frames) == sum(t.n_frames for t in takes)
    # every frame is in exactly one state
    np.testing.assert_allclose(occ.sum(), sum(t.n_frames for t in takes), rtol=1e-10)


def test_make_batch_pads_with_zeros_and_copies_and_refuses_empty_takes(fake):
    """Frames round up to 32 and steps to 4 by default; the observations are the take's
    features then zeros; padding takes are weight-0 copies; a take without frames or steps
    is refused by number."""
    from jaxgait.errors import TrainingDataError

    takes = fake["takes"][:2]
    batch = make_batch(takes, dtype=jnp.float64, n_takes=5)
    longest = max(t.n_frames for t in takes)
    assert batch.observations.shape == (5, 32 * -(-longest // 32), 9 * J)
    most = max(len(t.labels) for t in takes)
    assert batch.labels.shape == (5, 4 * -(-most // 4))
    np.testing.assert_array_equal(np.asarray(batch.weight), [1, 1, 0, 0, 0])
    obs = np.asarray(batch.observations)
    for i, t in enumerate(takes):
        np.testing.assert_allclose(obs[i, :t.n_frames], take_features_np(t.static), atol=1e-12)
        assert not obs[i, t.n_frames:].any()  # zeros after the take
        np.testing.assert_array_equal(np.asarray(batch.labels)[i, :len(t.labels)], t.labels)
        assert not np.asarray(batch.labels)[i, len(t.labels):].any()
    for copy, of in ((2, 0), (3, 1), (4, 0)):
        np.testing.assert_array_equal(obs[copy], obs[of])
        assert int(batch.n_frames[copy]) == takes[of].n_frames
        assert int(batch.n_steps[copy]) == len(takes[of].labels)
    one = TrainingTake(takes[0].static[:5], takes[0].labels[:1], np.array([0, 5]))
    small = make_batch([one], dtype=jnp.float64)
    assert small.observations.shape[1:] == (32, 9 * J) and small.labels.shape == (1, 4)
    empty = TrainingTake(takes[0].static[:0], takes[0].labels[:0], np.array([0]))
    with pytest.raises(TrainingDataError, match="take 1 of 2 has no frames or no steps"):
        make_batch([takes[0], empty])
    no_steps = TrainingTake(takes[0].static[:5], takes[0].labels[:0], np.array([0]))
    with pytest.raises(TrainingDataError, match="take 0 of 1"):
        make_batch([no_steps])


def test_em_log_likelihood_never_decreases(fake):
    seen: list[EMProgress] = []
    model, hist = fit_average_model(fake["takes"], fake["skel"], fps=30.0, max_iterations=8,
                                    tolerance=0.0, dtype=jnp.float64, callback=seen.append)
    ll = np.array([h.log_likelihood for h in hist])
    assert len(hist) == 9 and seen == hist
    assert np.all(np.diff(ll) >= -1e-8 * np.abs(ll[:-1])), np.diff(ll)
    assert ll[-1] > ll[0] + 1.0  # and it did improve
    # each record's relative improvement and per-frame value, from the likelihoods themselves
    rel = np.array([h.relative_improvement for h in hist])
    assert rel[0] == np.inf
    np.testing.assert_allclose(rel[1:], np.diff(ll) / np.abs(ll[:-1]), rtol=1e-12)
    frames = sum(len(t.static) for t in fake["takes"])
    np.testing.assert_allclose([h.per_frame for h in hist], ll / frames, rtol=1e-12)
    assert hist[-1].unconverged_durations == 0  # the final record fits nothing
    # the returned model is the last one: its likelihood is the last entry
    maxd = max_duration_for(fake["takes"], N)
    total, _ = model_log_likelihood(model, fake["takes"], max_duration=maxd)
    np.testing.assert_allclose(total, ll[-1], rtol=1e-10)


def test_em_progress_bar_counts_every_likelihood(fake, monkeypatch):
    """The bar's total is the records a full run makes (max_iterations EM steps and the final
    model's likelihood), and it ticks once per record."""
    from jaxgait.internal import _progress_module as progress

    bars = []

    class Bar:
        def __init__(self, total, **kwargs):
            self.total, self.n = total, 0
            bars.append(self)

        def update(self, k):
            self.n += k

        def set_postfix(self, **kwargs):
            pass

        def close(self):
            pass

    monkeypatch.setattr(progress, "progress_bar", Bar)
    _, hist = fit_average_model(fake["takes"][:4], fake["skel"], fps=30.0, max_iterations=3,
                                tolerance=0.0, dtype=jnp.float64, progress=True)
    assert len(bars) == 1 and len(hist) == 4
    assert bars[0].total == 4 and bars[0].n == 4


def test_no_possible_take_stops_at_the_first_iteration(fake):
    """Every take impossible under the initial model (states of at most 1 frame cannot cover
    steps of 10 frames and more): a TrainingDataError naming max_duration after the first
    record, before any M-step."""
    takes = fake["takes"][:2]
    assert min(int(np.min(np.diff(t.boundaries))) for t in takes) > N
    seen = []
    with pytest.raises(jaxgait.TrainingDataError, match="max_duration"):
        fit_average_model(takes, fake["skel"], fps=30.0, max_iterations=3, max_duration=1,
                          dtype=jnp.float64, callback=seen.append)
    assert len(seen) == 1


def test_a_progress_record_without_the_duration_count_says_none_stopped_early():
    """``EMProgress.unconverged_durations`` defaults to 0: a record made without it (a user's
    callback, the history of a checkpoint written before the field existed) claims no duration
    fit stopped early."""
    rec = EMProgress(iteration=1, log_likelihood=-10.0, per_frame=-1.0,
                     relative_improvement=0.1, empty_states=(), failed_takes=0)
    assert rec.unconverged_durations == 0


def test_model_log_likelihood_per_frame_and_one_impossible_take(fake):
    """``(total, per_frame)``: per_frame is total / the takes' frames; a take the model cannot
    explain (fewer frames than its states) makes both ``-inf``, even one of many."""
    takes = fake["takes"][:4]
    model = initial_model(takes, fake["skel"], fps=30.0, dtype=jnp.float64)
    maxd = max_duration_for(takes, N)
    total, per = model_log_likelihood(model, takes, max_duration=maxd)
    frames = sum(len(t.static) for t in takes)
    assert np.isfinite(total) and total < 0
    np.testing.assert_allclose(per, total / frames, rtol=1e-12)
    # 6 frames for 2 steps of N = 5 states: fewer frames than states, no segmentation exists
    t0 = takes[0]
    bad = TrainingTake(np.asarray(t0.static)[:6], np.asarray(t0.labels)[:2], np.array([0, 3, 6]))
    assert model_log_likelihood(model, [*takes, bad], max_duration=maxd) == (-np.inf, -np.inf)


def test_stride_scale_is_the_ratio_of_the_summed_paths():
    """sum(recorded path) / sum(rebuilt path) over the takes; 1 when nothing was measured."""
    x = np.zeros((10, 6))
    mk = lambda rec, reb: TrainingTake(x, np.array([0]), np.array([0, 10]),  # noqa: E731
                                       recorded_path=rec, rebuilt_path=reb)
    np.testing.assert_allclose(stride_scale_of([mk(3.0, 2.0), mk(2.0, 2.0)]), 5.0 / 4.0)
    np.testing.assert_allclose(stride_scale_of([mk(0.6, 0.8)]), 0.75)  # paths under a metre
    assert stride_scale_of([mk(0.0, 0.0)]) == 1.0
    assert stride_scale_of([mk(2.0, 0.0)]) == 1.0 and stride_scale_of([mk(0.0, 2.0)]) == 1.0


def test_global_variance_floor_of_few_valid_frames(fake):
    """fraction x the variance over the valid frames of weighted takes, at least min_variance;
    with one valid frame the variance is 0 (the floor is min_variance), with none too (no
    division by zero)."""
    batch = make_batch(fake["takes"][:3], dtype=jnp.float64)
    n = np.asarray(batch.n_frames)
    obs = np.asarray(batch.observations)
    valid = np.concatenate([obs[i, :n[i]] for i in range(3)])
    np.testing.assert_allclose(np.asarray(global_variance_floor(batch, 0.1)),
                               np.maximum(0.1 * valid.var(axis=0), 1e-6), rtol=1e-10)
    one = eqx.tree_at(lambda b: b.n_frames, batch, jnp.asarray([1, 0, 0], batch.n_frames.dtype))
    np.testing.assert_array_equal(np.asarray(global_variance_floor(one, 0.1, 1e-6)), 1e-6)
    none = eqx.tree_at(lambda b: b.weight, batch, jnp.zeros_like(batch.weight))
    np.testing.assert_array_equal(np.asarray(global_variance_floor(none, 0.1, 1e-6)), 1e-6)


def test_em_stops_on_tolerance(fake):
    _, hist = fit_average_model(fake["takes"], fake["skel"], fps=30.0, max_iterations=50,
                                tolerance=1e-2, dtype=jnp.float64)
    assert len(hist) < 51
    assert hist[-1].relative_improvement < 1e-2


def test_empty_states_keep_parameters_and_are_reported(fake):
    # no take starts with the right foot: start_right has no data at all
    takes = [t for t in fake["takes"] if t.labels[0] != 1][:4]
    assert takes
    init = initial_model(takes, fake["skel"], fps=30.0, dtype=jnp.float64)
    model, hist = fit_average_model(takes, fake["skel"], fps=30.0, max_iterations=2,
                                    tolerance=0.0, init=init, dtype=jnp.float64)
    sr = jaxgait.STEP_MODELS.index("start_right")
    assert {("start_right", n) for n in range(N)} <= set(hist[0].empty_states)
    np.testing.assert_array_equal(np.asarray(model.mean[sr]), np.asarray(init.mean[sr]))
    np.testing.assert_array_equal(np.asarray(model.duration_mean[sr]),
                                  np.asarray(init.duration_mean[sr]))


def test_variance_floor(fake):
    takes = fake["takes"]
    x = np.concatenate([take_features_np(t.static) for t in takes])
    frac = 0.5  # a high floor so that it binds
    model, _ = fit_average_model(takes, fake["skel"], fps=30.0, max_iterations=2,
                                 variance_floor_fraction=frac, dtype=jnp.float64)
    floor = frac * x.var(0)
    assert np.all(np.asarray(model.variance) >= floor * (1 - 1e-9))
    assert np.any(np.isclose(np.asarray(model.variance), floor, rtol=1e-9))
    assert np.all(np.asarray(model.duration_variance) >= 1.0 - 1e-12)


def test_trained_model_beats_initial_on_held_out(fake):
    rng = np.random.default_rng(5)
    held = [sample_take(rng, fake["mean"], fake["dur"], noise=0.2)[0] for _ in range(4)]
    init = initial_model(fake["takes"], fake["skel"], fps=30.0)
    model, _ = fit_average_model(fake["takes"], fake["skel"], fps=30.0, max_iterations=5)
    maxd = max_duration_for(fake["takes"] + held, N)
    assert model.mean.dtype == jnp.float32
    _, before = model_log_likelihood(init, held, max_duration=maxd)
    _, after = model_log_likelihood(model, held, max_duration=maxd)
    assert after > before + 0.1, (before, after)


def test_take_features_layout(rng):
    skel = skeleton(3, rng)
    rot = rng.normal(size=(20, 3, 3))
    motion = jaxgait.Motion(skel, 30.0, np.zeros((20, 3)), rot)
    f = take_features(motion)
    assert f.shape == (20, 27)
    np.testing.assert_allclose(np.asarray(f), take_features_np(rot.reshape(20, 9)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(f[:, :9]), rot.reshape(20, 9))  # statics first
    f32 = take_features(motion, dtype=jnp.float32)
    assert f32.dtype == jnp.float32


def test_short_step_is_a_clear_error(fake):
    t = fake["takes"][0]
    b = t.boundaries.copy()
    b[1] = b[0] + 3  # a 3-frame first step cannot hold 5 states
    bad = TrainingTake(t.static, t.labels, b, key="take-x")
    with pytest.raises(jaxgait.TrainingDataError, match="take-x"):
        initial_model([bad], fake["skel"], fps=30.0)


def test_jit_once_over_iterations(fake, monkeypatch):
    """The EM step is traced once for all iterations (same padded shapes)."""
    from jaxgait.internal import _em_module as _em  # the module the EM step reads it from
    traces = []
    real = _em.gait_statistics

    def counting(*args, **kwargs):
        traces.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(_em, "gait_statistics", counting)
    takes = fake["takes"][:3]
    fit_average_model(takes, fake["skel"], fps=30.0, max_iterations=4, tolerance=0,
                      min_occupancy=0.5)  # a value no other test uses: a fresh trace
    # one EM step trace (fresh: a new static min_occupancy) + at most one final log-likelihood
    # trace (it may be cached by another test); 4 iterations re-tracing would give >= 4
    assert 1 <= len(traces) <= 2, len(traces)
