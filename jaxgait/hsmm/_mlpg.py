r"""Maximum-likelihood parameter generation (MLPG, Tokuda et al. 2000) by a banded solve.

Given per-frame Gaussian means :math:`\mu` and variances of the window outputs
``[static | delta | delta-delta]``, the most likely static trajectory :math:`c` solves, for each
static dimension independently,

.. math::
    (W^\top P W)\, c = W^\top P \mu, \qquad P = \mathrm{diag}(1 / \sigma^2)

where row ``(w, t)`` of :math:`W` applies window ``w`` centred on frame ``t``. Rows whose taps
leave the sequence get precision zero (HTS's convention, see :func:`jaxgait.window_valid_mask`).
:math:`A = W^\top P W` is symmetric positive definite and banded with half-bandwidth
``2 * max half-width`` (2 for the HTS windows), so the solve is a banded Cholesky
:math:`A = L L^\top` plus two triangular solves, each step vectorised over all static
dimensions, ``O(frames * static_feat)`` time and memory. It is *twisted*: the frames before a
separator of ``half_band`` frames are factorised from the first frame on, those after it from
the last frame back, both in the lanes of one ``lax.scan`` of about ``frames / 2`` steps; a
``half_band x half_band`` Schur complement solves the separator, and one more scan
back-substitutes from the separator outwards (about ``frames`` sequential steps instead of
``2 * frames``; XLA:CPU pays per step far more than per lane at these sizes). No dense
``frames x frames`` matrix is ever formed. The arrays are frame-major ``(frames, windows, D)``
(a free reshape of the ``(frames, feat)`` features); the normal equations are built in one pass
into the rows the factorisation scans, packed ``(frames, half_band + 2, D)``, because XLA:CPU
pays per scanned array and per step; many lanes are solved in chunks (:func:`_solve_lanes`,
:func:`mlpg_walks`). Timings and what was tried: benchmarks/README.md.

The VJP is the adjoint solve (one more pair of triangular solves with the stored factor;
:func:`mlpg_walks` recomputes the factor chunk by chunk instead of storing it):
with :math:`\lambda = A^{-1} \bar c`,

.. math::
    \bar\mu = P W \lambda, \qquad
    \bar P_i = (W\lambda)_i\, (\mu_i - (W c)_i), \qquad
    \bar\sigma^2_i = -\bar P_i / \sigma^4_i .
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .._types import Array, ArrayLike, Float
from ..errors import ShapeError
from ._features import HTS_WINDOWS, Windows, check_windows, window_valid_mask

__all__ = ["mlpg", "mlpg_walks", "trajectory_log_density"]

_UNROLL = 1  # measured: unrolling the tiny step only adds compile time on CPU


def _shift(x: Array, k: int) -> Array:
    """``out[t] = x[t + k]`` along axis 0, zero outside (static ``k``)."""
    n = x.shape[0]
    if k == 0:
        return x
    if abs(k) >= n:
        return jnp.zeros_like(x)
    pad = jnp.zeros((abs(k),) + x.shape[1:], x.dtype)
    if k > 0:
        return jnp.concatenate([x[k:], pad], axis=0)
    return jnp.concatenate([pad, x[:k]], axis=0)


def _taps(windows: Windows):
    """Per window: list of (offset, coefficient) of its nonzero taps, offset = j - h."""
    return [[(j - len(w) // 2, c) for j, c in enumerate(w) if c != 0.0] for w in windows]


def _half_band(windows: Windows) -> int:
    offsets = [o for taps in _taps(windows) for o, _ in taps]
    return max(offsets) - min(offsets) if offsets else 0


def _apply_windows(x: Array, windows: Windows) -> Array:
    """``(W x)``: ``(frames, D) -> (frames, windows, D)``, zero-filled outside the sequence."""
    outs = []
    for taps in _taps(windows):
        acc = jnp.zeros_like(x)
        for off, c in taps:
            acc = acc + c * _shift(x, off)
        outs.append(acc)
    return jnp.stack(outs, axis=1)


def _scan_rows(mean, precision, windows: Windows, half_band: int):
    """Row ``t`` of the normal equations as the factorisation scans it.

    ``(frames, windows, D)`` frame-major means and precisions ->
    ``(frames, half_band + 2, D)``: ``[A[t, t], A[t, t - 1], ..., A[t, t - half_band], b[t]]``
    with ``A = W^T P W`` and ``b = W^T P mu``. Row ``r`` of window ``w`` with taps ``(o_a, c_a)``
    adds ``c_a c_b P_w[r]`` to ``A[r + o_a, r + o_b]``, so ``A[t, t - m]`` sums
    ``c_a c_b P_w[t - o_a]`` over the tap pairs with ``o_a - o_b = m``, and ``b[t]`` sums
    ``c P_w mu_w [t - o]``. Every term is a static slice of ONE zero-padded array, so XLA builds
    the scan's input in one pass (measured: 0.18 ms against 0.33 ms for bands built by shifted
    copies in a windows-major layout, T=1000, D=54).
    """
    taps = _taps(windows)
    n, n_win = mean.shape[0], mean.shape[1]
    h = max((abs(o) for t in taps for o, _ in t), default=0)
    both = jnp.concatenate([precision, precision * mean], axis=1)  # (frames, 2 * windows, D)
    both = jnp.pad(both, ((h, h), (0, 0), (0, 0)))  # frame r at r + h; zero precision outside

    def at(d, i):  # input i at frame t + d, for every t
        return lax.slice_in_dim(both, h + d, h + d + n, axis=0)[:, i]

    zero = jnp.zeros_like(mean[:, 0])
    entries = []
    for m in range(half_band + 1):
        acc = zero
        for w, tw in enumerate(taps):
            for off_a, c_a in tw:
                for off_b, c_b in tw:
                    if off_a - off_b == m:
                        acc = acc + c_a * c_b * at(-off_a, w)
        entries.append(acc)
    acc = zero
    for w, tw in enumerate(taps):
        for off, c in tw:
            acc = acc + c * at(-off, n_win + w)
    return jnp.stack(entries + [acc], axis=1)


def _factor_and_forward(rows, half_band: int):
    """Banded Cholesky ``A = L L^T`` fused with ``y = L^{-1} b``, as one packed array.

    ``rows`` is :func:`_scan_rows`'s output. Returns ``fac`` of shape
    ``(frames, half_band + 2, D)``: ``fac[t, 0] = 1 / L[t, t]``, ``fac[t, m] = L[t, t - m]``
    (``m = 1 .. half_band``) and ``fac[t, -1] = y[t]``. The scan reads one packed slice per frame,
    writes one, and carries the last ``half_band`` rows as one array stacked from single
    vectors: XLA:CPU pays per scanned array and step, so this layout runs the factorisation
    2.3x faster than one array per band with a tuple carry (0.40 against 0.91 ms at T=1000,
    D=54, measured 2026-12-23; carrying the rows as a concatenation of slices was as slow as
    the tuple). Reciprocals of the diagonal are stored, so the solves multiply.
    """
    p = half_band
    if p == 0:  # diagonal A: no recursion
        inv = lax.rsqrt(rows[:, 0])
        return jnp.stack([inv, rows[:, 1] * inv], axis=1)
    k = p + 2  # entries of a row
    # the carry: the last p rows, flat (row t - 1 - i at [i * k, (i + 1) * k)); identity rows
    # before frame 0
    rows0 = jnp.zeros((p * k,) + rows.shape[2:], rows.dtype).at[::k].set(1)

    def step(carry, x):
        prev = [[carry[i * k + j] for j in range(k)] for i in range(p)]  # row t - 1 - i
        new = [None] * (p + 1)
        for m in range(p, 0, -1):  # static band structure, larger m first
            acc = x[m]
            for mp in range(m + 1, p + 1):
                acc = acc - new[mp] * prev[m - 1][mp - m]
            new[m] = acc * prev[m - 1][0]
        sq = x[0]
        for m in range(1, p + 1):
            sq = sq - jnp.square(new[m])
        new[0] = lax.rsqrt(sq)
        acc = x[p + 1]
        for m in range(1, p + 1):
            acc = acc - new[m] * prev[m - 1][p + 1]
        out = [*new, acc * new[0]]
        return jnp.stack(out + [e for row in prev[:-1] for e in row]), jnp.stack(out)

    _, fac = lax.scan(step, rows0, rows, unroll=_UNROLL)
    return fac


def _forward_substitute(fac, b, half_band: int):
    """``y = L^{-1} b`` with the factor of :func:`_factor_and_forward`."""
    p = half_band
    if p == 0:
        return b * fac[:, 0]

    def step(ys, xs):  # ys[i] = y[t - 1 - i]
        inv_diag, low, b_t = xs
        acc = b_t
        for m in range(1, p + 1):
            acc = acc - low[m - 1] * ys[m - 1]
        y_t = acc * inv_diag
        return (y_t,) + ys[:-1], y_t

    xs = (fac[:, 0], tuple(fac[:, m] for m in range(1, p + 1)), b)
    _, y = lax.scan(step, (jnp.zeros_like(b[0]),) * p, xs, unroll=_UNROLL)
    return y


def _back_substitute(fac, y, half_band: int):
    """``x = L^{-T} y``; ``L^T[t, t + m] = L[t + m, t] = fac[t + m, m]``.

    Unlike the factorisation, the substitutions scan separate arrays with a tuple carry: here
    that is the faster layout (0.22 ms against 0.40 for the packed factor read directly with
    the band entries carried, T=1000, D=54).
    """
    p = half_band
    if p == 0:
        return y * fac[:, 0]

    def step(xs_next, xs):  # xs_next[i] = x[t + 1 + i]
        inv_diag, up, y_t = xs
        acc = y_t
        for m in range(1, p + 1):
            acc = acc - up[m - 1] * xs_next[m - 1]
        x_t = acc * inv_diag
        return (x_t,) + xs_next[:-1], x_t

    xs = (fac[:, 0], tuple(_shift(fac[:, m], m) for m in range(1, p + 1)), y)
    _, x = lax.scan(step, (jnp.zeros_like(y[0]),) * p, xs, reverse=True, unroll=_UNROLL)
    return x


def _precision(variance, windows: Windows):
    """``(frames, windows, D)`` precisions, zero on window rows with a tap outside."""
    valid = window_valid_mask(variance.shape[0], windows)[:, :, None]  # (frames, windows, 1)
    return jnp.where(valid, 1 / jnp.where(valid, variance, 1), 0)


# ------------------------------------------------------------------ the twisted (two-ended) solve
# The frames are cut into a top part [0, n1), a separator of p = half_band frames and a bottom
# part [n1 + p, T). The top is factorised from frame 0 down, the bottom from frame T - 1 up (the
# Cholesky factor of the reversed bottom block), both in the lanes of ONE scan of n1 ~ T / 2
# steps; the two parts touch the separator only through their last p rows, so the separator's
# p x p Schur complement needs just those rows' factor entries, and the back substitution runs
# from the separator outwards, again both parts in one scan. Sequential steps: T instead of 2T,
# each step with twice the lanes (XLA:CPU pays per step, not per lane, at these sizes).
# Shorter sequences (T < 4p) use the one-ended solve.


def _split(n: int, p: int) -> tuple[int, int] | None:
    """``(n1, pad)`` of the twisted solve of ``n`` frames (``pad`` identity rows lengthen the
    reversed bottom part to ``n1`` rows), or None for the one-ended solve."""
    if p == 0 or n < 4 * p:
        return None
    n1 = (n - p + 1) // 2
    return n1, n1 - (n - n1 - p)


def _bottom(x, n1: int, p: int, pad: int):
    """``(frames, ..., D) -> (n1, ..., D)``: the bottom part reversed, behind ``pad`` zero rows."""
    bottom = x[n1 + p:][::-1]
    if pad:
        bottom = jnp.concatenate([jnp.zeros((pad,) + x.shape[1:], x.dtype), bottom], axis=0)
    return bottom


def _twist(x, n1: int, p: int, pad: int):
    """``(frames, ..., D) -> (n1, ..., 2D)``: the top part and the reversed bottom part
    (:func:`_bottom`) side by side in the lanes."""
    return jnp.concatenate([x[:n1], _bottom(x, n1, p, pad)], axis=-1)


def _end_rows(fac, coupling, p: int, n1: int):
    """``G = L_end^{-1} C`` for a part whose coupling ``C`` to the separator sits in its last
    ``p`` rows (``L^{-1} C`` is zero above them): ``(p, p, lanes)``, row r, separator column j."""
    g = [[None] * p for _ in range(p)]
    for j in range(p):
        for r in range(p):
            t = n1 - p + r
            acc = coupling[r][j]
            for q in range(r):  # L[t, t - (r - q)] = fac[t, r - q]
                acc = acc - fac[t, r - q] * g[q][j]
            g[r][j] = acc * fac[t, 0]
    return jnp.stack([jnp.stack(row) for row in g])


def _twisted_factor(rows, p: int, n1: int, pad: int):
    """The factor of the twisted solve from :func:`_scan_rows`'s ``rows``: ``(fac, sep)`` with
    ``fac`` the packed factor of both parts ``(n1, p + 2, 2D)`` (last entry: the forward-
    substituted right-hand side) and ``sep = (g, chol, b)``: the parts' end rows ``L^{-1} C``
    ``(2, p, p, D)``, the Cholesky factor of the separator's Schur complement ``(p, p, D)``
    (lower triangle) and the separator's right-hand side ``(p, D)``."""
    d = rows.shape[-1]
    # the bottom part reversed: its row s is frame n - 1 - s, whose entries towards s - m are
    # A[t, t + m] = rows[t + m, m]
    sup = [_shift(rows[:, m], m) for m in range(1, p + 1)]
    flipped = jnp.stack([rows[:, 0], *sup, rows[:, -1]], axis=1)
    both = jnp.concatenate([rows[:n1], _bottom(flipped, n1, p, pad)], axis=-1)
    if pad:  # the padding rows: identity, decoupled
        both = both.at[:pad, 0, d:].set(1)
    fac = _factor_and_forward(both, p)

    def a(i, j):  # A[i, j] of the whole system
        return rows[max(i, j), abs(i - j)] if abs(i - j) <= p else jnp.zeros((d,), rows.dtype)

    g = jnp.stack([
        _end_rows(fac[..., :d], [[a(n1 - p + r, n1 + j) for j in range(p)] for r in range(p)],
                  p, n1),
        _end_rows(fac[..., d:], [[a(n1 + 2 * p - 1 - r, n1 + j) for j in range(p)]
                                 for r in range(p)], p, n1),
    ])
    chol = [[None] * p for _ in range(p)]
    for i in range(p):
        for j in range(i + 1):
            acc = a(n1 + i, n1 + j) - jnp.sum(g[:, :, i] * g[:, :, j], axis=(0, 1))
            for k in range(j):
                acc = acc - chol[i][k] * chol[j][k]
            chol[i][j] = jnp.sqrt(acc) if i == j else acc / chol[j][j]
    zero = jnp.zeros((d,), rows.dtype)
    chol = jnp.stack([jnp.stack([chol[i][j] if j <= i else zero for j in range(p)])
                      for i in range(p)])
    return fac, (g, chol, rows[n1:n1 + p, -1])


