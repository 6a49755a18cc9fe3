"""Batch synthesis vs a loop of single calls: walks per second (and the ratio).

A bank of ``--models`` model pairs (slow, fast) x ``--interps`` interp values is synthesized
(1) by one jit-compiled, doubly vmapped call (:func:`jaxgait.synthesize_batch`) and (2) by a
Python loop of single jit-compiled :func:`jaxgait.synthesize_arrays` calls with the same static
frame count (the reference). Compile time is reported separately; timings are min / median over
``--repeats`` runs after compilation, with ``jax.block_until_ready``. Forward+backward: the
gradient of the mean relaxed walking speed with respect to the interp values, batched vs looped.

    python benchmarks/bench_synthesis.py --models 123 --interps 7     # the paper's bank
    python benchmarks/bench_synthesis.py                              # a quick run
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxgait
from jaxgait._batch import _batch_core, batch_frames


def _models(n_models: int):
    key = jax.random.key(0)
    pairs = []
    for s in range(min(n_models, 4)):
        pair = []
        for style in ("slow", "fast"):
            takes = [jaxgait.synthetic_take(s, style, take=k, key=key, n_steps=7) for k in (0, 1)]
            pair.append(_fit(takes))
        pairs.append(pair)
    # more models: perturb the fitted ones (cost depends on shapes, not values)
    bank_a, bank_b = [], []
    for i in range(n_models):
        a, b = pairs[i % len(pairs)]
        scale = 1.0 + 0.01 * (i // len(pairs))
        bank_a.append(eqx.tree_at(lambda m: m.mean, a, a.mean * scale))
        bank_b.append(eqx.tree_at(lambda m: m.mean, b, b.mean * scale))
    stack = lambda ms: jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *ms)  # noqa: E731
    return stack(bank_a), stack(bank_b)


def _fit(takes):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _synthesis_fixtures import fit_uniform_model

    motion = takes[0][0]
    return fit_uniform_model([(m.rotations, st.boundaries, st.labels) for m, st in takes],
                             motion.skeleton, motion.fps, dtype=np.float32)


def _time(fn, repeats):
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t)
    return min(out), statistics.median(out)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=int, default=16)
    p.add_argument("--interps", type=int, default=7)
    p.add_argument("--n-steps", type=int, default=6)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()

    bank_a, bank_b = _models(args.models)
    interps = jnp.linspace(-1.0, 2.0, args.interps, dtype=jnp.float32)
    labels = jnp.asarray(jaxgait.walk_labels(args.n_steps))
    n_frames = batch_frames(bank_a, bank_b, interps, labels)
    n_walks = args.models * args.interps

    def batch():
        return _batch_core(bank_a, bank_b, interps, labels, n_frames, False, 0.25).rotations

    @eqx.filter_jit
    def single(a, b, t):
        m = jaxgait.interpolate(a, b, t)
        return jaxgait.synthesize_arrays(m, labels, jaxgait.state_durations(m, labels),
                                         n_frames=n_frames).rotations

    pairs = [(bank_a[i], bank_b[i]) for i in range(args.models)]

    def loop():
        return [single(a, b, t) for a, b in pairs for t in interps]

    t0 = time.perf_counter()
    jax.block_until_ready(batch())
    compile_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(single(*pairs[0], interps[0]))
    compile_single = time.perf_counter() - t0
    b_min, b_med = _time(batch, args.repeats)
    l_min, l_med = _time(loop, args.repeats)

    # forward + backward: d mean(speed) / d interps through the relaxed path
    n_relaxed = n_frames + 32

    @eqx.filter_jit
    def grad_batch(t):
        def f(t):
            return jnp.mean(_batch_core(bank_a, bank_b, t, labels, n_relaxed, True, 0.25).speed)
        return jax.grad(f)(t)

    @eqx.filter_jit
    def grad_single(a, b, t):
        return jax.grad(lambda t: jaxgait.relaxed_speed(a, b, t, labels, n_frames=n_relaxed))(t)

    def grad_loop():
        return [grad_single(a, b, t) for a, b in pairs for t in interps]

    jax.block_until_ready(grad_batch(interps))
    jax.block_until_ready(grad_single(*pairs[0], interps[0]))
    gb_min, gb_med = _time(lambda: grad_batch(interps), args.repeats)
    gl_min, gl_med = _time(grad_loop, args.repeats)

    print(f"machine: {platform.machine()} {platform.processor() or ''}, jax {jax.__version__}, "
          f"devices {jax.devices()}")
    print(f"walks: {args.models} models x {args.interps} interps = {n_walks}, "
          f"{args.n_steps} steps, {n_frames} frames, {bank_a.n_joints} joints, float32")
    print(f"compile: batch {compile_batch:.1f} s, single {compile_single:.1f} s")
    print(f"forward  batch: {b_min:.3f} s (median {b_med:.3f}) = {n_walks / b_min:.1f} walks/s")
    print(f"forward  loop : {l_min:.3f} s (median {l_med:.3f}) = {n_walks / l_min:.1f} walks/s")
    print(f"forward  ratio batch/loop throughput: {l_min / b_min:.2f}x")
    print(f"fwd+bwd  batch: {gb_min:.3f} s (median {gb_med:.3f}) = {n_walks / gb_min:.1f} walks/s")
    print(f"fwd+bwd  loop : {gl_min:.3f} s (median {gl_med:.3f}) = {n_walks / gl_min:.1f} walks/s")
    print(f"fwd+bwd  ratio batch/loop throughput: {gl_min / gb_min:.2f}x")


if __name__ == "__main__":
    main()
