"""Adaptation: CMLLR/CSMAPLR (optimistix) vs closed forms, recovery of known transforms,
duration transforms, MAP, adapted-vs-average on held-out takes, no recompilation per subject."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _gait_fakes import M, N, hard_statistics, model_from_statistics, sample_take, skeleton

from jaxgait import (
    AdaptationConfig,
    GaitTransform,
    adapt,
    adapt_all,
    apply_transform,
    select_model,
    train_gait_models,
)
from jaxgait.errors import ConfigurationError
from jaxgait.internal import adapt_group as _adapt_group
from jaxgait.internal import (
    cmllr_statistics,
    fit_cmllr,
    fit_duration_transform,
    fit_mllr_mean,
    identity_transform,
    map_update,
    model_log_likelihood,
)
from jaxgait.internal import to_training_takes as _to_training_takes

J = 3


@pytest.fixture(scope="module")
def truth():
    rng = np.random.default_rng(7)
    return dict(
        rng=rng,
        skel=skeleton(J, rng),
        mean=0.5 * rng.normal(size=(M, N, 3 * J)),
        dur=rng.uniform(3, 7, size=(M, N)),
    )


def _samples(truth, n, **kw):
    return [sample_take(truth["rng"], truth["mean"], truth["dur"], **kw) for _ in range(n)]


# ------------------------------------------------------------------- closed-form oracles
def row_by_row_cmllr(g, k, beta, sweeps=400):
    """Gales (1998) row-by-row CMLLR update for one block, numpy float64 (the oracle)."""
    b = g.shape[0]
    w = np.concatenate([np.eye(b), np.zeros((b, 1))], 1)
    for _ in range(sweeps):
        for r in range(b):
            a = w[:, :-1]
            cof = np.linalg.det(a) * np.linalg.inv(a).T
            p = np.concatenate([cof[r], [0.0]])
            gi = np.linalg.inv(g[r])
            e1, e2 = p @ gi @ p, p @ gi @ k[r]
            roots = np.roots([e1, e2, -beta])
            best, q_best = None, -np.inf
            for alpha in roots.real:
                cand = (alpha * p + k[r]) @ gi
                q = beta * np.log(abs(cand @ p)) - 0.5 * cand @ g[r] @ cand + cand @ k[r]
                if q > q_best:
                    best, q_best = cand, q
            w[r] = best
    return w


@pytest.mark.parametrize("block", [3, 9])
def test_cmllr_bfgs_matches_row_by_row(block):
    rng = np.random.default_rng(3)
    skel = skeleton(1, rng)
    truth = dict(rng=rng, mean=0.5 * rng.normal(size=(M, N, 3)), dur=rng.uniform(3, 7, (M, N)))
    stats0 = hard_statistics(_samples(truth, 6), block_size=block)
    model = model_from_statistics(stats0, skel)
    # data = transformed takes; the first block of one class ('full' blocking for block=9)
    p = np.eye(3)[None] + 0.3 * rng.normal(size=(1, 3, 3))
    q = 0.2 * rng.normal(size=(1, 3))
    stats = hard_statistics(_samples(truth, 4, transform=(p, q)), block_size=block)
    g, k, beta = cmllr_statistics(model, stats)
    g, k, beta = np.asarray(g.sum(0)[0]), np.asarray(k.sum(0)[0]), float(beta.sum())
    w_oracle = row_by_row_cmllr(g, k, beta)
    a, bias, _ = fit_cmllr(model, stats, regression="global", prior_weight=0.0, rtol=1e-12,
                           atol=1e-12, max_steps=4000)
    w = np.concatenate([np.asarray(a[0, 0]), np.asarray(bias[0, 0])[:, None]], 1)
    np.testing.assert_allclose(w, w_oracle, rtol=1e-6, atol=1e-6)


def test_one_row_sweep_is_one_sweep_of_the_oracle():
    """cmllr_row_sweeps for a few sweeps, from the identity, without a prior: the same rows
    as the numpy oracle after as many sweeps (each row update is exact, so the iterates agree
    one by one, not only at convergence)."""
    from jaxgait.internal import _transforms_module as tr

    rng = np.random.default_rng(11)
    truth = dict(rng=rng, mean=0.5 * rng.normal(size=(M, N, 3)), dur=rng.uniform(3, 7, (M, N)))
    model = model_from_statistics(hard_statistics(_samples(truth, 6), block_size=3),
                                  skeleton(1, rng))
    p = np.eye(3)[None] + 0.3 * rng.normal(size=(1, 3, 3))
    stats = hard_statistics(_samples(truth, 4, transform=(p, 0.2 * rng.normal(size=(1, 3)))),
                            block_size=3)
    g, k, beta = cmllr_statistics(model, stats)
    g, k, beta = np.asarray(g.sum(0)[0]), np.asarray(k.sum(0)[0]), float(beta.sum())
    eye = np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    for sweeps in (1, 2):
        w = np.asarray(tr.cmllr_row_sweeps(g, k, beta, 0.0, eye, eye, sweeps))
        np.testing.assert_allclose(w, row_by_row_cmllr(g, k, beta, sweeps=sweeps), rtol=1e-9,
                                   atol=1e-12)
    assert np.abs(w - eye).max() > 0.05  # the sweeps moved the rows


def test_mllr_mean_matches_closed_form(truth):
    samples = _samples(truth, 6)
    stats = hard_statistics(samples)
    model = model_from_statistics(hard_statistics(_samples(truth, 6)), truth["skel"])
    a, bias = fit_mllr_mean(model, stats, block_size=3)
    occ = np.asarray(stats.occupancy).reshape(-1)
    prec = 1 / np.asarray(model.variance).reshape(M * N, -1, 3)
    mu = np.asarray(model.mean).reshape(M * N, -1, 3)
    first = np.asarray(stats.first).reshape(M * N, -1, 3)
    xi = np.concatenate([mu, np.ones(mu.shape[:-1] + (1,))], -1)
    for b in range(mu.shape[1]):
        for r in range(3):
            lhs = np.einsum("s,s,si,sj->ij", occ, prec[:, b, r], xi[:, b], xi[:, b])
            rhs = np.einsum("s,s,si->i", prec[:, b, r], first[:, b, r], xi[:, b])
            w = np.linalg.solve(lhs, rhs)
            np.testing.assert_allclose(np.asarray(a[b, r]), w[:3], rtol=1e-7, atol=1e-8)
            np.testing.assert_allclose(float(bias[b, r]), w[3], rtol=1e-7, atol=1e-8)


def test_cmllr_recovers_known_transform(truth):
    """Data x' = P x + q: the fitted feature transform is P^-1 (and -P^-1 q on statics)."""
    rng = truth["rng"]
    model = model_from_statistics(hard_statistics(_samples(truth, 40)), truth["skel"])
    p = np.eye(3) + 0.25 * rng.normal(size=(J, 3, 3))
    q = 0.3 * rng.normal(size=(J, 3))
    stats = hard_statistics(_samples(truth, 40, transform=(p, q)))
    a, bias, _ = fit_cmllr(model, stats, regression="global", prior_weight=0.0)
    pinv = np.linalg.inv(p)
    a = np.asarray(a[0]).reshape(3, J, 3, 3)  # windows x joints
    err = np.abs(a[0] - pinv).max() / np.abs(pinv).max()
    assert err < 0.05, err
    # (the delta windows of iid-noise data carry the transform only through covariances
    # that a diagonal model does not pin down; only the static window is identifiable)
    b_static = np.asarray(bias[0]).reshape(3, J, 3)[0]
    np.testing.assert_allclose(b_static, -np.einsum("jab,jb->ja", pinv, q), atol=0.05)