def _twisted_finish(fac, y, sep, b_sep, p: int, n1: int, pad: int):
    """The solution from the forward-substituted right-hand side ``y`` ``(n1, 2D)`` of the two
    parts and the separator's own right-hand side ``b_sep`` ``(p, D)``."""
    g, chol, _ = sep
    d = b_sep.shape[-1]
    y_end = jnp.stack([y[n1 - p:, :d], y[n1 - p:, d:]])  # (2, p, D)
    r = b_sep - jnp.sum(g * y_end[:, :, None], axis=(0, 1))  # (p, D)
    z = [None] * p
    for i in range(p):
        acc = r[i]
        for k in range(i):
            acc = acc - chol[i, k] * z[k]
        z[i] = acc / chol[i, i]
    x_sep = [None] * p
    for i in reversed(range(p)):
        acc = z[i]
        for k in range(i + 1, p):
            acc = acc - chol[k, i] * x_sep[k]
        x_sep[i] = acc / chol[i, i]
    x_sep = jnp.stack(x_sep)  # (p, D)
    y_end = y_end - jnp.sum(g * x_sep[None, None], axis=2)
    y = y.at[n1 - p:].set(jnp.concatenate([y_end[0], y_end[1]], axis=-1))
    x = _back_substitute(fac, y, p)
    return jnp.concatenate([x[:, :d], x_sep, x[pad:, d:][::-1]], axis=0)


