"""Small dense linear algebra in plain XLA operations (no LAPACK custom calls).

Why not ``jnp.linalg``: on XLA:CPU (jaxlib 0.10) a *batched* LAPACK call (``getrf``, ``potrf``,
``trsm``, ...) splits its batch over the intra-op thread pool and blocks its own pool thread
until the pieces are done. When two such calls run at once (the thunk runtime runs independent
operations concurrently, e.g. the vmapped CMLLR fits of adaptation) on a machine with two cores,
both pool threads wait for work queued behind themselves and the program never finishes
(seen: ``adapt_all`` hung in ``lapack_spotrf_ffi`` + ``lapack_strsm_ffi``, both in
``ParallelBatchMap``'s ``BlockingCounter::Wait``, on a 2-core machine, 0 % CPU). The matrices
the library factorises are small (3x3 CMLLR blocks, their 4x4 statistics, Hessians of at most
64 parameters; at most 162x162 with ``blocking="full"``), so Gaussian elimination written as a
``lax.fori_loop`` of vectorised row operations costs nothing next to the rest of a fit and
vmaps into ordinary fused loops.

Matrices of at most 3x3 are inverted by cofactors (no loop at all). Functions take ONE matrix
(``(n, n)``) or a batch (``(..., n, n)``, mapped with :func:`jnp.vectorize`). Derivatives are
defined by the usual matrix identities (``d inv(A) = -A^-1 dA A^-1``, ``d log|det A| = tr(A^-1
dA)``, ``d A^-1 b = A^-1 (db - dA x)``), not by differentiating the elimination.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._types import Array, Float

__all__ = ["lu_factor", "lu_solve", "solve", "inv", "slogdet", "det", "cholesky",
           "cholesky_solve"]


def _lu_single(a):
    n = a.shape[-1]
    idx = jnp.arange(n)

    def step(k, carry):
        lu, perm, sign = carry
        col = jnp.where(idx >= k, jnp.abs(lu[:, k]), -jnp.inf)
        p = jnp.argmax(col)  # partial pivoting: the largest entry on or below the diagonal
        row_k, row_p = lu[k], lu[p]
        lu = lu.at[k].set(row_p).at[p].set(row_k)
        perm_k, perm_p = perm[k], perm[p]
        perm = perm.at[k].set(perm_p).at[p].set(perm_k)
        sign = jnp.where(p != k, -sign, sign)
        pivot = lu[k, k]
        mult = jnp.where(idx > k, lu[:, k] / jnp.where(pivot == 0, 1, pivot), 0)
        lu = lu - jnp.where(idx[None, :] > k, mult[:, None] * lu[k][None, :], 0)
        lu = lu.at[:, k].set(jnp.where(idx > k, mult, lu[:, k]))
        return lu, perm, sign

    return jax.lax.fori_loop(0, n, step, (a, idx, jnp.ones((), a.dtype)))


def lu_factor(a: Float[Array, "*batch n n"]):
    """``(lu, perm, sign)``: ``A[perm] = L U`` with unit-lower ``L`` and upper ``U`` packed in
    ``lu``, and ``sign`` the permutation's parity (+1 or -1)."""
    return jnp.vectorize(_lu_single, signature="(n,n)->(n,n),(n),()")(a)


def _lu_solve_single(lu, perm, b):  # b (n, m)
    n = lu.shape[-1]
    idx = jnp.arange(n)
    x = b[perm]

    def forward(i, x):  # unit lower triangle
        row = jnp.where(idx < i, lu[i], 0)
        return x.at[i].set(x[i] - row @ x)

    def backward(j, x):
        i = n - 1 - j
        row = jnp.where(idx > i, lu[i], 0)
        return x.at[i].set((x[i] - row @ x) / lu[i, i])

    x = jax.lax.fori_loop(0, n, forward, x)
    return jax.lax.fori_loop(0, n, backward, x)


def lu_solve(lu, perm, b: Float[Array, "*batch n m"]):
    """Solve ``A x = b`` from :func:`lu_factor`'s ``(lu, perm)``; ``b`` is ``(..., n, m)``."""
    return jnp.vectorize(_lu_solve_single, signature="(n,n),(n),(n,m)->(n,m)")(lu, perm, b)


