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