def _factor(mean, variance, windows: Windows):
    """The factor of ``A = W^T P W`` (with the right-hand side ``W^T P mu`` forward-substituted)
    and the precisions: ``((fac, sep), precision)``, ``sep`` None for the one-ended solve."""
    precision = _precision(variance, windows)
    return _factor_rows(mean, precision, windows), precision


def _factor_rows(mean, precision, windows: Windows):
    """The factor ``(fac, sep)`` of the normal equations of ``(frames, windows, D)`` means and
    precisions: twisted, or one-ended (``sep`` None) for short sequences."""
    half_band = _half_band(windows)
    rows = _scan_rows(mean, precision, windows, half_band)
    split = _split(mean.shape[0], half_band)
    if split is None:
        return _factor_and_forward(rows, half_band), None
    return _twisted_factor(rows, half_band, *split)


def _solve_factored(factor, n: int, half_band: int, g=None):
    """``A^{-1} b`` for the factored right-hand side (``g`` None) or ``A^{-1} g``."""
    fac, sep = factor
    split = _split(n, half_band)
    if split is None:
        y = fac[:, -1] if g is None else _forward_substitute(fac, g, half_band)
        return _back_substitute(fac, y, half_band)
    n1, pad = split
    if g is None:
        y, b_sep = fac[:, -1], sep[2]
    else:
        y = _forward_substitute(fac, _twist(g, n1, half_band, pad), half_band)
        b_sep = g[n1:n1 + half_band]
    return _twisted_finish(fac, y, sep, b_sep, half_band, n1, pad)


