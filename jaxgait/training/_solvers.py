"""Finishing and judging the small optimistix fits of training (duration M-steps, CMLLR blocks,
duration transforms): an exact Newton polish and the convergence test by the Newton decrement.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .. import _linalg

__all__ = ["newton_polish", "polish_and_judge", "converged"]


_BACKTRACK = (1.0, 0.5, 0.25, 0.125)


def _newton_step(fun, v):
    """The exact Newton step ``H^-1 g`` of ``fun`` at ``v``, the gradient ``g`` and whether the
    step exists (a Hessian that is not positive definite has no Cholesky factor: ``ok`` is
    False, and the step is not finite or meaningless; every caller keeps ``v`` then)."""
    grad = jax.grad(fun)(v)
    hess = jax.hessian(fun)(v)
    chol = _linalg.cholesky(0.5 * (hess + hess.T))  # no LAPACK: see _linalg
    step = _linalg.cholesky_solve(chol, grad)
    ok = jnp.all(jnp.isfinite(chol)) & jnp.all(jnp.isfinite(step))
    return step, grad, ok


def _backtracked(fun, v, step):
    """The best of ``v - t step`` over ``t`` in ``_BACKTRACK`` and its objective (a candidate
    whose value is not finite counts as +inf)."""
    ts = jnp.asarray(_BACKTRACK, dtype=v.dtype)
    candidates = v[None, :] - ts[:, None] * step[None, :]
    values = jax.vmap(fun)(candidates)
    values = jnp.where(jnp.isfinite(values) & jnp.all(jnp.isfinite(candidates), axis=1),
                       values, jnp.inf)
    best = jnp.argmin(values)
    return candidates[best], values[best]


def _small_fit(sol, exact_hessian_size: int):
    """The flat parameters and their shape when ``sol`` is a fit of ONE array of at most
    ``exact_hessian_size`` parameters (exact Newton steps apply), else None."""
    leaves = jax.tree_util.tree_leaves(sol.value)
    if len(leaves) != 1 or leaves[0].size > exact_hessian_size:
        return None
    return leaves[0].ravel(), leaves[0].shape


def _newton_iterations(fun, flat, steps: int, judge: bool):
    """``steps`` backtracked Newton steps of ``fun`` from ``flat``, each kept only where it
    lowers ``fun``, then (``judge``) one more evaluation of the Newton step at the result that
    is not taken but measured: returns ``(value, decrement, f(value))`` with the decrement the
    smaller of the predicted ``g^T H^-1 g / 2`` and the decrease the backtracked step achieves
    (``inf`` where the Hessian is not positive definite). One loop body serves the polish and
    the judgement, so a fit that does both traces (and compiles) it once."""
    zero = jnp.zeros((), jax.eval_shape(fun, flat).dtype)

    def body(i, carry):
        v, _, _ = carry
        f_v = fun(v)
        step, grad, ok = _newton_step(fun, v)
        new, f_new = _backtracked(fun, v, step)
        predicted = 0.5 * jnp.abs(grad @ step)
        achieved = jnp.maximum(f_v - f_new, 0.0)
        decrement = jnp.where(ok, jnp.minimum(predicted, achieved), jnp.inf)
        better = ok & (f_new <= f_v) & (i < steps)  # the judging iteration only measures
        return jnp.where(better, new, v), decrement, f_v

    return jax.lax.fori_loop(0, steps + int(judge), body, (flat, zero, zero))


def _with_value(sol, flat, shape):
    y = sol.value
    return eqx.tree_at(lambda s: s.value, sol, jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(y), [flat.reshape(shape)]))


def _verdict(sol, decrement, f):
    tiny = jnp.sqrt(jnp.finfo(f.dtype).eps) * (1.0 + jnp.abs(f))
    left = jnp.where(jnp.isfinite(decrement), decrement, jnp.inf)
    return (sol.result == optx.RESULTS.successful) | (left <= tiny)


def newton_polish(objective, sol, args, *, exact_hessian_size: int = 64, steps: int = 3):
    """``sol`` with its value moved by ``steps`` exact Newton steps, each kept only where it
    lowers the objective (fits of ONE array of at most ``exact_hessian_size`` parameters; others
    are returned as they are).

    BFGS in float32 stops where rounding leaves its line search no decrease, sometimes just
    short of the Newton-decrement test of :func:`converged`; from there the exact Newton step of
    these small, smooth fits (CMLLR blocks of a joint, duration transforms) is the quadratically
    convergent finish. Each step backtracks (``t = 1, 1/2, 1/4, 1/8`` of the Newton step, the
    best kept) where rounding makes the full step overshoot. A Hessian that is not positive
    definite, or a step that does not lower the objective, leaves the value unchanged. One step
    was not always enough: in the 18-group run of ``jaxgait demo --small`` one transform fit of
    one group was still short of the test after it (a ConvergenceWarning about the library's
    own data); with three, every fit passes. :func:`polish_and_judge` does this and
    :func:`converged` in one loop.
    """
    small = _small_fit(sol, exact_hessian_size)
    if small is None:
        return sol
    flat, shape = small
    value, _, _ = _newton_iterations(lambda v: objective(v.reshape(shape), args), flat,
                                     steps, judge=False)
    return _with_value(sol, value, shape)


def polish_and_judge(objective, sol, args, *, exact_hessian_size: int = 64, steps: int = 3):
    """``(newton_polish(objective, sol, args), converged(objective, polished, args))`` with the
    same numbers, in one loop of ``steps + 1`` Newton evaluations (the last one judges the
    polished value): the fits of training trace the Newton step once instead of twice
    (measured: a CMLLR block fit compiles in 12 s instead of 19 s, vmapped, loaded 2-core
    machine). Fits too big for exact Newton steps are returned as they are and judged by
    :func:`converged` from the BFGS state."""
    small = _small_fit(sol, exact_hessian_size)
    if small is None:
        return sol, converged(objective, sol, args, exact_hessian_size=exact_hessian_size)
    flat, shape = small
    value, decrement, f = _newton_iterations(lambda v: objective(v.reshape(shape), args),
                                             flat, steps, judge=True)
    polished = _with_value(sol, value, shape)
    return polished, _verdict(polished, decrement, f)


def converged(objective, sol, args, *, exact_hessian_size: int = 64):
    """Whether a BFGS fit converged: optimistix says so, or what is left to gain is below the
    resolution of the dtype.

    What is left is measured by the Newton decrement at the last iterate,
    ``lambda^2 / 2 = g^T H^-1 g / 2`` (Boyd & Vandenberghe, sec. 9.5.1: the decrease a Newton
    step would still make), against ``sqrt(eps) (1 + |f|)``. For fits of at most
    ``exact_hessian_size`` parameters (every duration fit, CMLLR blocks of a joint) ``g`` and
    ``H`` are the exact gradient and Hessian of ``objective`` there (a Hessian that is not
    positive definite counts as not converged), and the decrement is the smaller of that
    prediction and the decrease a backtracked Newton step (``t = 1 .. 1/8``) actually achieves:
    in float32, near the optimum of an ill-conditioned fit, ``g`` is rounding noise and
    ``g^T H^-1 g`` predicts gains that no step realises (the full ``jaxgait demo`` reported one
    such fit of 123 groups as unconverged). For bigger fits, the decrement comes from the
    gradient and the inverse-Hessian estimate BFGS holds in its state. In float32 BFGS's line
    search stalls near the optimum (rounding makes no step a decrease) before its tolerance on
    the iterates is met; such an iterate is as good as the dtype allows.
    """
    small = _small_fit(sol, exact_hessian_size)
    if small is not None:
        flat, shape = small
        _, decrement, f = _newton_iterations(lambda v: objective(v.reshape(shape), args), flat,
                                             0, judge=True)
        return _verdict(sol, decrement, f)
    info = sol.state.f_info
    grad = info.grad
    step = info.hessian_inv.mv(grad)
    decrement = 0.5 * jnp.abs(sum(jnp.sum(a * b) for a, b in zip(
        jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(step))))
    return _verdict(sol, decrement, jnp.asarray(info.f))
