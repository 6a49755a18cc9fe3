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
:math:`A = L L^\top` plus two triangular solves: two ``lax.scan`` passes over frames, each step
vectorised over all static dimensions, ``O(frames * static_feat)`` time and memory. No dense
``frames x frames`` matrix is ever formed.

The VJP is the adjoint solve (one more pair of triangular solves with the stored factor):
with :math:`\lambda = A^{-1} \bar c`,

.. math::
    \bar\mu = P W \lambda, \qquad
    \bar P_i = (W\lambda)_i\, (\mu_i - (W c)_i), \qquad
    \bar\sigma^2_i = -\bar P_i / \sigma^4_i .
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from .._types import Array, ArrayLike, Float
from ..errors import ShapeError
from ._features import HTS_WINDOWS, Windows, check_windows, window_valid_mask

__all__ = ["mlpg", "trajectory_log_density"]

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
    """``(W x)``: ``(frames, D) -> (windows, frames, D)``, zero-filled outside the sequence."""
    outs = []
    for taps in _taps(windows):
        acc = jnp.zeros_like(x)
        for off, c in taps:
            acc = acc + c * _shift(x, off)
        outs.append(acc)
    return jnp.stack(outs)


def _apply_windows_transpose(y: Array, windows: Windows) -> Array:
    """``W^T y``: ``(windows, frames, D) -> (frames, D)``."""
    acc = jnp.zeros_like(y[0])
    for w_i, taps in enumerate(_taps(windows)):
        for off, c in taps:
            acc = acc + c * _shift(y[w_i], -off)
    return acc


def _normal_equations(mean, precision, windows: Windows, half_band: int):
    """Bands ``A_m[t] = A[t, t + m]`` (``m = 0 .. half_band``) and ``b = W^T P mu``."""
    bands = [jnp.zeros_like(mean[0]) for _ in range(half_band + 1)]
    for w_i, taps in enumerate(_taps(windows)):
        p = precision[w_i]
        for a, (off_a, c_a) in enumerate(taps):
            for off_b, c_b in taps[a:]:
                # row r touches frames r + off_a <= r + off_b: entry A[t, t + m] at t = r + off_a
                bands[off_b - off_a] = bands[off_b - off_a] + c_a * c_b * _shift(p, -off_a)
    b = _apply_windows_transpose(precision * mean, windows)
    return jnp.stack(bands), b


def _factor_and_forward(bands, b, half_band: int):
    """Banded Cholesky ``A = L L^T`` fused with ``y = L^{-1} b``.

    The factor is returned as a tuple ``chol`` of ``half_band + 1`` arrays ``(frames, D)``:
    ``chol[0][t] = 1 / L[t, t]`` and ``chol[m][t] = L[t, t - m]``. The scan carries the last
    ``half_band`` rows as a tuple (no concatenation per step) and multiplies by stored
    reciprocals instead of dividing.
    """
    zeros = jnp.zeros_like(b[0])
    ones = jnp.ones_like(b[0])
    # lower entries A[t, t - m] = A_m[t - m]
    lower = tuple(_shift(bands[m], -m) for m in range(1, half_band + 1))
    # previous rows (t-1, t-2, ...), each (inv_diag, L[., . - 1], ...); before frame 0: identity
    rows0 = tuple((ones,) + (zeros,) * half_band for _ in range(half_band))
    y0 = (zeros,) * half_band

    def step(carry, xs):
        rows, ys = carry  # rows[i] is row t - 1 - i, ys[i] = y[t - 1 - i]
        diag, low, b_t = xs
        new = [None] * (half_band + 1)
        for m in range(half_band, 0, -1):  # static band structure, larger m first
            acc = low[m - 1]
            for mp in range(m + 1, half_band + 1):
                acc = acc - new[mp] * rows[m - 1][mp - m]
            new[m] = acc * rows[m - 1][0]
        sq = diag
        for m in range(1, half_band + 1):
            sq = sq - jnp.square(new[m])
        new[0] = lax.rsqrt(sq)
        acc = b_t
        for m in range(1, half_band + 1):
            acc = acc - new[m] * ys[m - 1]
        y_t = acc * new[0]
        row = tuple(new)
        rows = (row,) + rows[:-1] if half_band else rows
        ys = (y_t,) + ys[:-1] if half_band else ys
        return (rows, ys), (row, y_t)

    _, (chol, y) = lax.scan(step, (rows0, y0), (bands[0], lower, b), unroll=_UNROLL)
    return chol, y


def _forward_substitute(chol, b, half_band: int):
    """``y = L^{-1} b``."""

    def step(ys, xs):
        row, b_t = xs
        acc = b_t
        for m in range(1, half_band + 1):
            acc = acc - row[m] * ys[m - 1]
        y_t = acc * row[0]
        return ((y_t,) + ys[:-1] if half_band else ys), y_t

    y0 = (jnp.zeros_like(b[0]),) * half_band
    _, y = lax.scan(step, y0, (chol, b), unroll=_UNROLL)
    return y


