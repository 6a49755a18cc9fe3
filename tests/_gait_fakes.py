"""Shared helpers of the training / adaptation tests: a sampler of takes from a known model
and sufficient statistics from a known (hard) alignment, in numpy float64."""

from __future__ import annotations

import numpy as np

import jaxgait
from jaxgait.internal import GaitStatistics, TrainingTake, take_features_np

M, N = 6, 5


def skeleton(joints: int, rng) -> jaxgait.Skeleton:
    names = tuple(f"j{i}" for i in range(joints))
    return jaxgait.Skeleton(names, (-1,) + tuple(range(joints - 1)), rng.normal(size=(joints, 3)))


def label_sequence(rng, n_mid=(3, 6)):
    first = int(rng.integers(0, 2))
    labs, side = [first], 1 - first
    for _ in range(int(rng.integers(*n_mid))):
        labs.append(2 + side)
        side = 1 - side
    labs.append(4 + side)
    return labs


def sample_take(rng, static_mean, duration_mean, *, noise=0.1, duration_sd=0.7,
                dur_scale=1.0, transform=None):
    """Static exp maps drawn per state (iid frames); returns (TrainingTake, state ids (T,),
    per-state (model id, duration) list). ``transform=(P (J,3,3), q (J,3))`` maps x -> P x + q."""
    labs = label_sequence(rng)
    frames, bounds, sid, durs = [], [0], [], []
    for lab in labs:
        n_step = 0
        for n in range(N):
            d = max(1, int(round(dur_scale * rng.normal(duration_mean[lab, n], duration_sd))))
            frames.append(static_mean[lab, n] + noise * rng.normal(size=(d, static_mean.shape[-1])))
            sid += [lab * N + n] * d
            durs.append((lab * N + n, d))
            n_step += d
        bounds.append(bounds[-1] + n_step)
    x = np.concatenate(frames)
    if transform is not None:
        p, q = transform
        j = p.shape[0]
        x = (np.einsum("jab,tjb->tja", p, x.reshape(-1, j, 3)) + q).reshape(x.shape)
    take = TrainingTake(x, np.array(labs, np.int32), np.array(bounds), None)
    return take, np.array(sid), durs


def hard_statistics(samples, *, block_size=3, max_duration=40) -> GaitStatistics:
    """GaitStatistics from the true alignment of ``sample_take`` outputs (numpy oracle)."""
    feats = [take_features_np(t.static) for t, _, _ in samples]
    f = feats[0].shape[1]
    nb = f // block_size
    occ = np.zeros(M * N)
    first = np.zeros((M * N, f))
    second = np.zeros((M * N, f))
    blocks = np.zeros((M * N, nb, block_size + 1, block_size + 1))
    dur = np.zeros((M * N, max_duration))
    for o, (_, sid, durs) in zip(feats, samples):
        xi = np.concatenate([o.reshape(len(o), nb, block_size), np.ones((len(o), nb, 1))], -1)
        np.add.at(occ, sid, 1.0)
        np.add.at(first, sid, o)
        np.add.at(second, sid, o * o)
        np.add.at(blocks, sid, np.einsum("tbi,tbj->tbij", xi, xi))
        for s, d in durs:
            dur[s, d - 1] += 1
    n = sum(len(o) for o in feats)
    return GaitStatistics(
        occupancy=occ.reshape(M, N), first=first.reshape(M, N, f),
        second=second.reshape(M, N, f), blocks=blocks.reshape(M, N, nb, block_size + 1,
                                                             block_size + 1),
        duration=dur.reshape(M, N, max_duration), log_likelihood=np.float64(0.0),
        n_frames=np.float64(n), n_failed=np.float64(0.0),
    )


def model_from_statistics(stats: GaitStatistics, skel, dtype=np.float64) -> jaxgait.GaitModel:
    """ML model (means/variances/duration moments) of hard statistics."""
    occ = np.asarray(stats.occupancy)[..., None]
    mean = np.asarray(stats.first) / occ
    var = np.asarray(stats.second) / occ - mean**2 + 1e-4
    d = np.arange(1, stats.duration.shape[-1] + 1)
    h = np.asarray(stats.duration)
    n0 = h.sum(-1)
    dm = h @ d / n0
    dv = np.maximum(h @ (d * d) / n0 - dm**2, 0.5)
    return jaxgait.GaitModel(dm.astype(dtype), dv.astype(dtype), mean.astype(dtype),
                             var.astype(dtype), skel, fps=30.0)


def discrete_gaussian(m, v, max_duration):
    """p(d) for d = 1 .. max_duration, the Gaussian density at the integers, normalised."""
    d = np.arange(1, max_duration + 1)
    w = np.exp(-0.5 * (d - m) ** 2 / v)
    return w / w.sum()


def sample_alternating_take(rng, mean, sd, dm, dv, max_duration, *, steps=4,
                            feature_map=None, duration_map=(1.0, 0.0)) -> TrainingTake:
    """A take of ``steps`` alternating step models (a b a b ... or b a b a ...), 5 states each,
    from a known HSMM: durations from the discretised Gaussians on 1 .. max_duration, frames
    iid N(mean_s, sd_s^2) (``sd`` broadcast to ``mean``'s shape). ``duration_map=(alpha,
    delta)`` samples durations of mean ``alpha dm + delta`` and variance ``alpha^2 dv``;
    ``feature_map=(A, b)`` stores ``A^-1 (x - b)`` of each frame x."""
    sd = np.broadcast_to(sd, np.shape(mean))
    alpha, delta = duration_map
    frames, bounds = [], [0]
    first = int(rng.integers(2))
    labels = [(first + i) % 2 for i in range(steps)]
    for lab in labels:
        n = 0
        for s in range(5):
            p = discrete_gaussian(alpha * dm[lab, s] + delta, alpha**2 * dv[lab, s],
                                  max_duration)
            d = 1 + int(rng.choice(max_duration, p=p))
            x = mean[lab, s] + sd[lab, s] * rng.normal(size=(d, np.shape(mean)[-1]))
            if feature_map is not None:
                a, b = feature_map
                x = np.linalg.solve(a, (x - b).T).T
            frames.append(x)
            n += d
        bounds.append(bounds[-1] + n)
    return TrainingTake(np.concatenate(frames), np.array(labels, np.int32), np.array(bounds))
