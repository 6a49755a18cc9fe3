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
the segment sums :math:`E_s(a, b) = \sum_{u=a}^{b} (\log b_s(o_u) - c_u)` accumulated tap by tap
inside the ``max_duration`` window (never as a difference of a global cumulative sum, which
loses all float32 precision on long sequences). The backward variable
:math:`\beta_s(t)` = log p(o_{t+1..}| state s ends at t) runs the same way over reversed states.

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

**Layout.** Segments are indexed by (duration, start frame); the forward pass turns them into
(duration, end frame) and the backward pass the other way by pad-and-reshape skews, so no step
gathers.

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

from ._duration import duration_log_pmf
from ._hsmm import LeftRightHSMM
from ._types import Array, ArrayLike, Bool, Float, Int
from .errors import ConfigurationError, ShapeError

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
    return _gaussian_log_density(mean, variance, obs)


@jax.custom_vjp
def _gaussian_log_density(mean, variance, obs):
    diff = obs[:, None, :] - mean[None, :, :]
    quad = jnp.sum(jnp.square(diff) / variance[None], axis=-1)
    log_det = jnp.sum(jnp.log(variance), axis=-1)
    n = mean.shape[-1]
    return -0.5 * (quad + log_det[None, :] + n * jnp.log(jnp.asarray(2 * jnp.pi, mean.dtype)))


def _gaussian_log_density_fwd(mean, variance, obs):
    return _gaussian_log_density(mean, variance, obs), (mean, variance, obs)


