"""jaxgait's small dense linear algebra (``jaxgait.internal.linalg``) against numpy.

The library factorises its CMLLR blocks, their statistics and small Hessians with these
plain-XLA routines instead of ``jnp.linalg`` because batched LAPACK calls deadlocked XLA:CPU's
thread pool on 2 cores (see the module docstring). Oracles: ``numpy.linalg`` in float64 on
random, ill-conditioned, permutation-needing and singular matrices; finite differences and
``jnp.linalg``'s own (unbatched) derivatives for the gradients; the compiled programs are
checked to hold no LAPACK custom call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgait.internal import linalg


def _matrices(rng, n, batch=(5,)):
    a = rng.normal(size=batch + (n, n))
    a[0] = a[0] + 5 * np.eye(n)  # well conditioned
    if batch[0] > 1 and n > 1:  # a zero leading pivot: elimination must pivot
        a[1, 0, 0] = 0.0
    return a


@pytest.mark.parametrize("n", [1, 3, 4, 9, 30])
def test_solve_inv_slogdet_det_match_numpy(rng, n):
    a = _matrices(rng, n)
    b = rng.normal(size=(5, n))
    bm = rng.normal(size=(5, n, 2))
    np.testing.assert_allclose(linalg.solve(a, b), np.linalg.solve(a, b[..., None])[..., 0],
                               rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(linalg.solve(a, bm), np.linalg.solve(a, bm), rtol=1e-9,
                               atol=1e-9)
    np.testing.assert_allclose(linalg.inv(a), np.linalg.inv(a), rtol=1e-9, atol=1e-9)
    sign, logabs = linalg.slogdet(a)
    ref_sign, ref_log = np.linalg.slogdet(a)
    np.testing.assert_array_equal(sign, ref_sign)
    np.testing.assert_allclose(logabs, ref_log, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(linalg.det(a), np.linalg.det(a), rtol=1e-9)
    lu, perm, parity = linalg.lu_factor(a[1])
    low = np.tril(np.asarray(lu), -1) + np.eye(n)
    np.testing.assert_allclose(low @ np.triu(np.asarray(lu)), a[1][np.asarray(perm)],
                               atol=1e-12)


def test_singular_matrix_gives_zero_determinant(rng):
    a = rng.normal(size=(4, 4))
    a[2] = 2 * a[0] - a[1]  # rank 3
    sign, logabs = linalg.slogdet(a)
    assert float(logabs) < -25 or float(sign) == 0  # det ~ 0 up to rounding
    assert abs(float(linalg.det(a))) < 1e-10


def test_cholesky_and_its_solve_match_numpy_and_flag_indefinite(rng):
    m = rng.normal(size=(6, 12, 12))
    h = m @ np.swapaxes(m, -1, -2) + 0.1 * np.eye(12)
    g = rng.normal(size=(6, 12))
    low = linalg.cholesky(h)
    np.testing.assert_allclose(low, np.linalg.cholesky(h), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(linalg.cholesky_solve(low, g),
                               np.linalg.solve(h, g[..., None])[..., 0], rtol=1e-8, atol=1e-9)
    bad = h[0] - 2 * np.linalg.eigvalsh(h[0]).max() * np.eye(12)  # negative definite
    assert not np.all(np.isfinite(np.asarray(linalg.cholesky(bad))))


def test_derivatives_match_jnp_linalg_and_finite_differences(rng):
    n = 4
    a = rng.normal(size=(n, n)) + 3 * np.eye(n)
    b = rng.normal(size=n)
    da = rng.normal(size=(n, n))
    db = rng.normal(size=n)

    def ours(a, b):
        return (jnp.sum(linalg.solve(a, b) ** 2) + linalg.slogdet(a)[1]
                + jnp.sum(jnp.sin(linalg.inv(a))) + linalg.det(a))

    def ref(a, b):
        return (jnp.sum(jnp.linalg.solve(a, b) ** 2) + jnp.linalg.slogdet(a)[1]
                + jnp.sum(jnp.sin(jnp.linalg.inv(a))) + jnp.linalg.det(a))

    g_ours = jax.grad(ours, argnums=(0, 1))(a, b)
    g_ref = jax.grad(ref, argnums=(0, 1))(a, b)
    for x, y in zip(g_ours, g_ref):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-10)
    eps = 1e-6
    fd = (ours(a + eps * da, b + eps * db) - ours(a - eps * da, b - eps * db)) / (2 * eps)
    lin = np.sum(g_ours[0] * da) + np.sum(g_ours[1] * db)
    assert float(fd) == pytest.approx(float(lin), rel=1e-6)
    # and under vmap (the adaptation fits are vmapped over groups and blocks)
    batch = np.stack([a, a + 0.1 * da])
    gv = jax.vmap(jax.grad(lambda x: linalg.slogdet(x)[1]))(batch)
    np.testing.assert_allclose(gv, np.linalg.inv(batch).swapaxes(-1, -2), rtol=1e-9)


def test_float32_stays_float32(rng):
    a = _matrices(rng, 3).astype(np.float32)
    for out in (linalg.inv(a), linalg.slogdet(a)[1], linalg.det(a), linalg.solve(a, a[..., 0])):
        assert out.dtype == jnp.float32
    np.testing.assert_allclose(linalg.inv(a), np.linalg.inv(a.astype(np.float64)), rtol=2e-3,
                               atol=2e-3)


def test_compiled_programs_call_no_lapack(rng):
    """The point of the module: batched use compiles to plain XLA loops, no custom calls."""
    a = jnp.asarray(_matrices(rng, 3, batch=(8,)))

    def f(a):
        return (jnp.sum(linalg.inv(a)) + jnp.sum(linalg.slogdet(a)[1])
                + jnp.sum(linalg.cholesky(a @ jnp.swapaxes(a, -1, -2))))

    text = jax.jit(jax.vmap(jax.value_and_grad(f))).lower(a[None]).as_text()
    assert "while" in text  # the elimination loops are there...
    assert "custom_call" not in text and "lapack" not in text  # ...and no LAPACK call
    ref = jax.jit(jax.vmap(lambda a: jnp.linalg.inv(a))).lower(a).compile().as_text()
    assert "lapack" in ref  # the check can fail: jnp.linalg does call LAPACK here


def test_newton_polish_finishes_a_stopped_bfgs_fit_and_never_worsens_one():
    """``newton_polish`` (the finish of the CMLLR and duration-transform fits): on a convex
    quadratic whose optimum is known in closed form, BFGS stopped after 2 steps is not
    converged; one polished Newton step reaches the optimum (as ``converged`` then says); at a
    saddle (indefinite Hessian) the value is left unchanged."""
    import optimistix as optx

    from jaxgait.internal import converged, newton_polish

    rng = np.random.default_rng(3)
    m = rng.normal(size=(6, 6))
    h = m @ m.T + np.eye(6)
    c = rng.normal(size=(2, 3))
    target = np.linalg.solve(h, c.reshape(-1)).reshape(2, 3)  # argmin of the quadratic

    def objective(w, _):
        v = w.reshape(-1)
        return 0.5 * v @ h @ v - c.reshape(-1) @ v

    sol = optx.minimise(objective, optx.BFGS(rtol=1e-12, atol=1e-12), jnp.zeros((2, 3)),
                        max_steps=2, throw=False)
    assert not bool(converged(objective, sol, None))
    polished = newton_polish(objective, sol, None)
    np.testing.assert_allclose(polished.value, target, rtol=1e-9, atol=1e-9)
    assert bool(converged(objective, polished, None))

    def saddle(w, _):
        return w[0] ** 2 - w[1] ** 2

    sol = optx.minimise(saddle, optx.BFGS(rtol=1e-9, atol=1e-9), jnp.array([0.3, 0.2]),
                        max_steps=1, throw=False)
    np.testing.assert_array_equal(newton_polish(saddle, sol, None).value, sol.value)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_converged_judges_by_the_decrease_a_newton_step_achieves(dtype):
    """``converged`` of a stopped fit: what is left to gain is the smaller of the predicted
    Newton decrement and the decrease a backtracked Newton step achieves. Oracles in closed form:
    ``f(v) = v^2 / 2 + a sin(v / a)`` with ``a = 1e-5`` has ``g(0) = 1`` and ``H(0) = 1``, so the
    prediction is 1/2, yet ``|f - v^2 / 2| <= a`` everywhere, so no step can gain more than
    ``2a`` below ``f(0) = 0``, far under ``sqrt(eps)``: converged (the float32 case of a
    gradient that is noise at the resolution of the objective). The quadratic
    ``(v - 100)^2 / 2`` at 0 (``g^T H^-1 g = 10^4``) is 5000 away from its optimum: not
    converged. An indefinite Hessian is never converged, even with a tiny gradient."""
    from types import SimpleNamespace

    import optimistix as optx

    from jaxgait.internal import converged

    stopped = optx.RESULTS.max_steps_reached
    a = 1e-5

    def wiggly(v, _):
        return 0.5 * jnp.sum(v**2) + a * jnp.sum(jnp.sin(v / a))

    def quadratic(v, _):
        return 0.5 * jnp.sum((v - 100.0) ** 2)

    def saddle(v, _):
        return v[0] ** 2 - v[1] ** 2

    v0 = jnp.zeros(1, dtype)
    g, h = jax.grad(wiggly)(v0, None), jax.hessian(wiggly)(v0, None)
    np.testing.assert_allclose([g[0], h[0, 0]], [1.0, 1.0], rtol=1e-6)  # prediction: 1/2
    assert bool(converged(wiggly, SimpleNamespace(value=v0, result=stopped), None))
    assert not bool(converged(quadratic, SimpleNamespace(value=v0, result=stopped), None))
    near = jnp.asarray([1e-9, 1e-9], dtype)
    assert not bool(converged(saddle, SimpleNamespace(value=near, result=stopped), None))
    # optimistix's own verdict stands
    ok = optx.RESULTS.successful
    assert bool(converged(quadratic, SimpleNamespace(value=v0, result=ok), None))


def test_newton_polish_backtracks_an_overshooting_step_and_converged_is_relative():
    """Two closed forms (float64). The pseudo-Huber ``f(v) = sqrt(1 + v^2)`` at ``v = 1`` has
    ``g = 1/sqrt(2)`` and ``H = 2^(-3/2)``: the full Newton step ``H^-1 g = 2`` lands on
    ``v = -1`` (no decrease), half of it on the optimum ``v = 0``; one polished step must pick
    it. ``converged`` compares what is left to gain with ``sqrt(eps) (1 + |f|)``: a quadratic
    ``1e-6`` above its optimum is converged when the objective's level is ``1e4`` (the bar is
    1.5e-4) and not when it is 0 (the bar is 1.5e-8)."""
    from types import SimpleNamespace

    import equinox as eqx
    import optimistix as optx

    from jaxgait.internal import converged, newton_polish

    def huber(v, _):
        return jnp.sum(jnp.sqrt(1.0 + v**2))

    sol = optx.minimise(huber, optx.BFGS(rtol=1e-12, atol=1e-12), jnp.ones(1, jnp.float64),
                        max_steps=1, throw=False)
    sol = eqx.tree_at(lambda s: s.value, sol, jnp.ones(1, jnp.float64))
    polished = newton_polish(huber, sol, None, steps=1)
    np.testing.assert_allclose(polished.value, [0.0], atol=1e-12)

    stopped = optx.RESULTS.max_steps_reached
    d = np.sqrt(2e-6)  # 0.5 d^2 = 1e-6 left to gain

    def level(offset):
        def objective(v, _):
            return 0.5 * jnp.sum((v - 1.0) ** 2) + offset
        return objective

    at = SimpleNamespace(value=jnp.asarray([1.0 - d]), result=stopped)
    assert bool(converged(level(1e4), at, None))
    assert not bool(converged(level(0.0), at, None))
    # near a zero level the bar is sqrt(eps) itself, not sqrt(eps) |f|: 1e-9 left is converged
    close = SimpleNamespace(value=jnp.asarray([1.0 - np.sqrt(2e-9)]), result=stopped)
    assert bool(converged(level(0.0), close, None))
    # ... and not 2 sqrt(eps): 2e-8 left (1.34 sqrt(eps)) is not converged
    short = SimpleNamespace(value=jnp.asarray([1.0 - np.sqrt(4e-8)]), result=stopped)
    assert not bool(converged(level(0.0), short, None))


@pytest.mark.parametrize("case", ["huber", "stopped quadratic", "saddle", "two leaves"])
def test_polish_and_judge_is_newton_polish_then_converged(case):
    """``polish_and_judge`` (what the CMLLR and duration-transform fits call: one loop) gives
    the value of ``newton_polish`` and the verdict of ``converged`` on that value, which the
    tests above check against closed forms (float64): a step that backtracks (pseudo-Huber),
    a fit stopped short of a quadratic's optimum, an indefinite Hessian (never polished, never
    converged), and a fit of two arrays (no exact Newton step: BFGS's own state judges)."""
    import optimistix as optx

    from jaxgait.internal import converged, newton_polish, polish_and_judge

    objectives = {
        "huber": (lambda v, _: jnp.sum(jnp.sqrt(1.0 + v**2)), jnp.ones(1, jnp.float64)),
        "stopped quadratic": (lambda v, _: 0.5 * jnp.sum((v - 1.0) ** 2 * jnp.arange(1, 4)),
                              jnp.zeros(3, jnp.float64)),
        "saddle": (lambda v, _: v[0] ** 2 - v[1] ** 2, jnp.asarray([0.3, 1e-3])),
        "two leaves": (lambda v, _: jnp.sum((v[0] - 2.0) ** 2) + jnp.sum(v[1] ** 2),
                       (jnp.ones(2, jnp.float64), jnp.ones(2, jnp.float64))),
    }
    objective, y0 = objectives[case]
    sol = optx.minimise(objective, optx.BFGS(rtol=1e-14, atol=1e-14), y0, max_steps=1,
                        throw=False)
    polished, ok = polish_and_judge(objective, sol, None, steps=2)
    expected = newton_polish(objective, sol, None, steps=2)
    for a, b in zip(jax.tree_util.tree_leaves(polished.value),
                    jax.tree_util.tree_leaves(expected.value), strict=True):
        np.testing.assert_array_equal(a, b)
    assert bool(ok) == bool(converged(objective, expected, None))
    if case == "stopped quadratic":  # one BFGS step from 0 stops short; Newton finishes it
        assert bool(ok) and not bool(converged(objective, sol, None))
    if case == "saddle":
        assert not bool(ok)
        np.testing.assert_array_equal(polished.value, sol.value)


def test_converged_takes_the_smaller_of_the_predicted_and_the_achieved_decrease():
    """``f(v) = exp(v) - 2 v`` at ``v = 2`` (float64): the Newton step's predicted decrease
    ``g^2 / (2 H) = 1.965`` is below what the step achieves (2.367: the function curves up
    less than its quadratic model in that direction), so the decrement is the prediction. With
    the bar ``sqrt(eps) (1 + |f|)`` at 2.15 (the objective's level set for it) the fit is
    converged; a decrement of twice the prediction, or of the achieved decrease, would not be."""
    from types import SimpleNamespace

    import optimistix as optx

    from jaxgait.internal import converged

    v = 2.0
    g, h = np.exp(v) - 2.0, np.exp(v)
    predicted = 0.5 * g * g / h
    achieved = (np.exp(v) - 2 * v) - (np.exp(v - g / h) - 2 * (v - g / h))
    assert 1.9 < predicted < 2.0 and 2.3 < achieved < 2.4
    eps = float(np.sqrt(np.finfo(np.float64).eps))
    offset = 2.15 / eps - 1.0 - (np.exp(v) - 2 * v)

    def objective(x, _):
        return jnp.sum(jnp.exp(x) - 2.0 * x) + offset

    at = SimpleNamespace(value=jnp.asarray([v]), result=optx.RESULTS.max_steps_reached)
    assert bool(converged(objective, at, None))
    high = SimpleNamespace(value=jnp.asarray([v]), result=optx.RESULTS.max_steps_reached)

    def lower(x, _):  # the bar at 1.9, under the prediction: not converged
        return objective(x, None) - 0.25 / eps

    assert not bool(converged(lower, high, None))


@pytest.mark.parametrize("n", [1, 2, 3])
def test_cofactor_path_matches_the_elimination(rng, n):
    """Matrices up to 3x3 go by cofactors; the elimination (lu_factor / lu_solve) is the
    oracle here, besides numpy above."""
    a = _matrices(rng, n)
    b = rng.normal(size=(5, n, 2))
    lu, perm, parity = linalg.lu_factor(a)
    np.testing.assert_allclose(linalg.solve(a, b), linalg.lu_solve(lu, perm, b), rtol=1e-9,
                               atol=1e-10)
    diag = np.diagonal(np.asarray(lu), axis1=-2, axis2=-1)
    np.testing.assert_allclose(linalg.det(a), np.asarray(parity) * diag.prod(-1), rtol=1e-9)


def test_newton_polish_takes_its_steps_and_leaves_other_fits_alone():
    """Newton on the pseudo-Huber ``sqrt(1 + v^2)`` maps ``v`` to ``-v^3`` (the full step is
    the best of the ladder from 0.5 on): ``steps`` polished steps from 0.5 give exactly the
    iterates -1/8, 1/2^9, -1/2^27 (default 3). Fits of several arrays, or of more than
    ``exact_hessian_size`` parameters, are returned as they are."""
    import equinox as eqx

    from jaxgait.internal import newton_polish

    class Fit(eqx.Module):  # what newton_polish reads of an optimistix solution
        value: object

    def huber(v, _):
        return jnp.sum(jnp.sqrt(1.0 + v**2))

    start = Fit(jnp.full((1, 1), 0.5, jnp.float64))
    iterates = [-0.5**3, 0.5**9, -(0.5**27)]
    for k, want in enumerate(iterates, start=1):
        got = newton_polish(huber, start, None, steps=k).value
        assert got.shape == (1, 1)
        np.testing.assert_allclose(float(got[0, 0]), want, rtol=1e-9)  # v - v (1 + v^2) rounds
    np.testing.assert_allclose(float(newton_polish(huber, start, None).value[0, 0]),
                               iterates[-1], rtol=1e-9)

    def two(p, _):
        return huber(p[0], None) + huber(p[1], None)

    pair = Fit((jnp.full(1, 0.5), jnp.full(1, 0.5)))
    assert newton_polish(two, pair, None) is pair
    big = Fit(jnp.full(5, 0.5))
    assert newton_polish(huber, big, None, exact_hessian_size=4) is big
    np.testing.assert_allclose(newton_polish(huber, big, None, exact_hessian_size=5).value,
                               np.full(5, iterates[-1]), rtol=1e-9)


def test_converged_of_a_large_fit_uses_the_bfgs_inverse_hessian():
    """Beyond ``exact_hessian_size`` parameters the decrement is ``|g^T H_bfgs^-1 g| / 2``
    from BFGS's state: with the objective's level set so that ``sqrt(eps) (1 + |f|)`` lies at
    0.55 of ``|g^T H^-1 g|``, the fit is converged (half of it is below the bar); at a level
    that puts the bar at 0.45, it is not (so the decrement is that half, within 10 %)."""
    import optimistix as optx

    from jaxgait.internal import converged

    rng = np.random.default_rng(4)
    m = rng.normal(size=(70, 70))
    h = m @ m.T / 70 + np.eye(70)
    c = rng.normal(size=70)

    def at_level(offset):
        def objective(v, _):
            return 0.5 * v @ h @ v - c @ v + offset
        return objective

    sol = optx.minimise(at_level(0.0), optx.BFGS(rtol=1e-12, atol=1e-12), jnp.zeros(70),
                        max_steps=3, throw=False)
    assert sol.result != optx.RESULTS.successful
    info = sol.state.f_info
    x = abs(float(info.grad @ info.hessian_inv.mv(info.grad)))
    f0 = float(info.f)
    eps = float(np.sqrt(np.finfo(np.float64).eps))
    for share, want in ((0.55, True), (0.45, False)):
        offset = share * x / eps - 1.0 - f0  # sqrt(eps) (1 + f) = share * x at the iterate
        assert offset + f0 > 0
        moved = optx.minimise(at_level(offset), optx.BFGS(rtol=1e-12, atol=1e-12),
                              jnp.zeros(70), max_steps=3, throw=False)
        assert bool(converged(at_level(offset), moved, None)) is want, (share, x)
