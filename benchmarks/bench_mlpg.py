"""Benchmark: MLPG (jaxgait twisted banded Cholesky) vs scipy per-dimension banded solve, dense.

Times, after compilation, median (and min) of repeats at T=1000, D=54 (the paper's 54 static
values, 162 features): ``jaxgait.mlpg`` against (1) ``scipy.linalg.solveh_banded`` called per
static dimension on a band built in numpy, (2) a dense ``numpy.linalg.solve`` of the same normal
equations (timed on a few dimensions and scaled to D), and (3) the gradient (value_and_grad of a
scalar loss, w.r.t. means and variances) against the forward. Compile times separately.
Beside the measured time it prints the physical floor: the arithmetic (hand count of the
O(frames * static_feat) algorithm, and XLA's cost analysis of the compiled program) over this
machine's measured float32 matmul rate, and the compulsory memory traffic (read means and
variances, write the trajectory) over its measured copy bandwidth. The load average is printed
at the start and the end (the machine is shared).
Run: ``python benchmarks/bench_mlpg.py [--quick] [--dtype float64]``.
"""

from __future__ import annotations

import argparse
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from _timing import first_call, report, timeit, timeit_pair  # noqa: E402 (sibling module)

import jaxgait


def numpy_band(mean, variance, windows):
    """Upper band (scipy 'ab' layout) and right-hand side of W'PW c = W'P mu, all dims at once."""
    t_len, f = mean.shape
    n_win = len(windows)
    d = f // n_win
    lb = 2 * max(len(w) // 2 for w in windows)
    ab = np.zeros((lb + 1, t_len, d))  # ab[lb + i - j, j] = A[i, j]  (i <= j)
    rhs = np.zeros((t_len, d))
    for w_i, w in enumerate(windows):
        h = len(w) // 2
        taps = [(j - h, c) for j, c in enumerate(w) if c != 0.0]
        lo, hi = min(o for o, _ in taps), max(o for o, _ in taps)
        r0, r1 = max(0, -lo), min(t_len, t_len - hi)  # rows whose taps stay inside
        if r1 <= r0:
            continue
        p = 1 / variance[r0:r1, w_i * d:(w_i + 1) * d]
        pm = p * mean[r0:r1, w_i * d:(w_i + 1) * d]
        for a, (oa, ca) in enumerate(taps):
            rhs[r0 + oa:r1 + oa] += ca * pm
            for ob, cb in taps[a:]:
                ab[lb - (ob - oa), r0 + ob:r1 + ob] += ca * cb * p
    return ab, rhs


def scipy_mlpg(mean, variance, windows):
    ab, rhs = numpy_band(mean, variance, windows)
    return np.stack([scipy.linalg.solveh_banded(ab[:, :, k], rhs[:, k])
                     for k in range(rhs.shape[1])], axis=1)


def dense_mlpg(mean, variance, windows, dims):
    ab, rhs = numpy_band(mean, variance, windows)
    t_len = rhs.shape[0]
    lb = ab.shape[0] - 1
    out = []
    for k in dims:
        A = np.zeros((t_len, t_len))
        for m in range(lb + 1):
            idx = np.arange(m, t_len)
            A[idx - m, idx] = ab[lb - m, idx, k]
            A[idx, idx - m] = ab[lb - m, idx, k]
        out.append(np.linalg.solve(A, rhs[:, k]))
    return np.stack(out, axis=1)


def machine_rates(dtype):
    """(matmul flop/s, copy bytes/s) of this machine, best of a few numpy runs."""
    a = np.ones((1024, 1024), dtype)
    t_mm = min(_seconds(lambda: a @ a) for _ in range(5))
    src = np.ones(64 * 2**20 // 8)
    dst = np.empty_like(src)
    t_cp = min(_seconds(lambda: np.copyto(dst, src)) for _ in range(5))
    return 2 * 1024**3 / t_mm, 2 * src.nbytes / t_cp


def _seconds(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def floor_report(compiled, t_len, d, itemsize, measured_s, dtype):
    """Print the arithmetic and memory floors of one mlpg call next to the measured time."""
    flop_rate, byte_rate = machine_rates(dtype)
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    # per frame and static dimension, HTS windows: 3 precisions (divides), 10 band and 6 rhs
    # multiply-adds, banded Cholesky row (2 multipliers, 2 squares, rsqrt) ~10, forward and back
    # substitution 2 x 5: ~60 flops
    hand = 60 * t_len * d
    traffic = (2 * 3 * d + d) * t_len * itemsize  # read means + variances, write trajectory
    print(f"  floor: arithmetic {hand / 1e6:.1f} Mflop (hand count; XLA cost analysis "
          f"{cost.get('flops', float('nan')) / 1e6:.1f} Mflop, "
          f"{cost.get('bytes accessed', float('nan')) / 1e6:.1f} MB accessed) at "
          f"{flop_rate / 1e9:.0f} Gflop/s (numpy matmul here) = {hand / flop_rate * 1e6:.0f} us; "
          f"memory {traffic / 1e6:.2f} MB at {byte_rate / 1e9:.1f} GB/s (numpy copy here) = "
          f"{traffic / byte_rate * 1e6:.0f} us; measured {measured_s * 1e6:.0f} us "
          f"= {measured_s / max(hand / flop_rate, traffic / byte_rate):.0f}x the floor")
    # the twisted solve (half-band 2, from 8 frames): a top and a reversed bottom part of
    # n1 = (frames - 1) // 2 frames side by side in the lanes, two scans of n1 dependent steps
    # (factor + forward, back substitution): about `frames` steps instead of 2 * frames
    steps = 2 * ((t_len - 1) // 2) if t_len >= 8 else 2 * t_len
    print(f"  sequential steps: {steps} (two lax.scan over half the frames each, both halves in "
          f"the lanes); measured {measured_s / steps * 1e6:.2f} us per step")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    args = parser.parse_args()
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    reps = 20 if args.quick else 100
    rng = np.random.default_rng(0)
    T, D = 1000, 54
    windows = jaxgait.HTS_WINDOWS
    mean = rng.normal(size=(T, 3 * D))
    variance = np.exp(rng.uniform(-2, 1, size=(T, 3 * D)))
    m_j, v_j = jnp.asarray(mean, args.dtype), jnp.asarray(variance, args.dtype)
    print(f"jax {jax.__version__}, backend {jax.default_backend()}, {os.cpu_count()} CPU cores, "
          f"dtype {args.dtype}, load average {os.getloadavg()[0]:.2f}")
    print(f"\nmlpg T={T} D={D} (HTS windows)")
    fwd = lambda: jaxgait.mlpg(m_j, v_j)
    print(f"compile + first call: {first_call(fwd):.2f} s")
    ref_scipy = scipy_mlpg(mean, variance, windows)
    err = np.abs(np.asarray(fwd(), np.float64) - ref_scipy).max() / np.abs(ref_scipy).max()
    print(f"  agreement with scipy: max relative error {err:.1e}")
    scipy_fn = lambda: scipy_mlpg(mean, variance, windows)  # noqa: E731
    # alternating blocks of calls (each timed warm, as in a loop of its own calls), and, for
    # comparison with earlier runs, single calls alternately (each right after the other's)
    block = 6  # calls per block, the first of each untimed
    ours, sc = timeit_pair(fwd, scipy_fn, max(5, reps // 10), block=block)
    report("mlpg vs scipy solveh_banded per dim (band built in numpy)", ours, sc, "scipy", 3)
    print(f"  ratio of mins {sc[1] / ours[1]:.1f} (alternating blocks of {block - 1} timed calls)")
    ours_1, sc_1 = timeit_pair(fwd, scipy_fn, max(5, reps // 4))
    print(f"  single calls alternately: jaxgait {ours_1[0] * 1e3:.3f} ms (min "
          f"{ours_1[1] * 1e3:.3f}), scipy {sc_1[0] * 1e3:.3f} ms (min {sc_1[1] * 1e3:.3f}), "
          f"ratio {sc_1[0] / ours_1[0]:.1f} (of mins {sc_1[1] / ours_1[1]:.1f})")
    compiled = jax.jit(lambda m, v: jaxgait.mlpg(m, v)).lower(m_j, v_j).compile()
    floor_report(compiled, T, D, m_j.dtype.itemsize, ours[1], args.dtype)
    ab, rhs = numpy_band(mean, variance, windows)
    so = timeit(lambda: [scipy.linalg.solveh_banded(ab[:, :, k], rhs[:, k]) for k in range(D)],
                max(5, reps // 4))
    report("mlpg vs scipy solveh_banded alone (band given)", ours, so, "scipy", 3)
    n_dense = 2
    dn = timeit(lambda: dense_mlpg(mean, variance, windows, range(n_dense)), 1)
    dn = (dn[0] * D / n_dense, dn[1] * D / n_dense)
    report("mlpg vs dense solve", ours, dn,
           f"numpy dense (timed on {n_dense} dims, x{D}/{n_dense})")

    weights = jnp.asarray(rng.normal(size=(T, D)), args.dtype)
    loss = lambda m, v: jnp.sum(weights * jaxgait.mlpg(m, v) ** 2)
    fwd_loss = eqx.filter_jit(loss)
    vg = eqx.filter_jit(jax.value_and_grad(loss, argnums=(0, 1)))
    print(f"compile + first call: loss {first_call(lambda: fwd_loss(m_j, v_j)):.2f} s, "
          f"value_and_grad {first_call(lambda: vg(m_j, v_j)):.2f} s")
    f_t, g_t = timeit_pair(lambda: fwd_loss(m_j, v_j), lambda: vg(m_j, v_j), reps)
    print(f"grad vs forward: value_and_grad {g_t[0] * 1e3:.3f} ms (min {g_t[1] * 1e3:.3f}), "
          f"forward {f_t[0] * 1e3:.3f} ms (min {f_t[1] * 1e3:.3f}), ratio {g_t[0] / f_t[0]:.2f} "
          f"(of mins {g_t[1] / f_t[1]:.2f})")

    B = 123
    mb = jnp.asarray(rng.normal(size=(B, 400, 3 * D)), args.dtype)
    vb = jnp.asarray(np.exp(rng.uniform(-2, 1, size=(B, 400, 3 * D))), args.dtype)
    batched = eqx.filter_jit(eqx.filter_vmap(jaxgait.mlpg))
    compile_s = first_call(lambda: batched(mb, vb))
    print(f"\nbatch of {B} x T=400, compile + first call: {compile_s:.2f} s")
    ob = timeit(lambda: batched(mb, vb), max(3, reps // 10))
    mb_np, vb_np = np.asarray(mb, np.float64), np.asarray(vb, np.float64)
    sb = timeit(lambda: [scipy_mlpg(mb_np[i], vb_np[i], windows) for i in range(B)], 2)
    report(f"batch of {B}", ob, sb, "scipy", 3)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