def _log_det(factor):
    """``log det A`` (scalar, every lane summed)."""
    fac, sep = factor
    out = -2.0 * jnp.sum(jnp.log(fac[:, 0]))
    if sep is not None:  # the separator's Schur complement
        out = out + 2.0 * jnp.sum(jnp.log(jnp.diagonal(sep[1], axis1=0, axis2=1)))
    return out


def _solve_fwd_parts(mean, variance, windows: Windows):
    factor, precision = _factor(mean, variance, windows)
    c = _solve_factored(factor, mean.shape[0], _half_band(windows))
    return c, (factor, precision)


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _mlpg_solve(mean, variance, windows):
    return _batchable_solve(windows)(mean, variance)


@functools.cache
def _batchable_solve(windows: Windows):
    """The solve of ``(frames, windows, D)`` whose ``vmap`` folds the walks into its lanes.

    vmapped as it is, the packed scan of :func:`_factor_and_forward` carries and writes a
    ``(batch, rows, D)`` slab per step: measured 137-145 ms for 123 walks of T=400, D=54,
    against 90-95 ms for the previous tuple-carry solver. The rule instead solves the walks
    as :func:`mlpg_walks` does (chunks of walks folded into ~256 lanes). Forward only: under
    ``grad`` the custom VJP's own forward is batched as usual.
    """

    @jax.custom_batching.custom_vmap
    def solve(mean, variance):
        return _solve_fwd_parts(mean, variance, windows)[0]

    @solve.def_vmap
    def _rule(axis_size, in_batched, mean, variance):
        mean, variance = (x if b else jnp.broadcast_to(x, (axis_size,) + x.shape)
                          for x, b in zip((mean, variance), in_batched))
        return _solve_walks(mean, variance, solve), True

    return solve


