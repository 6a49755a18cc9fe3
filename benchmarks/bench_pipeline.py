"""The paper-sized training pipeline, timed stage by stage, on this machine's CPUs.

41 subjects x (slow, normal, fast) x 3 takes of the synthetic walker: average model from the
123 normal takes (embedded EM), one iteration of adaptive training over the 41 subjects, then
123 adapted models (CSMAPLR + durations + MAP). The stages are exactly what
``jaxgait.train_gait_models`` runs; they are called one by one here to time each.

    python benchmarks/bench_pipeline.py                 # paper size
    python benchmarks/bench_pipeline.py --subjects 4    # quick look
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import jax
import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--subjects", type=int, default=41)
    parser.add_argument("--takes", type=int, default=3)
    parser.add_argument("--em-iterations", type=int, default=10)
    parser.add_argument("--sat-iterations", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--database", type=Path, default=None, help="reuse this database file")
    args = parser.parse_args()

    import jaxgait
    from jaxgait import adapt_all_details, adaptive_training, fit_average_model, synthetic_database
    from jaxgait.internal import as_training_takes as _as_training_takes
    from jaxgait.internal import max_duration_for

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs")
    times = {}
    tmp = tempfile.TemporaryDirectory()
    path = args.database or Path(tmp.name) / "walks.h5"
    t0 = time.perf_counter()
    if not path.exists():
        synthetic_database(path, n_subjects=args.subjects, takes_per_style=args.takes,
                           key=jax.random.key(0), progress=True)
    times["synthetic database"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    takes, skeleton, fps = _as_training_takes(path)
    max_duration = max_duration_for(takes, 5)
    times["load takes"] = time.perf_counter() - t0
    frames = sum(t.n_frames for t in takes)
    print(f"{len(takes)} takes, {frames} frames, max_duration {max_duration}")
    config = jaxgait.AdaptationConfig(max_duration=max_duration, rounds=args.rounds)

    t0 = time.perf_counter()
    normal = [t for t in takes if t.key.style == "normal"]
    average, hist = fit_average_model(normal, skeleton, fps=fps, max_duration=max_duration,
                                      max_iterations=args.em_iterations, progress=True)
    times[f"average model EM ({len(hist) - 1} it, {len(normal)} takes)"] = (
        time.perf_counter() - t0)

    t0 = time.perf_counter()
    sat_groups = {}
    for t in normal:
        sat_groups.setdefault(t.key.subject, []).append(t)
    if args.sat_iterations:
        average = adaptive_training(average, sat_groups, iterations=args.sat_iterations,
                                    config=config)
        jax.block_until_ready(average)
    times[f"adaptive training ({args.sat_iterations} it, {len(sat_groups)} subjects)"] = (
        time.perf_counter() - t0)

    t0 = time.perf_counter()
    groups = {}
    for t in takes:
        groups.setdefault((t.key.subject, t.key.style), []).append(t)
    details = adapt_all_details(average, None, groups=groups, config=config)
    bank, keys, lls = details.bank, details.keys, details.loglik_per_round
    jax.block_until_ready(bank)
    times[f"adapt_all ({len(keys)} models)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    jaxgait.save_model(Path(tmp.name) / "bank.h5", bank, metadata={"keys": keys})
    times["save bank"] = time.perf_counter() - t0

    total = sum(v for k, v in times.items() if k != "synthetic database")
    print("\nstage                                             seconds")
    for k, v in times.items():
        print(f"{k:48s} {v:8.1f}")
    print(f"{'total (training, without the database)':48s} {total:8.1f}")
    lls = np.asarray(lls)
    print(f"adaptation per-frame loglik, mean over groups, per round: {lls.mean(0).round(1)}")


if __name__ == "__main__":
    main()