def _gaussian_log_density_bwd(res, g):
    # sufficient statistics by matmuls instead of (frames, states, feat) intermediates; centred
    # on the mean over states so that the expanded squares do not cancel in float32
    mean, variance, obs = res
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
    """Sanitised ``logb (frames, states)`` and ``logp (states, max_dur)``.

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
    logb = observation_log_likelihood(mean, variance, obs)
    logp = duration_log_pmf(d_mean, d_var, max_duration)
    return logb, logp


# -------------------------------------------------------------------------- the recursions
def _shifted(logb, mask, state_mask, max_duration):
    """Per-frame shifted log-likelihoods ``e = logb - c`` (zero where padded) and ``c``.

    ``c_t`` is the best log-likelihood at frame t among the states that can occupy frame t in
    some segmentation (state s needs s frames before it and the later states frames after it).
    """
    valid = mask[:, None] & state_mask[None, :]
    n_frames, n_states = logb.shape
    tv, sv = jnp.sum(mask), jnp.sum(state_mask)
    t = jnp.arange(n_frames)[:, None]
    s = jnp.arange(n_states)[None, :]
    after_t, after_s = tv - 1 - t, sv - 1 - s
    reachable = (
        (s <= t) & (t < (s + 1) * max_duration) & (after_s <= after_t)
        & (after_t < (after_s + 1) * max_duration)
    )
    neg_inf = jnp.array(-jnp.inf, logb.dtype)
    c_reach = jnp.max(jnp.where(valid & reachable, logb, neg_inf), axis=1)
    c_any = jnp.max(jnp.where(valid, logb, neg_inf), axis=1)
    c = jnp.where(jnp.isfinite(c_reach), c_reach, c_any)
    c = lax.stop_gradient(jnp.where(jnp.isfinite(c), c, 0))
    e = jnp.where(valid, logb - c[:, None], 0)
    return e, c


def _segment_sums(e, max_duration):
    """``W[s, k, a] = sum_{u=a}^{a+k} e[u, s]``: segment of state s starting at a, k + 1 frames.

    Accumulated tap by tap (a scan over the ``max_duration`` durations), so each entry is a sum
    of at most ``max_duration`` shifted terms: no global cumulative sum, no cancellation.
    Frames past the end count as zero (such segments are never used).
    """
    n_frames, n_states = e.shape
    x = e.T  # (states, frames)

    def step(carry, _):
        acc, shifted = carry
        acc = acc + shifted
        shifted = jnp.concatenate([shifted[:, 1:], jnp.zeros((n_states, 1), e.dtype)], axis=1)
        return (acc, shifted), acc

    _, w = lax.scan(step, (jnp.zeros_like(x), x), None, length=max_duration)
    return jnp.moveaxis(w, 0, 1)  # (states, max_dur, frames)


def _deskew(m, fill):
    """``out[k, t] = m[k, t - k]`` (``fill`` where ``t < k``), by a pad-and-reshape (no gather)."""
    k, n = m.shape
    padded = jnp.concatenate([m, jnp.full((k, k), fill, m.dtype)], axis=1)  # (k, n + k)
    flat = padded.reshape(-1)[: k * (n + k - 1)]
    return flat.reshape(k, n + k - 1)[:, :n]


def _skew(v, k, fill):
    """``out[j, a] = v[a + j]`` for ``j < k`` (``fill`` past the end), pad-and-reshape."""
    n = v.shape[0]
    row = jnp.concatenate([v, jnp.full(k, fill, v.dtype)])  # (n + k,)
    flat = jnp.concatenate([jnp.broadcast_to(row, (k, n + k)).reshape(-1),
                            jnp.full(k, fill, v.dtype)])
    return flat.reshape(k, n + k + 1)[:, :n]


def _shift_right(v, fill):
    """``out[a] = v[a - 1]``, ``out[0] = fill``."""
    return jnp.concatenate([jnp.full(1, fill, v.dtype), v[:-1]])


def _forward(e, logp, *, use_max: bool):
    """Shifted forward variables ``alpha (states, frames)``; with ``use_max`` also the argmax
    duration index ``(states, frames)`` (Viterbi).

    ``alpha[s, t]`` = log p(o_0..t, state s ends at t) - sum_{u<=t} c_u.
    """
    n_frames, _ = e.shape
    dtype = e.dtype
    w = _segment_sums(e, logp.shape[1])
    # prev[a] = log p(previous state ends at a - 1); the virtual state -1 ends at frame -1
    prev0 = jnp.full(n_frames, -jnp.inf, dtype).at[0].set(0)

    def step(prev, xs):
        w_s, logp_s = xs
        by_start = prev[None, :] + logp_s[:, None] + w_s  # (max_dur, frames): start a, dur k+1
        by_end = _deskew(by_start, -jnp.inf)  # (max_dur, frames): end t
        if use_max:
            best = jnp.argmax(by_end, axis=0)
            alpha = jnp.max(by_end, axis=0)
            out = (alpha, best.astype(jnp.int32))
        else:
            alpha = logsumexp(by_end, axis=0)
            out = alpha
        return _shift_right(alpha, -jnp.inf), out

    _, out = lax.scan(step, prev0, (w, logp))
    return out, w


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
    n_frames, n_states = logb.shape
    max_duration = logp.shape[1]
    dtype = logb.dtype
    tv, sv = jnp.sum(mask), jnp.sum(state_mask)
    e, c = _shifted(logb, mask, state_mask, logp.shape[1])
    alpha, w = _forward(e, logp, use_max=False)
    end = _read_end(alpha, tv, sv)
    possible = jnp.isfinite(end)
    log_likelihood = end + jnp.sum(jnp.where(mask, c, 0))

    prev_first = jnp.full(n_frames, -jnp.inf, dtype).at[0].set(0)
    prevs = jnp.concatenate(
        [prev_first[None], jax.vmap(_shift_right, (0, None))(alpha[:-1], -jnp.inf)], axis=0
    )
    t = jnp.arange(n_frames)
    terminal = jnp.where(t == tv - 1, 0, -jnp.inf).astype(dtype)

    def step(h_next, xs):
        # h_next[a] = log p(o_a.. | next state starts at a) (shifted)
        s, w_s, logp_s, prev = xs
        rec = jnp.concatenate([h_next[1:], jnp.full(1, -jnp.inf, dtype)])  # beta[t] = h[t+1]
        beta = jnp.where(s == sv - 1, terminal, jnp.where(s < sv - 1, rec, -jnp.inf))
        seg_open = logp_s[:, None] + w_s + _skew(beta, max_duration, -jnp.inf)  # (dur, start)
        h = logsumexp(seg_open, axis=0)
        log_seg = prev[None, :] + seg_open
        # each valid state occurs exactly once, so its segment posteriors sum to one: normalise
        # by their own total rather than by exp(end), which removes the float32 rounding that
        # the forward and backward recursions accumulate independently over many frames
        norm = logsumexp(log_seg)
        ok = possible & (s < sv) & jnp.isfinite(norm)
        seg = jnp.where(ok, jnp.exp(log_seg - jnp.where(ok, norm, 0)), 0)
        return h, (jnp.sum(seg, axis=0), jnp.sum(seg, axis=1))

    xs = (jnp.arange(n_states), w, logp, prevs)
    h_last = jnp.full(n_frames, -jnp.inf, dtype)
    _, (start_prob, duration_occupancy) = lax.scan(step, h_last, xs, reverse=True)
    # p(state s at t) = p(start_s <= t) - p(start_{s+1} <= t)
    started = jnp.cumsum(start_prob, axis=1)  # (states, frames)
    started_next = jnp.concatenate([started[1:], jnp.zeros((1, n_frames), dtype)], axis=0)
    occ = jnp.clip(started - started_next, 0, 1).T
    valid = mask[:, None] & state_mask[None, :] & possible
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
    n_frames, n_states = logb.shape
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
    return HSMMPosterior(ll, occ, dur)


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
