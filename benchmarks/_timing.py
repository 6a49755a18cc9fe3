"""Timing helpers shared by the benchmark scripts (compile once, block, median/min, ratios)."""

from __future__ import annotations

import time

import jax
import numpy as np


def timeit(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times))


def timeit_pair(fn_a, fn_b, repeats, block=1):
    """Time two functions alternately (so that load from other processes hits both alike).

    ``block > 1`` alternates blocks of ``block`` calls and drops each block's first call, so
    that each function is timed warm, as in a loop of its own calls: a call right after a
    different computation of several ms pays for XLA:CPU's worker threads waking up and for cold
    caches (measured 2026-12-23, mlpg T=1000 after scipy's solve: 1.4-1.9 ms, 0.6-1.0 ms in a
    block of its own calls; the same with single-threaded OpenBLAS).
    """
    ta, tb = [], []
    for _ in range(repeats):
        for fn, acc in ((fn_a, ta), (fn_b, tb)):
            for i in range(block):
                t0 = time.perf_counter()
                jax.block_until_ready(fn())
                if block == 1 or i > 0:
                    acc.append(time.perf_counter() - t0)
    return (float(np.median(ta)), float(np.min(ta))), (float(np.median(tb)), float(np.min(tb)))


def first_call(fn):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t0


def report(name, ours, ref, ref_label="reference", digits=2):
    """Print 'jaxgait X ms, reference Y ms, ratio Y/X' from (median, min) pairs in seconds."""
    print(f"{name}: jaxgait {ours[0] * 1e3:.{digits}f} ms (min {ours[1] * 1e3:.{digits}f}), "
          f"{ref_label} {ref[0] * 1e3:.{digits}f} ms (min {ref[1] * 1e3:.{digits}f}), "
          f"ratio {ref[0] / ours[0]:.1f}")


# ------------------------------------------------------------------ the numpy reference
