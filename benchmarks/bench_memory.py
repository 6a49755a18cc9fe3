"""Peak memory of large batch jobs vs their chunk size (batch synthesis, adapt_all).

Each configuration runs in a fresh subprocess (peak RSS only grows within a process) and
reports ``ru_maxrss`` minus the RSS measured just before the job (after imports and model
set-up: the job's own working memory, compilation included), and the bytes of live JAX
buffers left after the job. Seconds include the compilation. Ratios are against the
all-at-once run of the same job, measured in the same invocation.

- synthesis: ``--walks`` walks (a bank of model pairs x 1 interp value), by
  :func:`jaxgait.synthesize_batch` over chunks of ``chunk`` models; every chunk's rotations are
  streamed to an HDF5 file (float32) and dropped, so only one chunk is ever in memory.
- adaptation: ``--subjects`` groups of 3 takes adapted by :func:`jaxgait.adapt_all`
  with ``group_chunk`` groups vmapped at a time.

    python benchmarks/bench_memory.py                         # 1000 walks, 200 subjects
    python benchmarks/bench_memory.py --walks 200 --subjects 40
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux


def _live_jax_mb() -> float:
    import jax

    return sum(x.nbytes for x in jax.live_arrays()) / 2**20


# ---------------------------------------------------------------------------------- workers
def _synthesis_worker(walks: int, chunk: int) -> dict:
    import equinox as eqx
    import h5py
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxgait

    sys.path.insert(0, str(ROOT / "tests"))
    from _synthesis_fixtures import fit_uniform_model, procedural_skeleton, procedural_take

    skel = procedural_skeleton()
    pair = [fit_uniform_model([procedural_take(s, n_steps=8, first_foot=f)
                               for f in ("left", "right")], skel, 30.0, dtype=np.float32)
            for s in ("slow", "fast")]
    scales = 1.0 + 0.02 * np.random.default_rng(0).standard_normal(walks)

    def bank(model, lo, hi):  # models lo..hi-1: means perturbed per walk, built per chunk
        s = jnp.asarray(scales[lo:hi], jnp.float32)[:, None, None, None]
        stacked = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (hi - lo,) + x.shape),
                                         model)
        return eqx.tree_at(lambda m: m.mean, stacked, stacked.mean * s)

    interps = jnp.array([0.5], jnp.float32)
    n_frames = 256  # static length for every chunk: one compilation (two with a last short one)
    before = _rss_mb()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d, h5py.File(Path(d) / "walks.h5", "w") as f:
        rot = None
        for lo in range(0, walks, chunk):
            hi = min(lo + chunk, walks)
            out = jaxgait.synthesize_batch(bank(pair[0], lo, hi), bank(pair[1], lo, hi),
                                           interps, n_steps=6, n_frames=n_frames)
            r = np.asarray(out.rotations, np.float32)[:, 0]  # (chunk, frames, joints, 3)
            if rot is None:
                rot = f.create_dataset("rotations", (walks,) + r.shape[1:], np.float32)
            rot[lo:hi] = r
            assert np.isfinite(r).all()
            del out, r
        seconds = time.perf_counter() - t0
    return dict(before_mb=before, peak_mb=_peak_mb(), live_jax_mb=_live_jax_mb(),
                seconds=seconds)


def _adaptation_worker(subjects: int, chunk: int) -> dict:
    import jax
    import numpy as np

    sys.path.insert(0, str(ROOT / "tests"))
    from _gait_fakes import M, N, sample_take, skeleton

    from jaxgait import adapt_all, fit_average_model

    rng = np.random.default_rng(0)
    joints = 4
    mean = 0.5 * rng.normal(size=(M, N, 3 * joints))
    dur = rng.uniform(3, 6, size=(M, N))
    skel = skeleton(joints, rng)
    average, _ = fit_average_model([sample_take(rng, mean, dur)[0] for _ in range(10)], skel,
                                   fps=30.0, max_iterations=2)
    groups = {(f"s{g:03d}",): [sample_take(rng, mean, dur * rng.uniform(0.8, 1.2))[0]
                               for _ in range(3)] for g in range(subjects)}
    frames = max(t.n_frames for g in groups.values() for t in g)
    steps = max(len(t.labels) for g in groups.values() for t in g)
    pad = (frames, steps, 3)
    before = _rss_mb()
    t0 = time.perf_counter()
    bank, keys = adapt_all(average, None, groups=groups, group_chunk=chunk, pad=pad,
                           max_duration=24)
    jax.block_until_ready(bank)
    assert np.isfinite(np.asarray(bank.mean)).all() and len(keys) == subjects
    seconds = time.perf_counter() - t0
    del bank
    return dict(before_mb=before, peak_mb=_peak_mb(), live_jax_mb=_live_jax_mb(),
                seconds=seconds)


def _estimate_worker(bound: int, objective_index: int) -> dict:
    """Peak memory of estimate_interp on an 8-step walk, interp searched in [-bound, bound+1]
    (issue 12: under 2 GB whatever the bounds)."""
    import tempfile

    import jax

    import jaxgait

    objective = ("hsmm", "trajectory")[objective_index]
    with tempfile.TemporaryDirectory() as tmp:
        db = jaxgait.synthetic_database(f"{tmp}/db.h5", n_subjects=2, takes_per_style=1,
                                        key=jax.random.key(0), progress=False)
        _, bank, keys = jaxgait.train_gait_models(db, em_iterations=2, sat_iterations=0,
                                                  progress=False)
    slow = jaxgait.select_model(bank, keys, "s01", "slow")
    fast = jaxgait.select_model(bank, keys, "s01", "fast")
    walk = jaxgait.synthesize(jaxgait.interpolate(slow, fast, -1.0), n_steps=8)
    before = _rss_mb()
    t0 = time.perf_counter()
    t = jaxgait.estimate_interp(slow, fast, walk, bounds=(-float(bound), float(bound) + 1.0),
                                objective=objective)
    seconds = time.perf_counter() - t0
    return dict(before_mb=before, peak_mb=_peak_mb(), live_jax_mb=_live_jax_mb(),
                seconds=seconds, interp=t)


# ------------------------------------------------------------------------------------- main
def _run(job: str, size: int, chunk: int) -> dict:
    cmd = [sys.executable, __file__, "--worker", job, str(size), str(chunk)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--walks", type=int, default=1000)
    p.add_argument("--subjects", type=int, default=200)
    p.add_argument("--estimate-only", action="store_true", help="only the estimate_interp rows")
    p.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        job, size, chunk = a.worker[0], int(a.worker[1]), int(a.worker[2])
        worker = {"synthesis": _synthesis_worker, "adaptation": _adaptation_worker,
                  "estimate": _estimate_worker}[job]
        print(json.dumps(worker(size, chunk)))
        return
    import jax

    print(f"{platform.processor() or platform.machine()}, {jax.devices()[0].device_kind}, "
          f"jax {jax.__version__}")
    print("\nestimate_interp of an 8-step walk at interp -1, bounds (-b, b + 1)")
    print(f"{'objective':>10} {'b':>4} {'job peak MB':>12} {'seconds':>8} {'interp':>7}")
    for objective_index, name in enumerate(("hsmm", "trajectory")):
        for bound in (2, 5, 20):
            r = _run("estimate", bound, objective_index)
            print(f"{name:>10} {bound:>4} {max(r['peak_mb'] - r['before_mb'], 0.0):>12.1f} "
                  f"{r['seconds']:>8.1f} {r['interp']:>7.3f}", flush=True)
    if a.estimate_only:
        return
    for job, size, chunks in (("synthesis", a.walks, (a.walks, 250, 50, 10)),
                              ("adaptation", a.subjects, (a.subjects, 50, 8))):
        print(f"\n{job}: {size} {'walks' if job == 'synthesis' else 'subjects'}")
        print(f"{'chunk':>6} {'job peak MB':>12} {'ratio':>6} {'live JAX MB':>12} "
              f"{'seconds':>8}")
        ref = None
        for chunk in dict.fromkeys(min(c, size) for c in chunks):
            r = _run(job, size, chunk)
            extra = max(r["peak_mb"] - r["before_mb"], 0.0)
            ref = extra if ref is None else ref
            print(f"{chunk:>6} {extra:>12.1f} {extra / max(ref, 1e-9):>6.2f} "
                  f"{r['live_jax_mb']:>12.1f} {r['seconds']:>8.1f}", flush=True)


if __name__ == "__main__":
    main()
