r"""Explicit-duration forward-backward and Viterbi for a left-to-right chain (no skips).

A chain of ``S`` states explains ``T`` frames by a segmentation: state ``s`` lasts ``d_s >= 1``
frames (``d_s <= max_duration``), states follow each other in order, state 0 starts at frame 0
and the last state ends at the last frame (so ``sum_s d_s = T``). Its probability is

.. math::
    p(o, d) = \prod_s p_s(d_s) \prod_{t \in \text{segment } s} b_s(o_t).

**Algorithm.** Because there are no skips, the forward variable of state ``s`` only depends on
that of state ``s - 1``, so the recursion runs as one ``lax.scan`` over *states*, each step
vectorised over all frames and durations:

.. math::
    \alpha_s(t) = \log \sum_{d} \exp\big(\alpha_{s-1}(t - d) + \log p_s(d) + E_s(t - d + 1, t)\big)

with :math:`\alpha_s(t)` = log p(o_{0..t}, state s ends at t), :math:`\alpha_{-1}(-1) = 0`, and
the segment sums :math:`E_s(a, b) = \sum_{u=a}^{b} (\log b_s(o_u) - c_u)` taken from prefix sums
*within blocks* of ``max_duration`` frames (a segment spans at most two blocks, so every term
is a sum of at most ``max_duration`` frames, as a tap-by-tap window sum would be; never a
difference of a global cumulative sum, which loses all float32 precision on long sequences).
The block prefix of the end frame leaves the log-sum-exp, so a step only needs one window of
one per-start vector. The backward variable :math:`\beta_s(t)` = log p(o_{t+1..}| state s ends
at t) runs the same way over reversed states, and each state's segment posteriors come out of
that step's log-sum-exp (its ``exp(x - max)`` times a per-start factor, both <= 1), so the whole
posterior costs one exponential per (state, duration, frame) each way and nothing of size
``(states, max_dur, frames)`` is stored.

**Precision.** Every frame's log-likelihoods are shifted by :math:`c_t = \max_s \log b_s(o_t)`,
so the scan's numbers stay near zero instead of growing like the total log-likelihood
(``~1e5`` for a 1000-frame, 162-dim walk, where a float32 ulp is already ``1e-2``); the shift is
added back as :math:`\sum_t c_t` at the end. Segment posteriors are
:math:`\exp(\hat\alpha_{s-1} + \log p_s + E_s + \hat\beta_s)` of these shifted quantities,
normalised per state (each state of the chain occurs exactly once, so its segment posteriors sum
to one; normalising by their own total instead of by the likelihood cancels the rounding that
the forward and backward passes accumulate independently). Measured: float32 posteriors within
~1e-4 of float64 at T=1000, S=30, D=162; without the shift, ~7e-3. The shift is the per-frame
best state among those that can occupy that frame, so a chain whose best segmentation fits
much worse than that state for many frames lets the shifted numbers drift (by that misfit);
float64 is exact regardless.

**Layout.** Everything is ``(states, frames)`` or, inside a step, ``(max_dur, frames)``, frames
on the vector lanes; the windows are built by doubling (no gathers) and carried from one step to
the next so that XLA:CPU materialises each once. Measured cost and the machine's floor: the
bench_hsmm section of ``benchmarks/README.md``.

**Gradients.** The log-likelihood has a custom VJP: its gradient with respect to the frame
log-likelihoods is the state occupancy and with respect to the log duration pmf the duration
occupancy (the EM identities), so ``jax.grad`` costs one forward-backward and then ordinary
autodiff of :func:`observation_log_likelihood` and :func:`jaxgait.duration_log_pmf`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.special import logsumexp

from .._types import Array, ArrayLike, Bool, Float, Int
from ..errors import ConfigurationError, ShapeError
from ._duration import duration_log_pmf
from ._hsmm import LeftRightHSMM

__all__ = [
    "HSMMPosterior",
    "ViterbiPath",
    "observation_log_likelihood",
    "hsmm_posterior",
    "hsmm_log_likelihood",
    "hsmm_viterbi",
]


class HSMMPosterior(eqx.Module):
    """Posterior of a chain given observations (the E step of EM).

    **Fields:**

    - `log_likelihood`: `()` log p(observations); ``-inf`` when the chain cannot explain them.
    - `state_occupancy`: `(frames, states)` p(state s at frame t); rows of valid frames sum to 1
      (all zero when impossible, and on padded frames / states).
    - `duration_occupancy`: `(states, max_dur)` expected number of times state s lasts exactly
      d frames (column ``d - 1``); each valid state's row sums to 1.
    """

    log_likelihood: Float[Array, ""]
    state_occupancy: Float[Array, "frames states"]
    duration_occupancy: Float[Array, "states max_dur"]


class ViterbiPath(eqx.Module):
    """The most likely segmentation (HTS's forced alignment).

    **Fields:**

    - `log_likelihood`: `()` log p(observations, best segmentation); ``-inf`` when impossible.
    - `start`: `(states,)` int first frame of each state.
    - `duration`: `(states,)` int number of frames of each state.

    Padded states (``state_mask`` False) get ``start = n_valid_frames`` and ``duration = 0``;
    when the sequence is impossible every start and duration is 0.
    """

    log_likelihood: Float[Array, ""]
    start: Int[Array, " states"]
    duration: Int[Array, " states"]


def observation_log_likelihood(
    mean: Float[ArrayLike, "states feat"],
    variance: Float[ArrayLike, "states feat"],
    observations: Float[ArrayLike, "frames feat"],
) -> Float[Array, "frames states"]:
    r"""Diagonal-Gaussian log density of every frame under every state.

    .. math::
        \log b_s(o_t) = -\tfrac12 \sum_f \Big( \frac{(o_{tf} - \mu_{sf})^2}{\sigma^2_{sf}}
            + \log(2\pi\sigma^2_{sf}) \Big)

    computed from the differences (not the expanded square, which cancels in float32).

    **Arguments:**

    - `mean`, `variance`: `(states, feat)`.
    - `observations`: `(frames, feat)`.

    **Returns:**

    `(frames, states)`, the dtype of the inputs.

    ```python
    chain, feats = model.chain(labels), jaxgait.take_features(walk.motion)
    logb = observation_log_likelihood(chain.mean, chain.variance, feats)   # (frames, 30)
    ```
    """
    mean = jnp.asarray(mean)
    variance = jnp.asarray(variance, dtype=mean.dtype)
    obs = jnp.asarray(observations, dtype=mean.dtype)
    return _gaussian_log_density(mean, variance, obs).T


@jax.custom_vjp
def _gaussian_log_density(mean, variance, obs):
    """``(states, frames)``: the layout of the recursions (frames on the vector lanes)."""
    # the (frames, states, feat) differences are never stored: a loop over features adds one
    # (states, frames) plane of squared scaled differences per feature. XLA:CPU ran the
    # broadcast-and-reduce form 5x slower (a reduction over a minor axis of 162); the expanded
    # square as two matmuls is faster still but cancels in float32 when the state means lie
    # many standard deviations apart (measured 2026-12, jax 0.10.2).
    inv_t, mean_t, obs_t = (1 / variance).T, mean.T, obs.T

    def add_feature(f, quad):
        return quad + jnp.square(obs_t[f][None, :] - mean_t[f][:, None]) * inv_t[f][:, None]

    zero = jnp.zeros((mean.shape[0], obs.shape[0]), mean.dtype)
    quad = lax.fori_loop(0, mean.shape[1], add_feature, zero, unroll=9)
    log_det = jnp.sum(jnp.log(variance), axis=-1)
    n = mean.shape[-1]
    const = log_det + n * jnp.log(jnp.asarray(2 * jnp.pi, mean.dtype))
    return -0.5 * (quad + const[:, None])


def _gaussian_log_density_fwd(mean, variance, obs):
    return _gaussian_log_density(mean, variance, obs), (mean, variance, obs)


def _gaussian_log_density_bwd(res, g):
    # sufficient statistics by matmuls instead of (frames, states, feat) intermediates; centred
    # on the mean over states so that the expanded squares do not cancel in float32
    mean, variance, obs = res
    g = g.T  # (frames, states)
    ref = jnp.mean(mean, axis=0)
    m, o = mean - ref, obs - ref
    inv = 1 / variance
    n = jnp.sum(g, axis=0)[:, None]  # (states, 1)
    go = g.T @ o  # (states, feat)
    go2 = g.T @ jnp.square(o)
    d_mean = (go - n * m) * inv
    d_variance = 0.5 * jnp.square(inv) * (go2 - 2 * m * go + n * jnp.square(m)) - 0.5 * n * inv
    d_obs = g @ (m * inv) - o * (g @ inv)
    return d_mean, d_variance, d_obs


_gaussian_log_density.defvjp(_gaussian_log_density_fwd, _gaussian_log_density_bwd)


# ------------------------------------------------------------------------------------- checks
def _check(model, observations, max_duration, mask, state_mask):
    if not isinstance(model, LeftRightHSMM):
        raise ShapeError(
            f"expected a LeftRightHSMM (use GaitModel.chain(labels)); got {type(model).__name__}"
        )
    if model.duration_mean.ndim != 1:
        raise ShapeError(
            f"one chain at a time: duration_mean has shape {model.duration_mean.shape}; batch "
            "chains with eqx.filter_vmap"
        )
    if not isinstance(max_duration, int) or isinstance(max_duration, bool) or max_duration < 1:
        raise ConfigurationError(
            f"max_duration must be a positive Python int; got {max_duration!r}"
        )
    obs = jnp.asarray(observations)
    n_states, n_feat = model.mean.shape
    if obs.ndim != 2 or obs.shape[1] != n_feat:
        raise ShapeError(
            f"observations must be (frames, feat={n_feat}); got {obs.shape}. Batch sequences "
            "with eqx.filter_vmap"
        )
    n_frames = obs.shape[0]
    if n_frames == 0 or n_states == 0:
        raise ShapeError(
            f"empty input: {n_frames} frames, {n_states} states; pad with mask instead"
        )
    mask = jnp.ones(n_frames, bool) if mask is None else jnp.asarray(mask)
    state_mask = jnp.ones(n_states, bool) if state_mask is None else jnp.asarray(state_mask)
    if mask.shape != (n_frames,):
        raise ShapeError(f"mask must be (frames={n_frames},) bool; got {mask.shape}")
    if state_mask.shape != (n_states,):
        raise ShapeError(f"state_mask must be (states={n_states},) bool; got {state_mask.shape}")
    return obs, mask.astype(bool), state_mask.astype(bool)


def _frame_and_duration_terms(model, obs, max_duration, mask, state_mask):
    """Sanitised ``logb (states, frames)`` and ``logp (states, max_dur)``.

    Padded frames and states get harmless parameters *before* any log or division, so that
    whatever was padded in (zeros, NaN) reaches neither values nor gradients.
    """
    dtype = jnp.result_type(model.mean.dtype, obs.dtype)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    sm = state_mask[:, None]
    mean = jnp.where(sm, model.mean, 0).astype(dtype)
    variance = jnp.where(sm, model.variance, 1).astype(dtype)
    obs = jnp.where(mask[:, None], obs, 0).astype(dtype)
    d_mean = jnp.where(state_mask, model.duration_mean, 1).astype(dtype)
    d_var = jnp.where(state_mask, model.duration_variance, 1).astype(dtype)
    logb = _gaussian_log_density(mean, variance, obs)
    logp = duration_log_pmf(d_mean, d_var, max_duration)
    return logb, logp


# -------------------------------------------------------------------------- the recursions
def _shifted(logb, mask, state_mask, max_duration):
    """Per-frame shifted log-likelihoods ``e = logb - c`` (``(states, frames)``, zero where
    padded) and ``c (frames,)``.

    ``c_t`` is the best log-likelihood at frame t among the states that can occupy frame t in
    some segmentation (state s needs s frames before it and the later states frames after it).
    """
    valid = state_mask[:, None] & mask[None, :]
    n_states, n_frames = logb.shape
    tv, sv = jnp.sum(mask), jnp.sum(state_mask)
    t = jnp.arange(n_frames)[None, :]
    s = jnp.arange(n_states)[:, None]
    after_t, after_s = tv - 1 - t, sv - 1 - s
    reachable = (
        (s <= t) & (t < (s + 1) * max_duration) & (after_s <= after_t)
        & (after_t < (after_s + 1) * max_duration)
    )
    neg_inf = jnp.array(-jnp.inf, logb.dtype)
    c_reach = jnp.max(jnp.where(valid & reachable, logb, neg_inf), axis=0)
    c_any = jnp.max(jnp.where(valid, logb, neg_inf), axis=0)
    c = jnp.where(jnp.isfinite(c_reach), c_reach, c_any)
    c = lax.stop_gradient(jnp.where(jnp.isfinite(c), c, 0))
    e = jnp.where(valid, logb - c[None, :], 0)
    return e, c


def _block_sums(e, block):
    r"""Segment sums of ``e (states, frames)`` from prefix sums *within blocks* of frames.

    Frames are cut into blocks of ``block = max_duration`` frames, so a segment (at most
    ``max_duration`` frames) lies in one block or in two neighbouring ones, and

    .. math::
        \sum_{u=a}^{b} e_u = \text{head}(b) + \begin{cases}
            \text{before}(a) & \text{same block} \\ \text{tail}(a) & \text{next block}
        \end{cases}

    with head(b) = sum from b's block start to b, before(a) = minus the sum from a's block
    start to a - 1, tail(a) = before(a) + total(a), total(a) = the sum over a's whole block;
    returns ``(head, before, total, total_prev)``, each ``(states, frames)``, ``total_prev(t)``
    the total of the block before t's. Every term is a sum of at most ``max_duration`` frames,
    as a tap-by-tap window sum would be: no global cumulative sum (which loses all float32
    precision over a long sequence), and nothing of size ``(states, max_dur, frames)``.
    """
    n_states, n_frames = e.shape
    n_blocks = -(-n_frames // block)
    x = jnp.pad(e, ((0, 0), (0, n_blocks * block - n_frames)))
    x = x.reshape(n_states * n_blocks, block)
    # inclusive prefix within each block as a matmul with a triangle of ones (a cumsum lowers
    # to a slow reduce-window on XLA:CPU; the matmul sums at most `block` terms, like it)
    upper = jnp.triu(jnp.ones((block, block), e.dtype))
    head = jnp.matmul(x, upper, precision=lax.Precision.HIGHEST)
    before = x - head
    total = jnp.broadcast_to(head[:, -1:], head.shape).reshape(n_states, n_blocks, block)
    total_prev = jnp.pad(total, ((0, 0), (1, 0), (0, 0)))[:, :-1]

    def back(y):
        return y.reshape(n_states, n_blocks * block)[:, :n_frames]

    return back(head), back(before), back(total), back(total_prev)


def _cumsum_frames(x, block=32):
    """Cumulative sum over the last axis (frames) by two small triangular matmuls (within
    blocks, then over block totals): ``jnp.cumsum`` lowers to a reduce-window on XLA:CPU,
    quadratic in the number of frames."""
    n_rows, n_frames = x.shape
    n_blocks = -(-n_frames // block)
    xb = jnp.pad(x, ((0, 0), (0, n_blocks * block - n_frames))).reshape(n_rows, n_blocks, block)
    hi = lax.Precision.HIGHEST
    within = jnp.matmul(xb, jnp.triu(jnp.ones((block, block), x.dtype)), precision=hi)
    before = jnp.matmul(within[..., -1], jnp.triu(jnp.ones((n_blocks, n_blocks), x.dtype), 1),
                        precision=hi)
    return (within + before[..., None]).reshape(n_rows, n_blocks * block)[:, :n_frames]


def _window(v, n, *, ahead: bool, fill):
    """``out[..., k, t] = v[..., t + k]`` (``ahead``) or ``v[..., t - k]``, ``fill`` outside.

    Built by doubling (log2(n) shifted concatenations of static slices): XLA:CPU fuses each into
    one small loop, where a pad-and-reshape skew becomes an index-arithmetic copy and a gather
    was slower (measured 2026-12, jax 0.10.2).
    """
    # materialise the input: otherwise XLA fuses its producers into every level and recomputes
    w = lax.optimization_barrier(v)[..., None, :]
    while w.shape[-2] < n:
        m = w.shape[-2]
        rows = w[..., : min(m, n - m), :]  # rows m.. of the result are rows 0.. shifted by m
        shift = min(m, v.shape[-1])
        pad = jnp.full(rows.shape[:-1] + (shift,), fill, v.dtype)
        keep = v.shape[-1] - shift
        shifted = (jnp.concatenate([rows[..., shift:], pad], -1) if ahead
                   else jnp.concatenate([pad, rows[..., :keep]], -1))
        w = jnp.concatenate([w, shifted], -2)
    return w


def _shift_right(v, fill):
    """``out[..., a] = v[..., a - 1]``, ``out[..., 0] = fill``."""
    return jnp.concatenate([jnp.full(v.shape[:-1] + (1,), fill, v.dtype), v[..., :-1]], -1)


def _reduce0(x, op):
    """``op``-reduce over axis 0 as a pairwise tree of elementwise ops.

    XLA:CPU fuses the tree with the ops that produce ``x`` into one loop over frames, where
    ``jnp.max`` / ``jnp.sum`` over the short leading axis became separate library reductions
    (one more pass over the ``(max_dur, frames)`` array each; measured 2026-12, jax 0.10.2).
    """
    while x.shape[0] > 1:
        half = x.shape[0] // 2
        y = op(x[:half], x[half : 2 * half])
        x = jnp.concatenate([y, x[2 * half :]], axis=0) if x.shape[0] % 2 else y
    return x[0]


def _logsumexp0(x):
    """Log-sum-exp over axis 0, also returning the (finite) shift ``m`` and ``u = exp(x - m)``."""
    m = _reduce0(x, jnp.maximum)
    m = jnp.where(jnp.isfinite(m), m, 0)
    u = jnp.exp(x - m)
    return m + jnp.log(_reduce0(u, jnp.add)), m, u


def _forward(e, logp, *, use_max: bool):
    """Shifted forward variables ``alpha (states, frames)``; with ``use_max`` the max-product
    version and the argmax duration index ``(states, frames)`` (Viterbi).

    ``alpha[s, t]`` = log p(o_0..t, state s ends at t) - sum_{u<=t} c_u. Per state, the segment
    of duration k + 1 ending at t scores ``head(t) + logp[k] + prev(t - k) + before(t - k)``
    (+ ``total_prev(t)`` if it starts in the previous block), so ``head(t)`` leaves the
    log-sum-exp and the step needs one window of one per-start vector.
    """
    n_states, n_frames = e.shape
    n_dur = logp.shape[1]
    sums = _block_sums(e, n_dur)
    t = jnp.arange(n_frames)
    k = jnp.arange(n_dur)[:, None]
    crosses = (t % n_dur)[None, :] < k  # (max_dur, frames): segment [t - k, t] spans 2 blocks
    # prev[a] = log p(previous state ends at a - 1); the virtual state -1 ends at frame -1
    prev0 = jnp.where(t == 0, 0, -jnp.inf).astype(e.dtype)

    def window(v):
        return _window(v, n_dur, ahead=False, fill=-jnp.inf)

    def step(prev_window, xs):
        head, total_prev, logp_s, before_next = xs
        # a segment crossing into t's block also sums the whole previous block: a term of t
        by_end = logp_s[:, None] + prev_window + jnp.where(crosses, total_prev[None, :], 0)
        if use_max:
            alpha = head + jnp.max(by_end, axis=0)
            out = (alpha, jnp.argmax(by_end, axis=0).astype(jnp.int32))
        else:
            alpha = head + _logsumexp0(by_end)[0]
            out = alpha
        # the next state's window is built here and carried, so that XLA materialises it
        # once instead of fusing the window's concatenations into the log-sum-exp passes
        return window(_shift_right(alpha, -jnp.inf) + before_next), out

    head, before, _, total_prev = sums
    before_next = jnp.concatenate([before[1:], jnp.zeros_like(before[:1])], axis=0)
    _, out = lax.scan(step, window(prev0 + before[0]), (head, total_prev, logp, before_next))
    return out, sums


def _read_end(alpha, n_frames, n_states):
    """``alpha[n_states - 1, n_frames - 1]`` (``-inf`` for an empty chain or sequence)."""
    ok = (n_frames >= 1) & (n_states >= 1)
    val = alpha[jnp.maximum(n_states - 1, 0), jnp.maximum(n_frames - 1, 0)]
    return jnp.where(ok, val, -jnp.inf)


def _forward_loglik(logb, logp, mask, state_mask):
    e, c = _shifted(logb, mask, state_mask, logp.shape[1])
    alpha, _ = _forward(e, logp, use_max=False)
    end = _read_end(alpha, jnp.sum(mask), jnp.sum(state_mask))
    return end + jnp.sum(jnp.where(mask, c, 0))


def _posterior(logb, logp, mask, state_mask):
    """Log-likelihood, state occupancy ``(states, frames)`` and duration occupancy."""
    n_states, n_frames = logb.shape
    n_dur = logp.shape[1]
    dtype = logb.dtype
    tv, sv = jnp.sum(mask), jnp.sum(state_mask)
    e, c = _shifted(logb, mask, state_mask, n_dur)
    alpha, sums = _forward(e, logp, use_max=False)
    end = _read_end(alpha, tv, sv)
    possible = jnp.isfinite(end)
    log_likelihood = end + jnp.sum(jnp.where(mask, c, 0))

    t = jnp.arange(n_frames)
    prev_first = jnp.where(t == 0, 0, -jnp.inf).astype(dtype)
    prevs = jnp.concatenate([prev_first[None], _shift_right(alpha[:-1], -jnp.inf)], axis=0)
    terminal = jnp.where(t == tv - 1, 0, -jnp.inf).astype(dtype)
    crosses = (t % n_dur)[None, :] + jnp.arange(n_dur)[:, None] >= n_dur  # [a, a + k]

    head, before, total, _ = sums

    def window(s, h_next, head_s):
        """Window of ``head + beta`` of state s: ``beta[t] = h_next[t + 1]``, or the end."""
        rec = jnp.concatenate([h_next[1:], jnp.full(1, -jnp.inf, dtype)])
        beta = jnp.where(s == sv - 1, terminal, jnp.where(s < sv - 1, rec, -jnp.inf))
        return _window(head_s + beta, n_dur, ahead=True, fill=-jnp.inf)

    def step(ends, xs):
        # ends[k, a] = head[a + k] + log p(o_{a+k+1}.. | state s ends at a + k) (shifted)
        s, before_s, total_s, logp_s, prev, head_before = xs
        # segment of duration k + 1 starting at a: logp[k] + sum e[a..a+k] + beta[a+k]
        by_start = (logp_s[:, None] + ends
                    + (before_s + jnp.where(crosses, total_s[None, :], 0)))  # (max_dur, frames)
        h, m, u = _logsumexp0(by_start)
        log_start = prev + h
        # each valid state occurs exactly once, so its segment posteriors sum to one: normalise
        # by their own total rather than by exp(end), which removes the float32 rounding that
        # the forward and backward recursions accumulate independently over many frames
        norm = logsumexp(log_start)
        ok = possible & (s < sv) & jnp.isfinite(norm)
        norm = jnp.where(ok, norm, 0)
        start_prob = jnp.where(ok, jnp.exp(log_start - norm), 0)
        # p(segment k, a) = u[k, a] * exp(prev[a] + m[a] - norm), both factors <= 1
        weight = jnp.where(ok & jnp.isfinite(h), jnp.exp(prev + m - norm), 0)
        # the previous state's window is built here and carried (materialised once; see
        # _forward)
        return window(s - 1, h, head_before), (start_prob, u @ weight)

    head_before = jnp.concatenate([jnp.zeros_like(head[:1]), head[:-1]], axis=0)
    xs = (jnp.arange(n_states), before, total, logp, prevs, head_before)
    h_last = jnp.full(n_frames, -jnp.inf, dtype)
    ends_last = window(n_states - 1, h_last, head[-1])
    _, (start_prob, duration_occupancy) = lax.scan(step, ends_last, xs, reverse=True)
    # p(state s at t) = p(start_s <= t) - p(start_{s+1} <= t)
    started = _cumsum_frames(start_prob)  # (states, frames)
    started_next = jnp.concatenate([started[1:], jnp.zeros((1, n_frames), dtype)], axis=0)
    occ = jnp.clip(started - started_next, 0, 1)
    valid = state_mask[:, None] & mask[None, :] & possible
    state_occupancy = jnp.where(valid, occ, 0)
    return log_likelihood, state_occupancy, duration_occupancy


@jax.custom_vjp
def _log_likelihood(logb, logp, mask, state_mask):
    return _forward_loglik(logb, logp, mask, state_mask)


def _log_likelihood_fwd(logb, logp, mask, state_mask):
    ll, occ, dur = _posterior(logb, logp, mask, state_mask)
    return ll, (occ, dur)


def _log_likelihood_bwd(res, g):
    occ, dur = res
    return g * occ, g * dur, None, None


_log_likelihood.defvjp(_log_likelihood_fwd, _log_likelihood_bwd)


def _viterbi(logb, logp, mask, state_mask):
    n_states, n_frames = logb.shape
    tv, sv = jnp.sum(mask), jnp.sum(state_mask)
    e, c = _shifted(logb, mask, state_mask, logp.shape[1])
    (alpha, best), _ = _forward(e, logp, use_max=True)
    end = _read_end(alpha, tv, sv)
    possible = jnp.isfinite(end)

    def back(last, xs):
        s, best_s = xs
        active = s <= sv - 1
        d = best_s[jnp.clip(last, 0, n_frames - 1)] + 1
        start = jnp.where(active, last - d + 1, tv)
        dur = jnp.where(active, d, 0)
        return jnp.where(active, start - 1, last), (start, dur)

    _, (start, dur) = lax.scan(back, tv - 1, (jnp.arange(n_states), best), reverse=True)
    start = jnp.where(possible, start, 0).astype(jnp.int32)
    dur = jnp.where(possible, dur, 0).astype(jnp.int32)
    return end + jnp.sum(jnp.where(mask, c, 0)), start, dur


# ------------------------------------------------------------------------------ public API


@eqx.filter_jit
def hsmm_posterior(
    model: LeftRightHSMM,
    observations: Float[ArrayLike, "frames feat"],
    *,
    max_duration: int,
    mask: Bool[ArrayLike, " frames"] | None = None,
    state_mask: Bool[ArrayLike, " states"] | None = None,
) -> HSMMPosterior:
    r"""Explicit-duration forward-backward: log-likelihood, state and duration occupancies.

    .. math::
        \gamma_t(s) = p(s_t = s \mid o), \qquad
        \xi_s(d) = p(\text{state } s \text{ lasts } d \text{ frames} \mid o)

    computed in shifted log space with one ``lax.scan`` over states each way (see the module
    docstring for the recursion and its float32 precision). For gradients of the
    log-likelihood use :func:`hsmm_log_likelihood`, whose custom VJP is this posterior.

    **Arguments:**

    - `model`: one :class:`jaxgait.LeftRightHSMM` chain with `states` states.
    - `observations`: `(frames, feat)`.
    - `max_duration`: static int, the longest duration of a state (frames).
    - `mask`: optional `(frames,)` bool, the valid frames (a prefix); the rest is padding.
    - `state_mask`: optional `(states,)` bool, the valid states (a prefix); the rest is padding.

    The valid chain must start in state 0 at frame 0 and end its last valid state at the last
    valid frame. Pad ragged sequences / label sequences to a static size and batch with
    ``eqx.filter_vmap``.

    **Returns:**

    :class:`HSMMPosterior` with `log_likelihood ()`, `state_occupancy (frames, states)`,
    `duration_occupancy (states, max_dur)`, in the dtype of the model.

    ```python
    feats = jaxgait.take_features(walk.motion)             # (frames, 162)
    post = hsmm_posterior(model.chain(labels), feats, max_duration=40)
    post.state_occupancy.shape                             # (frames, 6 steps * 5 states)
    ```
    """
    obs, mask, state_mask = _check(model, observations, max_duration, mask, state_mask)
    logb, logp = _frame_and_duration_terms(model, obs, max_duration, mask, state_mask)
    ll, occ, dur = _posterior(logb, logp, mask, state_mask)
    return HSMMPosterior(ll, occ.T, dur)


@eqx.filter_jit
def hsmm_log_likelihood(
    model: LeftRightHSMM,
    observations: Float[ArrayLike, "frames feat"],
    *,
    max_duration: int,
    mask: Bool[ArrayLike, " frames"] | None = None,
    state_mask: Bool[ArrayLike, " states"] | None = None,
) -> Float[Array, ""]:
    r"""Log-likelihood of the observations under the chain (forward pass only).

    .. math:: \log p(o) = \log \sum_{d_0 + \dots + d_{S-1} = T} \prod_s p_s(d_s)
        \prod_{t \in s} b_s(o_t)

    ``-inf`` (never NaN) when no segmentation exists. ``jax.grad`` with respect to any model
    parameter (or the observations) is exact: its VJP is the posterior of
    :func:`hsmm_posterior` (finite even when the sequence is impossible: zero).

    **Arguments:**

    - `model`: one :class:`jaxgait.LeftRightHSMM` chain with `states` states.
    - `observations`: `(frames, feat)`.
    - `max_duration`: static int, the longest duration of a state (frames).
    - `mask`: optional `(frames,)` bool, the valid frames (a prefix); the rest is padding.
    - `state_mask`: optional `(states,)` bool, the valid states (a prefix); the rest is padding.

    The valid chain must start in state 0 at frame 0 and end its last valid state at the last
    valid frame. Pad ragged sequences / label sequences to a static size and batch with
    ``eqx.filter_vmap``.

    **Returns:**

    `()` scalar in the dtype of the model.

    ```python
    chain, feats = model.chain(labels), jaxgait.take_features(walk.motion)
    g = jax.grad(lambda m: hsmm_log_likelihood(m, feats, max_duration=40))(chain)
    g.mean.shape   # (30, 162): the gradient is a chain, like `chain`
    ```
    """
    obs, mask, state_mask = _check(model, observations, max_duration, mask, state_mask)
    logb, logp = _frame_and_duration_terms(model, obs, max_duration, mask, state_mask)
    return _log_likelihood(logb, logp, mask, state_mask)


@eqx.filter_jit
def hsmm_viterbi(
    model: LeftRightHSMM,
    observations: Float[ArrayLike, "frames feat"],
    *,
    max_duration: int,
    mask: Bool[ArrayLike, " frames"] | None = None,
    state_mask: Bool[ArrayLike, " states"] | None = None,
) -> ViterbiPath:
    r"""The most likely segmentation (forced alignment): per-state start frame and duration.

    .. math:: \hat d = \arg\max_{d} \prod_s p_s(d_s) \prod_{t \in s} b_s(o_t)

    by the max-product version of the forward recursion and a backtrack over states.

    **Arguments:**

    - `model`: one :class:`jaxgait.LeftRightHSMM` chain with `states` states.
    - `observations`: `(frames, feat)`.
    - `max_duration`: static int, the longest duration of a state (frames).
    - `mask`: optional `(frames,)` bool, the valid frames (a prefix); the rest is padding.
    - `state_mask`: optional `(states,)` bool, the valid states (a prefix); the rest is padding.

    The valid chain must start in state 0 at frame 0 and end its last valid state at the last
    valid frame. Pad ragged sequences / label sequences to a static size and batch with
    ``eqx.filter_vmap``.

    **Returns:**

    :class:`ViterbiPath` with `log_likelihood ()`, `start (states,)`, `duration (states,)`.

    ```python
    feats = jaxgait.take_features(walk.motion)
    path = hsmm_viterbi(model.chain(labels), feats, max_duration=40)
    frames_of_state_3 = slice(int(path.start[3]), int(path.start[3] + path.duration[3]))
    feats[frames_of_state_3]
    ```
    """
    obs, mask, state_mask = _check(model, observations, max_duration, mask, state_mask)
    logb, logp = _frame_and_duration_terms(model, obs, max_duration, mask, state_mask)
    ll, start, dur = _viterbi(logb, logp, mask, state_mask)
    return ViterbiPath(ll, start, dur)