def _adjugate_det(a):
    """``(adj A, det A)`` of 1x1, 2x2 and 3x3 matrices by cofactors: elementwise arithmetic, no
    loop (the CMLLR blocks of a joint are 3x3; there the loops of the elimination cost more than
    the arithmetic)."""
    n = a.shape[-1]
    if n == 1:
        return jnp.ones_like(a), a[..., 0, 0]
    if n == 2:
        a00, a01, a10, a11 = a[..., 0, 0], a[..., 0, 1], a[..., 1, 0], a[..., 1, 1]
        adj = jnp.stack([jnp.stack([a11, -a01], -1), jnp.stack([-a10, a00], -1)], -2)
        return adj, a00 * a11 - a01 * a10
    c = [[None] * 3 for _ in range(3)]  # c[i][j]: cofactor of entry (i, j)
    for i in range(3):
        for j in range(3):
            r0, r1 = [r for r in range(3) if r != i]
            k0, k1 = [k for k in range(3) if k != j]
            minor = a[..., r0, k0] * a[..., r1, k1] - a[..., r0, k1] * a[..., r1, k0]
            c[i][j] = minor if (i + j) % 2 == 0 else -minor
    adj = jnp.stack([jnp.stack([c[j][i] for j in range(3)], -1) for i in range(3)], -2)
    det = a[..., 0, 0] * c[0][0] + a[..., 0, 1] * c[0][1] + a[..., 0, 2] * c[0][2]
    return adj, det


def _solve_matrix(a, b):
    if a.shape[-1] <= 3:
        adj, d = _adjugate_det(a)
        return (adj @ b) / d[..., None, None]
    lu, perm, _ = lu_factor(a)
    return lu_solve(lu, perm, b)


@jax.custom_jvp
def _solve(a, b):
    return _solve_matrix(a, b)


@_solve.defjvp
def _solve_jvp(primals, tangents):
    a, b = primals
    da, db = tangents
    x = _solve(a, b)
    return x, _solve(a, db - da @ x)


def solve(a: Float[Array, "*batch n n"], b: Float[Array, "*batch n"] | Float[Array, "*batch n m"]):
    """``A^-1 b`` for a vector (``(..., n)``) or matrix (``(..., n, m)``) right-hand side."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    if b.ndim == a.ndim - 1:
        return _solve(a, b[..., None])[..., 0]
    return _solve(a, b)


def inv(a: Float[Array, "*batch n n"]) -> Float[Array, "*batch n n"]:
    """``A^-1`` (singular ``A``: non-finite entries, as ``jnp.linalg.inv``)."""
    a = jnp.asarray(a)
    eye = jnp.broadcast_to(jnp.eye(a.shape[-1], dtype=a.dtype), a.shape)
    return _solve(a, eye)


@jax.custom_jvp
def slogdet(a: Float[Array, "*batch n n"]):
    """``(sign, log|det A|)`` as ``jnp.linalg.slogdet`` (sign 0 and -inf for a singular A)."""
    if a.shape[-1] <= 3:
        d = _adjugate_det(a)[1]
        return jnp.sign(d), jnp.log(jnp.abs(d))
    lu, _, parity = lu_factor(a)
    diag = jnp.diagonal(lu, axis1=-2, axis2=-1)
    sign = parity * jnp.prod(jnp.sign(diag), axis=-1)
    return sign, jnp.sum(jnp.log(jnp.abs(diag)), axis=-1)


@slogdet.defjvp
def _slogdet_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    sign, logabs = slogdet(a)
    dlog = jnp.trace(_solve(a, da), axis1=-2, axis2=-1)
    return (sign, logabs), (jnp.zeros_like(sign), dlog)


def det(a: Float[Array, "*batch n n"]) -> Float[Array, "*batch"]:
    """``det A`` (differentiable through :func:`slogdet`)."""
    sign, logabs = slogdet(a)
    return sign * jnp.exp(logabs)


def _cholesky_single(h):
    n = h.shape[-1]
    idx = jnp.arange(n)

    def step(j, low):
        s = h[:, j] - low @ low[j]  # columns >= j of low are still zero
        d = jnp.sqrt(s[j])  # NaN when h is not positive definite
        col = jnp.where(idx > j, s / d, jnp.where(idx == j, d, 0))
        return low.at[:, j].set(col)

    return jax.lax.fori_loop(0, n, step, jnp.zeros_like(h))


def cholesky(h: Float[Array, "*batch n n"]) -> Float[Array, "*batch n n"]:
    """Lower Cholesky factor of a symmetric positive definite ``h`` (NaN where it is not);
    only the lower triangle of ``h`` is read."""
    return jnp.vectorize(_cholesky_single, signature="(n,n)->(n,n)")(jnp.asarray(h))


def _cholesky_solve_single(low, b):
    n = low.shape[-1]
    idx = jnp.arange(n)

    def forward(i, y):
        row = jnp.where(idx < i, low[i], 0)
        return y.at[i].set((y[i] - row @ y) / low[i, i])

    def backward(j, x):
        i = n - 1 - j
        col = jnp.where(idx > i, low[:, i], 0)  # row i of L^T
        return x.at[i].set((x[i] - col @ x) / low[i, i])

    y = jax.lax.fori_loop(0, n, forward, b)
    return jax.lax.fori_loop(0, n, backward, y)


def cholesky_solve(low: Float[Array, "*batch n n"], b: Float[Array, "*batch n"]):
    """``H^-1 b`` from ``low = cholesky(H)`` (a vector right-hand side)."""
    return jnp.vectorize(_cholesky_solve_single, signature="(n,n),(n)->(n)")(low, b)