def _mlpg_solve_fwd(mean, variance, windows):
    c, factor, precision = _batchable_fwd(windows)(mean, variance)
    return c, (mean, precision, factor, c)


@functools.cache
def _batchable_fwd(windows: Windows):
    """The custom VJP's forward, its batch axis first under ``vmap``.

    JAX batches a ``custom_vjp`` by giving the forward's primal output the batch axis that the
    batched primal function (:func:`_batchable_solve`'s rule: axis 0) has. Batched as usual,
    the forward's scan writes its output with the batch axis second, and ``grad`` of a
    ``vmap`` then read ``(walks, frames, D)`` as ``(frames, walks, D)``. This rule puts it
    first."""

    def parts(mean, variance):
        c, (factor, precision) = _solve_fwd_parts(mean, variance, windows)
        return c, factor, precision

    fwd = jax.custom_batching.custom_vmap(parts)

    @fwd.def_vmap
    def _rule(axis_size, in_batched, mean, variance):
        in_axes = tuple(0 if b else None for b in in_batched)
        out = jax.vmap(parts, in_axes=in_axes, out_axes=0, axis_size=axis_size)(mean, variance)
        return out, jax.tree.map(lambda _: True, out)

    return fwd


def _mlpg_solve_bwd(windows, res, g):
    mean, precision, factor, c = res
    lam = _solve_factored(factor, mean.shape[0], _half_band(windows), g)
    w_lam = _apply_windows(lam, windows)
    w_c = _apply_windows(c, windows)
    d_mean = precision * w_lam
    d_precision = w_lam * (mean - w_c)
    d_variance = -d_precision * jnp.square(precision)
    return d_mean, d_variance


_mlpg_solve.defvjp(_mlpg_solve_fwd, _mlpg_solve_bwd)

