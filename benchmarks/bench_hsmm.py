"""Benchmark: explicit-duration HSMM forward-backward (jaxgait vs a numpy reference).

Times, after compilation, the median (and min) of repeats of
  (a) ``hsmm_posterior`` at T=1000, S=30, max_duration=40, D=162 against a straightforward numpy
      explicit-duration forward-backward written below (the reference, float64);
  (b) a ragged batch of 123 sequences of up to T=400 (``eqx.filter_vmap`` with masks) against the
      reference looped over the sequences;
  (c) ``jax.grad`` of ``hsmm_log_likelihood`` (all model parameters) against its forward.
Compile times are reported separately. Run: ``python benchmarks/bench_hsmm.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _timing import first_call, report, timeit, timeit_pair  # noqa: E402 (sibling module)
from scipy.special import logsumexp

import jaxgait


def numpy_posterior(dm, dv, mean, var, obs, max_duration):
    """Textbook explicit-duration forward-backward, log space, loops over frames."""
    t_len = obs.shape[0]
    n_states = mean.shape[0]
    d = np.arange(1, max_duration + 1)
    logits = -0.5 * (d[None] - dm[:, None]) ** 2 / dv[:, None]
    logp = logits - logsumexp(logits, axis=1, keepdims=True)  # (S, Dmax)
    logb = -0.5 * (((obs[:, None] - mean[None]) ** 2 / var[None]).sum(-1)
                   + np.log(2 * np.pi * var).sum(-1)[None])  # (T, S)
    cum = np.concatenate([np.zeros((1, n_states)), np.cumsum(logb, 0)])  # float64 reference
    alpha = np.full((t_len, n_states), -np.inf)  # state s ends at t
    for t in range(t_len):
        dd = np.arange(1, min(max_duration, t + 1) + 1)
        starts = t - dd + 1
        seg = cum[t + 1] - cum[starts]  # (nd, S)
        prev = np.full((len(dd), n_states), -np.inf)
        prev[:, 1:] = np.where(starts[:, None] > 0, alpha[np.maximum(starts - 1, 0), :-1],
                               -np.inf)
        prev[:, 0] = np.where(starts == 0, 0.0, -np.inf)
        alpha[t] = logsumexp(prev + logp[:, dd - 1].T + seg, axis=0)
    ll = alpha[-1, -1]
    beta = np.full((t_len, n_states), -np.inf)  # after state s ends at t
    beta[-1, -1] = 0.0
    dur = np.zeros((n_states, max_duration))
    end_prob = np.zeros((t_len, n_states))
    for t in range(t_len - 1, -1, -1):
        if t < t_len - 1:
            dd = np.arange(1, min(max_duration, t_len - 1 - t) + 1)
            ends = t + dd
            seg = cum[ends + 1, 1:] - cum[t + 1, 1:]
            beta[t, :-1] = logsumexp(logp[1:, dd - 1].T + seg + beta[ends, 1:], axis=0)
        dd = np.arange(1, min(max_duration, t + 1) + 1)
        starts = t - dd + 1
        seg = cum[t + 1] - cum[starts]
        prev = np.full((len(dd), n_states), -np.inf)
        prev[:, 1:] = np.where(starts[:, None] > 0, alpha[np.maximum(starts - 1, 0), :-1],
                               -np.inf)
        prev[:, 0] = np.where(starts == 0, 0.0, -np.inf)
        post = np.exp(prev + logp[:, dd - 1].T + seg + beta[t][None] - ll)  # (nd, S)
        dur[:, dd - 1] += post.T
        end_prob[t] = post.sum(0)
    ended = np.cumsum(end_prob, 0)
    ended_before = np.concatenate([np.zeros((1, n_states)), ended[:-1]])
    reached = np.concatenate([np.ones((t_len, 1)), ended_before[:, :-1]], axis=1)
    return ll, reached - ended_before, dur


def exp_floor(n_states, max_duration, n_frames, dtype):
    """Seconds for the recursion's irreducible arithmetic: 2 x states steps of a
    ``(max_duration, frames)`` exp-and-sum, in one jitted loop (no windows, no bookkeeping)."""
    x = jnp.asarray(np.random.default_rng(1).normal(size=(max_duration, n_frames)), dtype)

    def body(_, c):
        return c + 1e-9 * jnp.sum(jnp.exp(c - 3), axis=0)

    fn = jax.jit(lambda x: jax.lax.fori_loop(0, 2 * n_states, body, x))
    jax.block_until_ready(fn(x))
    return timeit(lambda: fn(x), 20)[1]


# ------------------------------------------------------------------------------ data
def make_problem(rng, t_len, n_states, n_feat, max_duration, dtype):
    dm = np.full(n_states, t_len / n_states) + rng.uniform(-3, 3, n_states)
    dv = rng.uniform(4, 25, n_states)
    mean = np.cumsum(rng.normal(scale=0.012, size=(n_states, n_feat)), 0)
    var = rng.uniform(0.05, 0.3, n_feat) * np.exp(rng.normal(scale=0.1, size=(n_states, n_feat)))
    durs = np.clip(np.round(rng.normal(dm, np.sqrt(dv))), 1, max_duration).astype(int)
    states = np.repeat(np.arange(n_states), durs)
    states = np.concatenate([states, np.full(max(0, t_len - len(states)), n_states - 1)])[:t_len]
    obs = rng.normal(mean[states], np.sqrt(var[states]))
    chain = jaxgait.LeftRightHSMM(*(jnp.asarray(x, dtype) for x in (dm, dv, mean, var)))
    return chain, jnp.asarray(obs, dtype), (dm, dv, mean, var, obs)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    args = parser.parse_args()
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = np.dtype(args.dtype)
    reps = 3 if args.quick else 10
    rng = np.random.default_rng(0)
    print(f"jax {jax.__version__}, backend {jax.default_backend()}, {os.cpu_count()} CPU cores, "
          f"dtype {args.dtype}, load average {os.getloadavg()[0]:.2f}")

    # (a) one walk-sized sequence
    T, S, F, DMAX = 1000, 30, 162, 40
    chain, obs, raw = make_problem(rng, T, S, F, DMAX, dtype)
    post_fn = lambda: jaxgait.hsmm_posterior(chain, obs, max_duration=DMAX)
    print(f"\n(a) hsmm_posterior T={T} S={S} max_duration={DMAX} D={F}")
    print(f"compile + first call: {first_call(post_fn):.2f} s")
    ref_out = numpy_posterior(*raw[:4], raw[4], DMAX)
    ours, ref = timeit_pair(post_fn, lambda: numpy_posterior(*raw[:4], raw[4], DMAX),
                            max(3, reps // 2))
    got = post_fn()
    err = float(np.abs(np.asarray(got.state_occupancy, np.float64) - ref_out[1]).max())
    print(f"  agreement with the reference: |dloglik|/|loglik| "
          f"{abs(float(got.log_likelihood) - ref_out[0]) / abs(ref_out[0]):.1e}, "
          f"max |d state_occupancy| {err:.1e}")
    report("hsmm_posterior", ours, ref, "numpy reference")
    floor = exp_floor(S, DMAX, T, dtype)
    print(f"  floor: {2 * S * DMAX * T / 1e6:.1f}M exponentials (one per state, duration, frame, "
          f"each way) at this machine's exp throughput in one XLA loop: {floor * 1e3:.2f} ms "
          f"(single-threaded, as XLA:CPU runs the recursion); jaxgait / floor "
          f"{ours[0] / floor:.1f}")

    # (c) gradient vs forward
    ll_fn = eqx.filter_jit(lambda c: jaxgait.hsmm_log_likelihood(c, obs, max_duration=DMAX))
    grad_fn = eqx.filter_jit(eqx.filter_value_and_grad(
        lambda c: jaxgait.hsmm_log_likelihood(c, obs, max_duration=DMAX)))
    print(f"compile + first call: log_likelihood {first_call(lambda: ll_fn(chain)):.2f} s, "
          f"value_and_grad {first_call(lambda: grad_fn(chain)):.2f} s")
    fwd, grd = timeit_pair(lambda: ll_fn(chain), lambda: grad_fn(chain), reps)
    print(f"hsmm_log_likelihood forward: jaxgait {fwd[0] * 1e3:.2f} ms, ratio posterior/forward "
          f"{ours[0] / fwd[0]:.2f}")
    print(f"grad vs forward: value_and_grad {grd[0] * 1e3:.2f} ms (min {grd[1] * 1e3:.2f}), "
          f"forward {fwd[0] * 1e3:.2f} ms (min {fwd[1] * 1e3:.2f}), ratio {grd[0] / fwd[0]:.2f}")
    path_fn = lambda: jaxgait.hsmm_viterbi(chain, obs, max_duration=DMAX)
    first_call(path_fn)
    vit = timeit(path_fn, reps)
    print(f"hsmm_viterbi: jaxgait {vit[0] * 1e3:.2f} ms")

    # (b) ragged batch of 123 sequences of up to 400 frames
    B, TB, SB = 123, 400, 12
    chains, obs_b, masks, smasks, raws = [], [], [], [], []
    for _ in range(B):
        t_len = int(rng.integers(300, TB + 1))
        n_states = int(rng.integers(10, SB + 1))
        c, o, r = make_problem(rng, t_len, n_states, F, DMAX, dtype)
        pad_s = SB - n_states
        chains.append(jaxgait.LeftRightHSMM(
            jnp.pad(c.duration_mean, (0, pad_s), constant_values=1),
            jnp.pad(c.duration_variance, (0, pad_s), constant_values=1),
            jnp.pad(c.mean, ((0, pad_s), (0, 0))),
            jnp.pad(c.variance, ((0, pad_s), (0, 0)), constant_values=1)))
        obs_b.append(jnp.pad(o, ((0, TB - t_len), (0, 0))))
        masks.append(jnp.arange(TB) < t_len)
        smasks.append(jnp.arange(SB) < n_states)
        raws.append(r)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *chains)
    obs_b, masks, smasks = jnp.stack(obs_b), jnp.stack(masks), jnp.stack(smasks)
    batch_fn = eqx.filter_jit(eqx.filter_vmap(
        lambda c, o, m, sm: jaxgait.hsmm_posterior(c, o, max_duration=DMAX, mask=m,
                                                   state_mask=sm)))
    print(f"\n(b) batch of {B} sequences, T<= {TB}, states <= {SB}, D={F} (padded + masks)")
    print(f"compile + first call: {first_call(lambda: batch_fn(stacked, obs_b, masks, smasks)):.2f}"
          " s")
    ours_b = timeit(lambda: batch_fn(stacked, obs_b, masks, smasks), max(2, reps // 3))
    n_ref = 12
    ref_b = timeit(lambda: [numpy_posterior(*r[:4], r[4], DMAX) for r in raws[:n_ref]], 2)
    ref_b = (ref_b[0] * B / n_ref, ref_b[1] * B / n_ref)
    report(f"batch of {B}", ours_b, ref_b, f"numpy reference (timed on {n_ref}, x{B}/{n_ref})")


if __name__ == "__main__":
    main()
