"""Batch synthesis vs a loop of single calls: walks per second (and the ratio).

A bank of ``--models`` model pairs (slow, fast) x ``--interps`` interp values is synthesized
(1) by one jit-compiled call (:func:`jaxgait.synthesize_batch`'s core) and (2) by a Python loop
of single jit-compiled :func:`jaxgait.synthesize_arrays` calls with the same static frame count
and every output (the reference; the loop of rotations only, the reference of earlier runs, is
shown too). Compile time is reported separately; timings are min / median over ``--repeats``
runs after compilation, batch and loop timed alternately, with ``jax.block_until_ready``; the
memory is XLA's compiled memory analysis of the batch. Forward+backward: the
gradient of the mean relaxed walking speed with respect to the interp values, batched vs looped.

    python benchmarks/bench_synthesis.py                 # 56, 224 and 896 walks (8/32/128 x 7)
    python benchmarks/bench_synthesis.py --models 123    # the paper's bank
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxgait
from jaxgait.internal import batch_core as _batch_core
from jaxgait.internal import batch_frames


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


def _alternate(fns, repeats):
    """Min and median wall time (s) of each of ``fns``, timed alternately (a shared machine's
    load then falls on all of them alike)."""
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn())
            times[k].append(time.perf_counter() - t)
    return {k: (min(v), statistics.median(v)) for k, v in times.items()}


def _memory(compiled) -> str:
    compiled = getattr(compiled, "compiled", compiled)  # eqx.filter_jit's wraps jax's
    m = compiled.memory_analysis()
    if m is None:
        return "n/a"
    mib = lambda b: b / 2**20  # noqa: E731
    return (f"{mib(m.temp_size_in_bytes):.0f} MiB temp + {mib(m.argument_size_in_bytes):.1f} "
            f"args + {mib(m.output_size_in_bytes):.1f} out")


def run(n_models: int, n_interps: int, n_steps: int, repeats: int) -> None:
    bank_a, bank_b = _models(n_models)
    interps = jnp.linspace(-1.0, 2.0, n_interps, dtype=jnp.float32)
    labels = jnp.asarray(jaxgait.walk_labels(n_steps))
    n_frames = batch_frames(bank_a, bank_b, interps, labels)
    n_walks = n_models * n_interps
    pairs = [(bank_a[i], bank_b[i]) for i in range(n_models)]

    def batch():
        return _batch_core(bank_a, bank_b, interps, labels, n_frames, False, 0.25)

    # the reference: one compiled single walk, every output (as the batch returns)
    @eqx.filter_jit
    def single(a, b, t):
        m = jaxgait.interpolate(a, b, t)
        return jaxgait.synthesize_arrays(m, labels, jaxgait.state_durations(m, labels),
                                         n_frames=n_frames)

    # the reference of earlier runs (issue 13's table) is the loop of rotations only: XLA then
    # drops the feet's FK, the root and the speed from the single walk (the batch computes them)
    def loop():
        return [single(a, b, t) for a, b in pairs for t in interps]

    def loop_rotations():
        return [_single_rotations(a, b, t, labels, n_frames) for a, b in pairs for t in interps]

    t0 = time.perf_counter()
    jax.block_until_ready(batch())
    compile_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(single(*pairs[0], interps[0]))
    compile_single = time.perf_counter() - t0
    jax.block_until_ready(loop_rotations())
    # compile once: a bank of other models of the same shapes reuses the compiled batch
    n_before = _batch_core._cached._cache_size()
    jax.block_until_ready(_batch_core(bank_b, bank_a, interps, labels, n_frames, False, 0.25))
    recompiled = _batch_core._cached._cache_size() != n_before
    fwd = _alternate({"batch": batch, "loop": loop, "loop_rot": loop_rotations}, repeats)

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
    bwd = _alternate({"batch": lambda: grad_batch(interps), "loop": grad_loop}, repeats)
    # the compiled functions' own memory analysis (lower + compile hit the compilation cache)
    mem_fwd = _memory(_batch_core.lower(bank_a, bank_b, interps, labels, n_frames, False,
                                        0.25).compile())
    mem_bwd = _memory(grad_batch.lower(interps).compile())

    print(f"walks: {n_models} models x {n_interps} interps = {n_walks}, {n_steps} steps, "
          f"{n_frames} frames, {bank_a.n_joints} joints, float32; load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"  compile: batch {compile_batch:.1f} s, single {compile_single:.1f} s; a new bank of "
          f"the same shapes recompiles: {recompiled}")
    (b, bm), (lo, lm), (r, rm) = fwd["batch"], fwd["loop"], fwd["loop_rot"]
    print(f"  forward  batch {b * 1e3:7.1f} ms (median {bm * 1e3:7.1f}) = "
          f"{n_walks / b:7.0f} walks/s; memory {mem_fwd}")
    print(f"  forward  loop  {lo * 1e3:7.1f} ms (median {lm * 1e3:7.1f}); ratio batch/loop "
          f"throughput {lo / b:.2f}x (medians {lm / bm:.2f}x)")
    print(f"  forward  loop of rotations only {r * 1e3:7.1f} ms; ratio {r / b:.2f}x "
          f"(medians {rm / bm:.2f}x)")
    (gb, gbm), (gl, glm) = bwd["batch"], bwd["loop"]
    print(f"  fwd+bwd  batch {gb * 1e3:7.1f} ms (median {gbm * 1e3:7.1f}) = "
          f"{n_walks / gb:7.0f} walks/s; memory {mem_bwd}")
    print(f"  fwd+bwd  loop  {gl * 1e3:7.1f} ms (median {glm * 1e3:7.1f}); ratio batch/loop "
          f"throughput {gl / gb:.2f}x (medians {glm / gbm:.2f}x)")


@eqx.filter_jit
def _single_rotations(a, b, t, labels, n_frames):
    m = jaxgait.interpolate(a, b, t)
    return jaxgait.synthesize_arrays(m, labels, jaxgait.state_durations(m, labels),
                                     n_frames=n_frames).rotations


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=int, nargs="+", default=[8, 32, 128])
    p.add_argument("--interps", type=int, default=7)
    p.add_argument("--n-steps", type=int, default=6)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores, "
          f"jax {jax.__version__}, devices {jax.devices()}")
    for n in args.models:
        run(n, args.interps, args.n_steps, args.repeats)


if __name__ == "__main__":
    main()