def test_duration_transform_recovers_scale(truth):
    model = model_from_statistics(hard_statistics(_samples(truth, 40)), truth["skel"])
    stats = hard_statistics(_samples(truth, 40, dur_scale=1.6))
    scale, bias, _ = fit_duration_transform(model, stats, regression="global", prior_weight=0.0)
    # durations drawn as 1.6 x (the base model's draws): alpha = 1.6, delta = 0
    assert abs(float(scale[0]) - 1.6) < 0.08, float(scale[0])
    assert abs(float(bias[0])) < 0.4, float(bias[0])


def test_csmaplr_prior_shrinks(truth):
    model = model_from_statistics(hard_statistics(_samples(truth, 10)), truth["skel"])
    p = np.eye(3) + 0.25 * truth["rng"].normal(size=(J, 3, 3))
    stats = hard_statistics(_samples(truth, 4, transform=(p, np.zeros((J, 3)))))
    eye = np.broadcast_to(np.eye(3), (M, 9 * J // 3, 3, 3))
    jitted = eqx.filter_jit(fit_cmllr)  # one compilation per regression, not op by op

    def fit(model, stats, *, regression, prior_weight, min_class_occupancy=50.0):
        return jitted(model, stats, regression=regression,
                      prior_weight=jnp.asarray(prior_weight),
                      min_class_occupancy=jnp.asarray(min_class_occupancy))

    a_free, _, _ = fit(model, stats, regression="step", prior_weight=0.0,
                       min_class_occupancy=0.0)
    a_root, _, _ = fit(model, stats, regression="global", prior_weight=0.0)
    a_mid, _, _ = fit(model, stats, regression="step", prior_weight=300.0,
                      min_class_occupancy=0.0)
    a_mid_root, _, _ = fit(model, stats, regression="global", prior_weight=300.0)
    a_id, _, _ = fit(model, stats, regression="global", prior_weight=1e9)
    # the prior pulls every child towards its parent (the root) and the root to the identity
    spread_free = np.abs(np.asarray(a_free) - np.asarray(a_root)).max(axis=(1, 2, 3))
    spread_mid = np.abs(np.asarray(a_mid) - np.asarray(a_mid_root)).max(axis=(1, 2, 3))
    assert np.all(spread_mid < spread_free), (spread_mid, spread_free)
    assert spread_free.min() > 1e-2  # the classes really differ without the prior
    np.testing.assert_allclose(np.asarray(a_id), eye, atol=1e-4)
    # a class below the occupancy threshold uses the root's transform exactly
    a_thr, _, _ = fit(model, stats, regression="step", prior_weight=0.0,
                      min_class_occupancy=1e9)
    np.testing.assert_allclose(np.asarray(a_thr), np.asarray(a_root), atol=1e-12)


def test_apply_transform_is_the_feature_transform(truth):
    """log N(A o + b; mu, S) + log|A| == log N(o; mu', S') for a diagonal A (exact case),
    and the mean is A^-1 (mu - b) for any A."""
    rng = truth["rng"]
    model = model_from_statistics(hard_statistics(_samples(truth, 4)), truth["skel"])
    ident = identity_transform(model)
    diag = rng.uniform(0.5, 2, size=ident.bias.shape)
    a = jnp.asarray(np.einsum("...i,ij->...ij", diag, np.eye(3)))
    t = GaitTransform(a, jnp.asarray(rng.normal(size=ident.bias.shape)),
                         jnp.full(M, 1.3), jnp.full(M, 0.5))
    out = apply_transform(model, t)
    o = rng.normal(size=model.n_features)
    m_, s_ = 2, 3
    mu, var = np.asarray(model.mean[m_, s_]), np.asarray(model.variance[m_, s_])
    av = np.asarray(a[m_]).reshape(-1, 3, 3)
    bv = np.asarray(t.bias[m_]).reshape(-1)
    big = np.zeros((model.n_features,) * 2)
    for i in range(av.shape[0]):
        big[3 * i:3 * i + 3, 3 * i:3 * i + 3] = av[i]
    ot = big @ o + bv

    def logn(x, m, v):
        return -0.5 * np.sum(np.log(2 * np.pi * v) + (x - m) ** 2 / v)

    lhs = logn(ot, mu, var) + np.log(abs(np.linalg.det(big)))
    rhs = logn(o, np.asarray(out.mean[m_, s_]), np.asarray(out.variance[m_, s_]))
    np.testing.assert_allclose(lhs, rhs, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(out.duration_mean),
                               np.maximum(1.3 * np.asarray(model.duration_mean) + 0.5, 1.0))
    np.testing.assert_allclose(np.asarray(out.duration_variance),
                               1.69 * np.asarray(model.duration_variance))
    # a transform that shortens the steps: the state means stop at one frame
    short = apply_transform(model, GaitTransform(t.A, t.bias, jnp.full(M, 0.5),
                                                 jnp.full(M, -1.0)))
    want = np.maximum(0.5 * np.asarray(model.duration_mean) - 1.0, 1.0)
    assert (want == 1.0).any() and (want > 1.0).any() and (want < 2.0).any()
    np.testing.assert_allclose(np.asarray(short.duration_mean), want, rtol=1e-12)


def test_map_update_oracle(truth):
    model = model_from_statistics(hard_statistics(_samples(truth, 4)), truth["skel"])
    stats = hard_statistics(_samples(truth, 3, dur_scale=1.3))
    tau = 7.0
    out = map_update(model, stats, tau=tau, duration_tau=2.0)
    occ = np.asarray(stats.occupancy)[..., None]
    mu = np.asarray(model.mean)
    expect = (tau * mu + np.asarray(stats.first)) / (tau + occ)
    np.testing.assert_allclose(np.asarray(out.mean), expect, rtol=1e-10)
    # tau -> 0: the ML estimate; tau -> inf: the prior
    ml = map_update(model, stats, tau=1e-9)
    seen = occ[..., 0] > 0  # the ML limit exists where a state saw data; others keep the prior
    assert seen.sum() >= seen.size // 2
    np.testing.assert_allclose(np.asarray(ml.mean)[seen], (np.asarray(stats.first) / np.where(
        occ > 0, occ, 1))[seen], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ml.mean)[~seen], mu[~seen], rtol=1e-6)
    pr = map_update(model, stats, tau=1e12, duration_tau=1e12)
    np.testing.assert_allclose(np.asarray(pr.mean), mu, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.asarray(pr.duration_mean), np.asarray(model.duration_mean),
                               rtol=1e-6)


# ---------------------------------------------------------------- the pipeline, synthetic
from collections import namedtuple  # noqa: E402

from jaxgait import synthetic_take  # noqa: E402

Key = namedtuple("Key", "subject style take")
Take = namedtuple("Take", "key motion steps")
SUBJECTS = ("s00", "s01", "s02")


@pytest.fixture(scope="module")
def pipeline():
    key = jax.random.key(3)
    takes = {}
    for i, s in enumerate(SUBJECTS):
        for st in ("slow", "normal", "fast"):
            for k in range(4):
                motion, steps = synthetic_take(i, st, take=k, key=key)
                takes[(s, st, k)] = Take(Key(s, st, k), motion, steps)
    # train on takes 0-2 of slow and normal; fast is added later; take 3 is held out
    train = [t for (s, st, k), t in takes.items() if k < 3 and st != "fast"]
    seen = []
    average, bank, keys = train_gait_models(
        train, sat_iterations=1, em_iterations=4, progress=False,
        adaptation=AdaptationConfig(rounds=2),
        em_callback=seen.append,
    )
    return dict(takes=takes, average=average, bank=bank, keys=keys, progress=seen)


def _per_frame(model, takes, maxd=48):
    """Per-frame log-likelihood, padded to one shape (one compilation for every call)."""
    return model_log_likelihood(model, _to_training_takes(takes, model),
                                max_duration=maxd, pad_frames=512, pad_steps=16)[1]


@pytest.mark.slow
def test_pipeline_shapes_and_progress(pipeline):
    bank, keys = pipeline["bank"], pipeline["keys"]
    assert sorted(keys) == sorted((s, st) for s in SUBJECTS for st in ("slow", "normal"))
    assert bank.batch_shape == (len(keys),)
    assert bank.mean.dtype == jnp.float32
    assert select_model(bank, keys, "s01", "slow").batch_shape == ()
    assert len(pipeline["progress"]) >= 2  # the EM reported each iteration


@pytest.mark.slow
def test_adapted_beat_average_on_held_out(pipeline):
    t, avg = pipeline["takes"], pipeline["average"]
    for s in SUBJECTS:
        for st in ("slow", "normal"):
            held = [t[(s, st, 3)]]
            a = _per_frame(avg, held)
            b = _per_frame(select_model(pipeline["bank"], pipeline["keys"], s, st), held)
            assert b > a, (s, st, a, b)


def _step_duration(model):
    """Mean duration (frames) of a cyclic (left/right) step under the model."""
    return float(jnp.sum(model.duration_mean[2:4]) / 2)


@pytest.mark.slow
def test_slow_models_have_longer_steps_and_new_style(pipeline):
    t, avg, bank, keys = (pipeline[k] for k in ("takes", "average", "bank", "keys"))
    # a new style (fast), adapted from the existing average model alone
    reported = []
    fast_bank, fast_keys = adapt_all(
        avg, None, groups={(s, "fast"): [t[(s, "fast", k)] for k in range(3)] for s in SUBJECTS},
        config=AdaptationConfig(rounds=2),
        callback=lambda done, total: reported.append((done, total)),
    )
    # the compiled program reported each group as it finished (vmapped over the 3 groups)
    assert reported == [(1, 3), (2, 3), (3, 3)]
    for s in SUBJECTS:
        slow = select_model(bank, keys, s, "slow")
        fast = select_model(fast_bank, fast_keys, s, "fast")
        assert _step_duration(slow) > _step_duration(fast), s
        held = [t[(s, "fast", 3)]]
        assert _per_frame(fast, held) > _per_frame(avg, held), s
        # the true mean step durations agree in direction
        true = {st: np.mean([np.diff(t[(s, st, k)].steps.boundaries)[1:-1].mean()
                             for k in range(3)]) for st in ("slow", "fast")}
        assert true["slow"] > true["fast"]


@pytest.mark.slow
def test_adapt_does_not_recompile_per_subject(pipeline, monkeypatch):
    """A loop over subjects with adapt(..., pad=...) and a whole adapt_all: traced once each."""
    t, avg = pipeline["takes"], pipeline["average"]
    cfg = AdaptationConfig(max_duration=48, rounds=1)
    original = _adapt_group
    from jaxgait.internal import _adaptation_module as ad  # adapt(_all) read _adapt_group here
    traces = []

    def counted(*args, **kwargs):
        traces.append(1)  # a Python side effect: runs once per trace
        return original(*args, **kwargs)

    monkeypatch.setattr(ad, "adapt_group", eqx.debug.assert_max_traces(counted, max_traces=1))
    models = [adapt(avg, [t[(s, "fast", k)] for k in range(2)], config=cfg,
                       pad=(512, 16, 2)) for s in SUBJECTS]
    assert not np.allclose(np.asarray(models[0].mean), np.asarray(models[1].mean))
    assert len(traces) == 1  # traced (this config is new to the process), and only once
    monkeypatch.setattr(ad, "adapt_group", eqx.debug.assert_max_traces(counted, max_traces=1))
    groups = {(s,): [t[(s, "fast", k)] for k in range(2)] for s in SUBJECTS}
    reported = []
    bank, keys = adapt_all(avg, None, groups=groups, config=cfg, group_chunk=2,  # 2 chunks
                           callback=lambda done, total: reported.append(done))
    assert reported == [1, 2, 3]  # the padding copy of the second chunk is not counted
    assert bank.batch_shape == (3,) and keys == [(s,) for s in SUBJECTS]
    assert len(traces) == 2  # the chunked adapt_all traced its group function once


def test_adaptation_options_come_as_one_config():
    """Options are one AdaptationConfig (issue 16 item 5): keyword options are refused by the
    signature, a config of another type names the right one, and a config whose
    ``max_duration`` is None gets the one the takes need (at least 2.5 x the longest mean
    state duration of the model). (A one-iteration average of two walks: the test reads the
    options, not the model's quality, and stays cheap for the mutation runs.)"""
    from jaxgait import train_average_model

    key = jax.random.key(3)

    def take(style, k):
        motion, steps = synthetic_take(0, style, take=k, key=key)
        return Take(Key(SUBJECTS[0], style, k), motion, steps)

    avg = train_average_model([take("normal", k) for k in range(2)], max_iterations=1,
                              progress=False)
    takes = [take("fast", k) for k in range(2)]
    with pytest.raises(TypeError):
        adapt(avg, takes, rounds=1)
    with pytest.raises(ConfigurationError, match="must be an AdaptationConfig"):
        adapt(avg, takes, config={"rounds": 1})
    from jaxgait.internal import _adaptation_module as ad

    conv = _to_training_takes(takes, avg)
    cfg = ad.resolve_config(avg, [conv], AdaptationConfig(rounds=1))
    assert cfg.rounds == 1 and isinstance(cfg.max_duration, int)
    assert cfg.max_duration >= 2.5 * float(np.max(np.asarray(avg.duration_mean)))
    assert cfg.max_duration >= max(int(np.diff(c.boundaries).max()) for c in conv) / avg.n_states
    assert ad.resolve_config(avg, [conv], AdaptationConfig(max_duration=40)).max_duration == 40


# ------------------------------------------------------------------------ real motion capture
@pytest.mark.slow
@pytest.mark.realdata
def test_real_data_pipeline(bandai_dir, tmp_path):
    """Bandai-Namco dataset-2 walks, each style treated as a speed: the average model from the
    normal takes, one adapted model per style; adapted beat average on held-out takes."""
    from jaxgait.io.database import GaitDatabase, build_database

    styles = ("elderly", "normal", "active")
    files = [(p, "actor", st) for st in styles
             for p in sorted((bandai_dir / "dataset-2").glob(f"*_walk_{st}_*.bvh"))]
    report = build_database(tmp_path / "bandai.h5", files, progress=False)
    with GaitDatabase.open(tmp_path / "bandai.h5") as db:
        takes = [db.load(k) for k in report.stored]
    # the last two takes of every style are held out
    held = {st: sorted((t for t in takes if t.key.style == st), key=lambda t: t.key.take)[-2:]
            for st in styles}
    held_keys = {t.key for v in held.values() for t in v}
    train = [t for t in takes if t.key not in held_keys]
    average, bank, keys = train_gait_models(train, by=("style",), sat_iterations=1,
                                               em_iterations=5, progress=False)
    from jaxgait.internal import max_duration_for
    maxd = max_duration_for(_to_training_takes(takes, average), 5)
    lines = []
    for st in styles:
        model = select_model(bank, keys, st)
        tt = _to_training_takes(held[st], average)
        a = model_log_likelihood(average, tt, max_duration=maxd)[1]
        b = model_log_likelihood(model, tt, max_duration=maxd)[1]
        lines.append(f"{st}: held-out loglik/frame average {a:.1f} adapted {b:.1f}")
        assert b > a, lines[-1]
    print("\n".join(lines))