def _back_substitute(chol, y, half_band: int):
    """``x = L^{-T} y``; ``L^T[t, t + m] = L[t + m, t] = chol[m][t + m]``."""
    upper = tuple(_shift(chol[m], m) for m in range(1, half_band + 1))

    def step(xs_next, xs):
        inv_diag, up, y_t = xs  # xs_next[i] = x[t + 1 + i]
        acc = y_t
        for m in range(1, half_band + 1):
            acc = acc - up[m - 1] * xs_next[m - 1]
        x_t = acc * inv_diag
        return ((x_t,) + xs_next[:-1] if half_band else xs_next), x_t

    x0 = (jnp.zeros_like(y[0]),) * half_band
    _, x = lax.scan(step, x0, (chol[0], upper, y), reverse=True, unroll=_UNROLL)
    return x


def _precision(variance, windows: Windows):
    n = variance.shape[1]
    valid = window_valid_mask(n, windows).T[:, :, None]  # (windows, frames, 1)
    return jnp.where(valid, 1 / jnp.where(valid, variance, 1), 0)


def _solve_fwd_parts(mean, variance, windows: Windows):
    half_band = _half_band(windows)
    precision = _precision(variance, windows)
    bands, b = _normal_equations(mean, precision, windows, half_band)
    chol, y = _factor_and_forward(bands, b, half_band)
    c = _back_substitute(chol, y, half_band)
    return c, (chol, precision)


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _mlpg_solve(mean, variance, windows):
    return _solve_fwd_parts(mean, variance, windows)[0]


def _mlpg_solve_fwd(mean, variance, windows):
    c, (chol, precision) = _solve_fwd_parts(mean, variance, windows)
    return c, (mean, precision, chol, c)


def _mlpg_solve_bwd(windows, res, g):
    mean, precision, chol, c = res
    half_band = _half_band(windows)
    lam = _back_substitute(chol, _forward_substitute(chol, g, half_band), half_band)
    w_lam = _apply_windows(lam, windows)
    w_c = _apply_windows(c, windows)
    d_mean = precision * w_lam
    d_precision = w_lam * (mean - w_c)
    d_variance = -d_precision * jnp.square(precision)
    return d_mean, d_variance


_mlpg_solve.defvjp(_mlpg_solve_fwd, _mlpg_solve_bwd)


@eqx.filter_jit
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

    solved per static dimension as a banded SPD system by a banded Cholesky in ``lax.scan``
    (``O(frames * static_feat)``), with a custom VJP by the adjoint banded solve. Window rows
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
    mean = jnp.asarray(mean)
    if not jnp.issubdtype(mean.dtype, jnp.floating):
        mean = mean.astype(jnp.result_type(float))
    variance = jnp.asarray(variance, dtype=mean.dtype)
    n_win = len(windows)
    if mean.ndim != 2 or variance.shape != mean.shape or mean.shape[1] % n_win:
        raise ShapeError(
            f"mlpg takes one sequence: mean and variance (frames, {n_win} * static_feat); got "
            f"{mean.shape} and {variance.shape}. Batch with eqx.filter_vmap"
        )
    n, f = mean.shape
    if n == 0:
        raise ShapeError("mlpg got 0 frames")
    d = f // n_win
    to_wtd = lambda x: jnp.moveaxis(x.reshape(n, n_win, d), 1, 0)
    return _mlpg_solve(to_wtd(mean), to_wtd(variance), windows)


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
    to_wtd = lambda x: jnp.moveaxis(x.reshape(n, n_win, d), 1, 0)
    mean_w, var_w = to_wtd(mean), to_wtd(variance)
    precision = _precision(var_w, windows)  # (windows, frames, D)
    if n_valid is not None:
        n_valid = jnp.asarray(n_valid)
        rows = window_valid_mask(n, windows, n_valid=n_valid.astype(jnp.int32)).T[:, :, None]
        pad = (jnp.arange(n) >= n_valid)[None, :, None]
        precision = jnp.where(rows, precision, 0.0)
        unit = jnp.zeros_like(precision).at[0].set(1.0)
        precision = jnp.where(pad & (jnp.arange(n_win) == 0)[:, None, None], unit, precision)
        mean_w = mean_w.at[0].set(jnp.where(pad[0], static, mean_w[0]))
    half_band = _half_band(windows)
    bands, b = _normal_equations(mean_w, precision, windows, half_band)
    chol, y = _factor_and_forward(bands, b, half_band)
    c_bar = _back_substitute(chol, y, half_band)
    wr = _apply_windows(static - c_bar, windows)
    quad = jnp.sum(precision * wr * wr)
    logdet = -2.0 * jnp.sum(jnp.log(chol[0]))
    return -0.5 * quad + 0.5 * logdet - 0.5 * n * d * jnp.log(2 * jnp.pi)
