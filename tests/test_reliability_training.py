"""Training data problems (validation, no NaN parameters) and resumable EM (checkpoints).

Data: takes sampled from a known small model (tests/_gait_fakes.py), so every defect below is
made on purpose and its expected message is known; database ``Take`` objects from the
synthetic walker. Resume oracle: an uninterrupted EM run of the same number of iterations.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import h5py
import jax
import numpy as np
import pytest
from _gait_fakes import M, N, sample_take, skeleton

import jaxgait
from jaxgait import fit_average_model, load_checkpoint, save_checkpoint, validate_training_takes
from jaxgait.internal import (
    TrainingTake,
    gait_statistics,
    global_variance_floor,
    make_batch,
    maximise,
)

J = 2


@pytest.fixture(scope="module")
def fake():
    rng = np.random.default_rng(21)
    mean = 0.5 * rng.normal(size=(M, N, 3 * J))
    dur = rng.uniform(2.5, 5, size=(M, N))
    takes = [dataclasses.replace(sample_take(rng, mean, dur, noise=0.2)[0], key=f"t{i}")
             for i in range(8)]
    return dict(skel=skeleton(J, rng), takes=takes)


def _finite_model(model):
    for leaf in jax.tree_util.tree_leaves(model):
        assert np.all(np.isfinite(np.asarray(leaf))), "NaN/inf model parameter"
    assert np.all(np.asarray(model.variance) > 0) and np.all(model.duration_variance > 0)


# ------------------------------------------------------------------------------- validation
def test_clean_takes_pass(fake):
    assert validate_training_takes(fake["takes"], n_states=N) == []


def _with(take, **changes):
    return dataclasses.replace(take, **changes)


def test_each_defect_is_named(fake):
    good = fake["takes"]
    t = good[3]
    nan = t.static.copy()
    nan[7, 4] = np.nan
    b = t.boundaries
    cases = {
        "nan": (_with(t, static=nan), r"take t3: NaN or infinite rotation at frame 7, joint 1 "
                                      r"\(component y\)"),
        "too short": (_with(t, static=t.static[: len(t.labels) * N - 1],
                            boundaries=np.minimum(b, len(t.labels) * N - 1)),
                      rf"take t3 has {len(t.labels) * N - 1} frames, but its {len(t.labels)} "
                      rf"steps x {N} states need at least {len(t.labels) * N}"),
        "short step": (_with(t, boundaries=np.concatenate([[b[0], b[0] + N - 1], b[2:]]),
                             static=t.static),
                       rf"take t3: step 0 \(.*frames 0..{N - 1}\) has {N - 1} frames"),
        "bad boundaries": (_with(t, boundaries=b[::-1].copy()), r"take t3: step boundaries"),
        "label count": (_with(t, labels=t.labels[:-1]), r"take t3: \d+ step labels need"),
        "no labels": (_with(t, labels=t.labels[:0], boundaries=b[:1]), "take t3 has no step"),
        "odd features": (_with(t, static=t.static[:, :5]), r"take t3: static features"),
    }
    for what, (bad, message) in cases.items():
        with pytest.raises(jaxgait.TrainingDataError, match=message):
            validate_training_takes(good[:3] + [bad] + good[4:], n_states=N)


def test_still_joint_is_a_warning_and_training_floors_it(fake):
    takes = []
    for t in fake["takes"]:
        s = t.static.copy()
        s[:, 3:5] = 0.25  # joint 1, components x and y never move
        takes.append(_with(t, static=s))
    # components of a moving joint may stay constant (training floors them): no warning ...
    assert validate_training_takes(takes, n_states=N) == []
    frozen = [_with(t, static=np.concatenate([t.static[:, :3], np.full_like(t.static[:, 3:6],
              0.25), t.static[:, 6:]], axis=1)) for t in takes]
    # ... a joint that never moves at all is named, once for all takes
    warnings = validate_training_takes(frozen, n_states=N)
    assert len(warnings) == 1 and "joint 1 never move in any of the" in warnings[0]
    model, hist = fit_average_model(takes, fake["skel"], fps=30.0, max_iterations=2,
                                    max_duration=16)
    _finite_model(model)
    assert all(np.isfinite(h.log_likelihood) for h in hist)
    var = np.asarray(model.variance).reshape(M, N, 3, J, 3)
    assert np.all(var[:, :, 0, 1, :2] >= 1e-6 * 0.999)  # floored at min_variance, never 0


def test_database_takes_are_checked_too():
    motion, steps = jaxgait.synthetic_take(0, "normal", n_steps=4, key=jax.random.key(2))
    key = jaxgait.TakeKey("s0", "normal", 0)
    take = jaxgait.Take(key, motion, steps)
    # the embedded walker moves every joint: no warning about the library's own data
    assert validate_training_takes([take], n_states=N) == []
    rot = np.array(motion.rotations)
    rot[11, 2, 0] = np.inf
    broken = jaxgait.Motion(motion.skeleton, motion.fps, motion.root_positions, rot)
    with pytest.raises(jaxgait.TrainingDataError,
                       match=rf"take s0/normal/0: NaN or infinite rotation at frame 11, "
                             rf"{motion.skeleton.names[2]}"):
        validate_training_takes([jaxgait.Take(key, broken, steps)], n_states=N)
    with pytest.raises(jaxgait.TrainingDataError, match="no takes"):
        validate_training_takes([], n_states=N)


def test_impossible_take_in_training_is_reported_not_nan(fake):
    """A take the chain cannot explain (fewer frames than states) never poisons the model."""
    good = fake["takes"]
    t = good[0]
    n_short = len(t.labels) * N - 2
    short = TrainingTake(t.static[:n_short], t.labels,
                         np.round(np.linspace(0, n_short, len(t.labels) + 1)).astype(int), "bad")
    with pytest.raises(jaxgait.TrainingDataError, match="take bad has"):
        validate_training_takes(good + [short], n_states=N)
    # Training validates its takes first and names the bad one.
    with pytest.raises(jaxgait.TrainingDataError, match="take bad"):
        fit_average_model(good + [short], fake["skel"], fps=30.0, max_iterations=2)
    # An EM step that meets the impossible take anyway counts it as failed, and its update
    # stays finite (the statistics ignore it).
    init, _ = fit_average_model(good, fake["skel"], fps=30.0, max_iterations=1, max_duration=16)
    batch = make_batch(good + [short], dtype=init.mean.dtype)
    step = eqx.filter_jit(lambda m, b: gait_statistics(m, b, max_duration=16))
    stats, clean = step(init, batch), step(init, make_batch(good, dtype=init.mean.dtype))
    assert float(stats.n_failed) == 1 and np.isfinite(float(stats.log_likelihood))
    np.testing.assert_allclose(np.asarray(stats.occupancy), np.asarray(clean.occupancy),
                               rtol=1e-5, atol=1e-5)
    _finite_model(maximise(init, stats, global_variance_floor(batch, 0.01)))


# ------------------------------------------------------------------------------ checkpoints
def test_checkpoint_round_trip_and_damage(tmp_path, fake):
    model, hist = fit_average_model(fake["takes"], fake["skel"], fps=30.0, max_iterations=2)
    path = save_checkpoint(tmp_path / "run.h5", model=model, iteration=2, history=hist,
                           extra={"seed": 7, "note": "x", "state": np.arange(5.0)})
    ck = load_checkpoint(path)
    assert ck.iteration == 2 and ck.history == hist
    assert ck.extra["seed"] == 7 and ck.extra["note"] == "x"
    np.testing.assert_array_equal(ck.extra["state"], np.arange(5.0))
    for a, b in zip(jax.tree_util.tree_leaves(model), jax.tree_util.tree_leaves(ck.model)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree_util.tree_structure(model) == jax.tree_util.tree_structure(ck.model)
    data = path.read_bytes()
    bad = tmp_path / "bad.h5"
    for cut in np.linspace(0, len(data) - 1, 12).astype(int):
        bad.write_bytes(data[:cut])
        with pytest.raises(jaxgait.ModelFileError, match="bad.h5"):
            load_checkpoint(bad)
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 3
    with pytest.raises(jaxgait.SchemaVersionError, match="schema_version 3.*upgrade"):
        load_checkpoint(path)
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 1  # jaxgait 0.1: the old feature convention
    with pytest.raises(jaxgait.SchemaVersionError, match="schema_version 1.*restart"):
        load_checkpoint(path)
    jaxgait.save_model(bad, model)
    with pytest.raises(jaxgait.ModelFileError, match="not a jaxgait checkpoint"):
        load_checkpoint(bad)


def test_resumed_em_reaches_the_uninterrupted_model(tmp_path, fake):
    """EM interrupted after 2 of 5 iterations, checkpointed, reloaded and resumed == 5 straight."""
    takes, skel = fake["takes"], fake["skel"]
    kwargs = dict(fps=30.0, tolerance=-np.inf, max_duration=16)
    straight, hist_straight = fit_average_model(takes, skel, max_iterations=5, **kwargs)
    first, hist_first = fit_average_model(takes, skel, max_iterations=2, **kwargs)
    path = save_checkpoint(tmp_path / "em.h5", model=first, iteration=2, history=hist_first[:-1])
    ck = load_checkpoint(path)
    resumed, hist_rest = fit_average_model(takes, skel, max_iterations=5 - ck.iteration,
                                           init=ck.model, **kwargs)
    for a, b in zip(jax.tree_util.tree_leaves(straight), jax.tree_util.tree_leaves(resumed)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
    lls = [h.log_likelihood for h in ck.history] + [h.log_likelihood for h in hist_rest]
    np.testing.assert_allclose(lls, [h.log_likelihood for h in hist_straight], rtol=1e-6)
