"""estimate_interp on models from the real training pipeline (not hand-fitted test models).

The oracle is the interp each walk was synthesized at: on walks synthesized at interp in
{-1, -0.5, 0, 0.5, 1, 1.5, 2} between a subject's adapted slow and fast models, the estimate
must recover it within 0.1 (issue 6; the objective stand-in for the paper's Section 7.2).
"""

from __future__ import annotations

import jax
import pytest

import jaxgait

INTERPS = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    path = tmp_path_factory.mktemp("trained") / "db.h5"
    jaxgait.synthetic_database(path, n_subjects=3, takes_per_style=2, key=jax.random.key(5),
                               progress=False)
    _, bank, keys = jaxgait.train_gait_models(path, progress=False, em_iterations=5)
    return bank, keys


@pytest.mark.slow
def test_estimate_interp_recovers_truth_on_trained_models(trained):
    bank, keys = trained
    slow = jaxgait.select_model(bank, keys, "s02", "slow")
    fast = jaxgait.select_model(bank, keys, "s02", "fast")
    errors = {}
    for t in INTERPS:
        walk = jaxgait.synthesize_walk(jaxgait.interpolate(slow, fast, t), n_steps=8)
        t_hat = jaxgait.estimate_interp(slow, fast, walk.motion, labels=walk.labels)
        errors[t] = abs(t_hat - t)
    assert max(errors.values()) < 0.1, errors
    # The full likelihood (variances interpolated too) is what drifts; keep it available and
    # check it at least orders two well-separated walks correctly.
    lo = jaxgait.synthesize_walk(jaxgait.interpolate(slow, fast, 0.0), n_steps=8)
    hi = jaxgait.synthesize_walk(jaxgait.interpolate(slow, fast, 1.0), n_steps=8)
    full = [jaxgait.estimate_interp(slow, fast, w.motion, labels=w.labels,
                                    variances="interpolated") for w in (lo, hi)]
    assert full[0] < full[1]
    with pytest.raises(jaxgait.ConfigurationError, match="variances"):
        jaxgait.estimate_interp(slow, fast, lo.motion, labels=lo.labels, variances="nope")
