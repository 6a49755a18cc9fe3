"""Finishing and judging the small optimistix fits of training (duration M-steps, CMLLR blocks,
duration transforms): an exact Newton polish and the convergence test by the Newton decrement.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .. import _linalg

__all__ = ["newton_polish", "converged"]


def newton_polish(objective, sol, args, *, exact_hessian_size: int = 64, steps: int = 3):
    """``sol`` with its value moved by ``steps`` exact Newton steps, each kept only where it
    lowers the objective (fits of ONE array of at most ``exact_hessian_size`` parameters; others
    are returned as they are).

    BFGS in float32 stops where rounding leaves its line search no decrease, sometimes just
    short of the Newton-decrement test of :func:`converged`; from there the exact Newton step of
    these small, smooth fits (CMLLR blocks of a joint, duration transforms) is the quadratically
    convergent finish. A Hessian that is not positive definite, or a step that does not lower
    the objective, leaves the value unchanged. One step was not always enough: in the 18-group
    run of ``jaxgait demo --small`` one transform fit of one group was still short of the test
    after it (a ConvergenceWarning about the library's own data); with three, every fit passes.
    """
    y = sol.value
    leaves = jax.tree_util.tree_leaves(y)
    if len(leaves) != 1 or leaves[0].size > exact_hessian_size:
        return sol
    shape = leaves[0].shape
    flat = leaves[0].reshape(-1)

    def fun(v):
        return objective(v.reshape(shape), args)

    def newton(_, v):
        grad = jax.grad(fun)(v)
        hess = jax.hessian(fun)(v)
        step = _linalg.cholesky_solve(_linalg.cholesky(0.5 * (hess + hess.T)), grad)
        new = v - step
        f_new = fun(new)
        better = jnp.all(jnp.isfinite(new)) & jnp.isfinite(f_new) & (f_new <= fun(v))
        return jnp.where(better, new, v)

    value = jax.lax.fori_loop(0, steps, newton, flat).reshape(shape)
    return eqx.tree_at(lambda s: s.value, sol, jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(y), [value]))


def converged(objective, sol, args, *, exact_hessian_size: int = 64):
    """Whether a BFGS fit converged: optimistix says so, or what is left to gain is below the
    resolution of the dtype.

    What is left is measured by the Newton decrement at the last iterate,
    ``lambda^2 / 2 = g^T H^-1 g / 2`` (Boyd & Vandenberghe, sec. 9.5.1: the decrease a Newton
    step would still make), against ``sqrt(eps) (1 + |f|)``. For fits of at most
    ``exact_hessian_size`` parameters (every duration fit, CMLLR blocks of a joint) ``g`` and
    ``H`` are the exact gradient and Hessian of ``objective`` there (a Hessian that is not
    positive definite counts as not converged); for bigger fits, the gradient and the
    inverse-Hessian estimate BFGS holds in its state. In float32 BFGS's line search stalls near
    the optimum (rounding makes no step a decrease) before its tolerance on the iterates is met;
    such an iterate is as good as the dtype allows.
    """
    y = sol.value
    leaves = jax.tree_util.tree_leaves(y)
    size = sum(x.size for x in leaves)
    if len(leaves) == 1 and size <= exact_hessian_size:
        f = jnp.asarray(objective(y, args))
        flat = leaves[0].reshape(-1)

        def fun(v):
            return objective(v.reshape(leaves[0].shape), args)

        grad = jax.grad(fun)(flat)
        hess = jax.hessian(fun)(flat)
        chol = _linalg.cholesky(0.5 * (hess + hess.T))  # no LAPACK: see _linalg
        step = _linalg.cholesky_solve(chol, grad)
        decrement = 0.5 * jnp.abs(grad @ step)
        decrement = jnp.where(jnp.all(jnp.isfinite(chol)), decrement, jnp.inf)
    else:
        info = sol.state.f_info
        grad = info.grad
        step = info.hessian_inv.mv(grad)
        decrement = 0.5 * jnp.abs(sum(jnp.sum(a * b) for a, b in zip(
            jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(step))))
        f = jnp.asarray(info.f)
    tiny = jnp.sqrt(jnp.finfo(f.dtype).eps) * (1.0 + jnp.abs(f))
    left = jnp.where(jnp.isfinite(decrement), decrement, jnp.inf)
    return (sol.result == optx.RESULTS.successful) | (left <= tiny)