# Lanes (static dimensions, or walks x dimensions folded together) solved per pass of the scans.
# Beyond ~500 lanes a step's slices stop fitting the caches and the time per lane rises 2-3x;
# a lax.map over chunks of 256 lanes keeps each pass small (measured 2026-12-23, T=256, 3024
# lanes = 56 walks of 54: 9.1 ms min / 12.8 median chunked against 24.3 / 30.2 in one pass and
# 18.9 / 21.6 for the previous solver; chunks of 216-512 lanes were alike). The twisted solve
# runs each chunk's lanes twice over (its two parts side by side), so 128 lanes per chunk keep
# its scans at ~256 lanes (measured 2026-12-23, 123 walks of T=400: 64 ms min against 75 with
# 256 per chunk and 79 for the one-ended solve).
_LANE_CHUNK = 128


def _solve_lanes(mean, variance, windows: Windows):
    """:func:`_mlpg_solve` of ``(frames, windows, lanes)``, in chunks of lanes when many."""
    n, n_win, d = mean.shape
    if d <= 2 * _LANE_CHUNK:
        return _mlpg_solve(mean, variance, windows)
    c = _LANE_CHUNK
    k = -(-d // c)
    # padded lanes: mean 0, variance 1 (a well-posed solve, then dropped)
    pad = ((0, 0), (0, 0), (0, k * c - d))
    mean, variance = jnp.pad(mean, pad), jnp.pad(variance, pad, constant_values=1)
    as_walks = lambda x: jnp.moveaxis(x.reshape(n, n_win, k, c), 2, 0)  # noqa: E731
    out = _solve_walks(as_walks(mean), as_walks(variance),
                       lambda m, v: _mlpg_solve(m, v, windows))  # (k, frames, c)
    return jnp.moveaxis(out, 0, 1).reshape(n, k * c)[:, :d]


def _over_walk_chunks(fn, arrays, fills, n_walks: int):
    """``fn`` over chunks of walks: each array ``(walks, frames, ..., D)`` is cut into chunks
    of walks (padded with ``fills``, well-posed dummy walks that are dropped), each chunk's walks
    folded into the lanes ``(frames, ..., c * D)``; ``fn``'s folded outputs come back
    ``(walks, frames, ..., D)``."""
    d = arrays[0].shape[-1]
    c = max(1, min(n_walks, _LANE_CHUNK // d))  # walks per chunk: about _LANE_CHUNK lanes
    k = -(-n_walks // c)
    if k * c > n_walks:
        arrays = [jnp.pad(x, ((0, k * c - n_walks),) + ((0, 0),) * (x.ndim - 1),
                          constant_values=v) for x, v in zip(arrays, fills)]

    def fold(x):  # (c, frames, ..., D) -> (frames, ..., c * D)
        return jnp.moveaxis(x, 0, -2).reshape(x.shape[1:-1] + (c * d,))

    def unfold(y):  # (frames, ..., c * D) -> (c, frames, ..., D)
        return jnp.moveaxis(y.reshape(y.shape[:-1] + (c, d)), -2, 0)

    def one_chunk(xs):
        out = fn(*(fold(x) for x in xs))
        return tuple(unfold(y) for y in out)

    chunks = [x.reshape((k, c) + x.shape[1:]) for x in arrays]
    out = lax.map(one_chunk, tuple(chunks))
    return tuple(y.reshape((k * c,) + y.shape[2:])[:n_walks] for y in out)


def _solve_walks(mean, variance, solve):
    """``solve`` of ``(walks, frames, windows, D)`` a chunk of walks at a time, each chunk's
    walks folded into the lanes of one solve: ``-> (walks, frames, D)``."""
    (out,) = _over_walk_chunks(lambda m, v: (solve(m, v),), (mean, variance), (0, 1),
                               mean.shape[0])
    return out


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _walks_solve(mean, variance, windows: Windows):
    """MLPG of ``(walks, frames, windows, D)`` in chunks of walks (:func:`mlpg_walks`).

    Its own VJP so that the backward pass recomputes each chunk's factor, instead of the
    chunks' ``lax.map`` stacking every chunk's residuals (folded means, precisions and factor
    rows, ~14 MiB per array for 56 walks of 288 frames) in zero-filled buffers that the
    backward reads again."""
    return _solve_walks(mean, variance, lambda m, v: _solve_fwd_parts(m, v, windows)[0])


def _walks_solve_fwd(mean, variance, windows):
    c = _walks_solve(mean, variance, windows)
    return c, (mean, variance, c)


def _walks_solve_bwd(windows, res, g):
    mean, variance, c = res

    def chunk_bwd(m, v, c_chunk, g_chunk):
        factor, precision = _factor(m, v, windows)
        return _mlpg_solve_bwd(windows, (m, precision, factor, c_chunk), g_chunk)

    return _over_walk_chunks(chunk_bwd, (mean, variance, c, g), (0, 1, 0, 0), mean.shape[0])


_walks_solve.defvjp(_walks_solve_fwd, _walks_solve_bwd)


def mlpg_walks(mean, variance, windows: Windows):
    """MLPG of many walks of one length: ``(walks, frames, feat) -> (walks, frames, D)``.

    The walks are solved a chunk at a time (a ``lax.map``), the walks of a chunk folded into the
    lanes of one solve (about :data:`_LANE_CHUNK` lanes). The chunks are cut along the walks
    axis, where the walks lie contiguous, so each chunk's fold is a small transpose that stays in
    the caches. Measured 2026-12-23 (T=256, 56 walks of 54 dimensions, 2-core CPU): 10-12 ms,
    against 27-31 ms for all walks folded into 3024 lanes of one solve (the fold is then a
    transpose of every frame-level Gaussian) and 26-28 ms for ``vmap`` of the single solve.
    Each column is solved exactly as alone; differentiable (a custom VJP that solves the
    adjoint system chunk by chunk, the factor recomputed there).
    """
    windows = check_windows(windows)
    n_walks, n, f = mean.shape
    n_win = len(windows)
    split = lambda x: x.reshape(n_walks, n, n_win, f // n_win)  # noqa: E731
    return _walks_solve(split(mean), split(variance), windows)


def mlpg(
    mean: Float[ArrayLike, "frames feat"],
    variance: Float[ArrayLike, "frames feat"],
    *,
    windows: Sequence[Sequence[float]] = HTS_WINDOWS,
) -> Float[Array, "frames static_feat"]:
    r"""The maximum-likelihood static trajectory under the windows (MLPG).

    .. math::
        \hat c = \arg\max_c \mathcal N(W c;\, \mu, \Sigma)
               = (W^\top \Sigma^{-1} W)^{-1} W^\top \Sigma^{-1} \mu

    solved per static dimension as a banded SPD system by a banded Cholesky in ``lax.scan``,
    factorised from both ends of the sequence at once (about ``frames`` sequential steps,
    ``O(frames * static_feat)`` work), with a custom VJP by the adjoint banded solve. Window rows
    whose nonzero taps fall outside the sequence get precision zero. Keeps the input dtype;
    works under ``jit``, ``vmap`` and ``grad``.

    **Arguments:**

    - `mean`: `(frames, feat)` means of ``[static | delta | delta-delta]``, window-major
      (``feat = windows * static_feat``, the layout of :func:`jaxgait.delta_features`).
    - `variance`: `(frames, feat)` variances (> 0).
    - `windows`: static window set, default :data:`jaxgait.HTS_WINDOWS`.

    **Returns:**

    `(frames, static_feat)` trajectory.

    ```python
    chain = model.chain(labels)                            # 30 states, (30, 162) means, variances
    state_of_frame = jnp.repeat(jnp.arange(chain.n_states), 8)   # 8 frames per state
    traj = jaxgait.mlpg(chain.mean[state_of_frame], chain.variance[state_of_frame])   # (240, 54)
    ```
    """
    windows = check_windows(windows)
    if not hasattr(mean, "shape"):
        mean = np.asarray(mean)
    if not hasattr(variance, "shape"):
        variance = np.asarray(variance)
    n_win = len(windows)
    if len(mean.shape) != 2 or variance.shape != mean.shape or mean.shape[1] % n_win:
        raise ShapeError(
            f"mlpg takes one sequence: mean and variance (frames, {n_win} * static_feat); got "
            f"{mean.shape} and {variance.shape}. Batch with eqx.filter_vmap"
        )
    if mean.shape[0] == 0:
        raise ShapeError("mlpg got 0 frames")
    return _mlpg_jit(mean, variance, windows)


# jax.jit with the windows static, called by a plain function that checks the arguments: its C++
# dispatch costs ~15 us a call where eqx.filter_jit's costs ~70-100 us (measured 2026-12-23, a
# tenth of a T=1000, D=54 solve).
@partial(jax.jit, static_argnames="windows")
def _mlpg_jit(mean, variance, windows: Windows):
    mean = jnp.asarray(mean)
    if not jnp.issubdtype(mean.dtype, jnp.floating):
        mean = mean.astype(jnp.result_type(float))
    variance = jnp.asarray(variance, dtype=mean.dtype)
    n, f = mean.shape
    n_win = len(windows)
    d = f // n_win
    # (frames, windows, D) is a free reshape of the window-major feature layout
    return _solve_lanes(mean.reshape(n, n_win, d), variance.reshape(n, n_win, d), windows)


def trajectory_log_density(
    static: Float[ArrayLike, "frames static_feat"],
    mean: Float[ArrayLike, "frames feat"],
    variance: Float[ArrayLike, "frames feat"],
    *,
    windows: Sequence[Sequence[float]] = HTS_WINDOWS,
    n_valid: Array | int | None = None,
) -> Float[Array, ""]:
    r"""Log density of a static trajectory under the trajectory model of frame-level Gaussians.

    The trajectory HMM (Zen, Tokuda & Kitamura 2007) reads MLPG's normal equations as a
    density of static trajectories:

    .. math::
        \log \mathcal N(c;\, \bar c, R^{-1}) = -\tfrac12 (c - \bar c)^\top R\, (c - \bar c)
            + \tfrac12 \log\det R - \tfrac{TD}{2}\log 2\pi,
        \qquad R = W^\top P W,\quad \bar c = R^{-1} W^\top P \mu,

    computed in ``O(frames * static_feat)`` from the banded Cholesky factor MLPG uses
    (``log det R = 2 sum log diag L``) and ``(c - c_bar)^T R (c - c_bar) = sum P (W (c -
    c_bar))^2``. Differentiable (reverse mode through the factorisation's scan).

    **Arguments:**

    - `static`: `(frames, static_feat)` the trajectory ``c``.
    - `mean`, `variance`: `(frames, feat)` window-major frame-level Gaussians (as :func:`mlpg`).
    - `windows`: the window set.
    - `n_valid`: frames of the trajectory when the arrays are padded beyond it: the padded
      frames are decoupled (window rows with a tap there get precision zero, their static rows
      a unit prior centred on ``static``), which adds nothing that depends on ``mean`` or
      ``variance``.

    **Returns:** the log density (scalar).

    ```python
    from jaxgait.internal import trajectory_log_density

    chain = model.chain(labels)
    state_of_frame = jnp.repeat(jnp.arange(chain.n_states), 8)
    mu, var = chain.mean[state_of_frame], chain.variance[state_of_frame]
    c = jaxgait.mlpg(mu, var)
    trajectory_log_density(c, mu, var)     # the density's maximum: c is its mean
    ```
    """
    windows = check_windows(windows)
    static = jnp.asarray(static)
    mean = jnp.asarray(mean, static.dtype)
    variance = jnp.asarray(variance, static.dtype)
    n, f = mean.shape
    n_win = len(windows)
    d = f // n_win
    if static.shape != (n, d) or variance.shape != mean.shape:
        raise ShapeError(f"static (frames, {d}) and mean/variance (frames, {f}) must match; got "
                         f"{static.shape}, {mean.shape}, {variance.shape}")
    mean_w, var_w = mean.reshape(n, n_win, d), variance.reshape(n, n_win, d)
    precision = _precision(var_w, windows)  # (frames, windows, D)
    if n_valid is not None:
        n_valid = jnp.asarray(n_valid)
        rows = window_valid_mask(n, windows, n_valid=n_valid.astype(jnp.int32))[:, :, None]
        pad = (jnp.arange(n) >= n_valid)[:, None, None]
        precision = jnp.where(rows, precision, 0.0)
        static_row = (jnp.arange(n_win) == 0)[None, :, None]
        precision = jnp.where(pad, jnp.where(static_row, 1.0, 0.0), precision)
        mean_w = mean_w.at[:, 0].set(jnp.where(pad[:, 0], static, mean_w[:, 0]))
    factor = _factor_rows(mean_w, precision, windows)
    c_bar = _solve_factored(factor, n, _half_band(windows))
    wr = _apply_windows(static - c_bar, windows)
    quad = jnp.sum(precision * wr * wr)
    logdet = _log_det(factor)
    return -0.5 * quad + 0.5 * logdet - 0.5 * n * d * jnp.log(2 * jnp.pi)
