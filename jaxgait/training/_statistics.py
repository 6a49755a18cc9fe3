"""Sufficient statistics of the HSMM over padded batches of takes, shared by the EM of the
average model, the adaptation transforms and adaptive training: the observation features of a take
(:func:`take_features`), the padded :class:`TakeBatch`, and :func:`gait_statistics` (occupancies,
first and second moments, the CMLLR blocks, duration histograms, log-likelihood), summed over
takes from the posteriors of :func:`jaxgait.hsmm_posterior`.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._buckets import round_up
from .._types import Array, Float, Int
from ..data._takes import TrainingTake
from ..errors import ConfigurationError, TrainingDataError
from ..hsmm._features import delta_features
from ..hsmm._forward_backward import hsmm_posterior
from ..model._model import HTS_WINDOWS, GaitModel
from ..motion._motion import Motion

__all__ = ["take_features", "TakeBatch", "make_batch", "GaitStatistics", "gait_statistics"]


# --------------------------------------------------------------------------------- features
def take_features(
    motion: Motion, *, windows: Sequence[Sequence[float]] = HTS_WINDOWS, dtype=None
) -> Float[Array, "frames feat"]:
    r"""Observation features of a take: joint exponential maps with their deltas.

    :math:`o_t = [x_t \,|\, \Delta x_t \,|\, \Delta^2 x_t]` where :math:`x_t` is the
    ``(3 * joints,)`` vector of the take's exponential maps (joint-major, xyz minor).

    **Arguments:**

    - `motion`: a :class:`jaxgait.Motion`.
    - `windows`: window set (default HTS's).
    - `dtype`: output dtype (default: that of ``motion.rotations`` as JAX holds it).

    **Returns:** `(frames, feat)`.

    ```python
    obs = jaxgait.take_features(take.motion)   # (frames, 162) for 18 joints
    ```
    """
    rot = jnp.asarray(np.asarray(motion.rotations), dtype=dtype)
    return delta_features(rot.reshape(rot.shape[0], -1), windows=windows)


# ------------------------------------------------------------------------------------ data
class TakeBatch(eqx.Module):
    """Takes padded to a common length, for vmapping: frames and steps are valid prefixes.

    - `observations`: `(takes, frames, feat)`, zero after each take's ``n_frames``.
    - `n_frames`: `(takes,)`; `labels`: `(takes, steps)`; `n_steps`: `(takes,)`.
    - `weight`: `(takes,)` 1 for real takes, 0 for padding takes (copies of a real one).
    """

    observations: Float[Array, "takes frames feat"]
    n_frames: Int[Array, " takes"]
    labels: Int[Array, "takes steps"]
    n_steps: Int[Array, " takes"]
    weight: Float[Array, " takes"]

    @property
    def n_takes(self) -> int:
        return self.observations.shape[0]


def make_batch(
    takes: Sequence[TrainingTake],
    *,
    windows=HTS_WINDOWS,
    dtype=jnp.float32,
    n_frames: int | None = None,
    n_steps: int | None = None,
    n_takes: int | None = None,
) -> TakeBatch:
    """Pad takes to ``(n_takes, n_frames, feat)`` (defaults: the longest, rounded up)."""
    if not takes:
        raise TrainingDataError("no takes to train on")
    empty = [i for i, t in enumerate(takes) if not t.n_frames or not len(t.labels)]
    if empty:
        raise TrainingDataError(
            f"take {empty[0]} of {len(takes)} has no frames or no steps: leave it out")
    t_max = max(t.n_frames for t in takes)
    l_max = max(len(t.labels) for t in takes)
    n_frames = round_up(t_max, 32) if n_frames is None else n_frames
    n_steps = round_up(l_max, 4) if n_steps is None else n_steps
    n_takes = len(takes) if n_takes is None else n_takes
    if n_frames < t_max or n_steps < l_max or n_takes < len(takes):
        raise ConfigurationError(
            f"padding ({n_takes} takes, {n_frames} frames, {n_steps} steps) is smaller than the "
            f"data ({len(takes)} takes, {t_max} frames, {l_max} steps)"
        )
    # edge padding leaves the deltas of the valid frames exactly as delta_features gives them
    static = np.stack(
        [np.pad(t.static, ((0, n_frames - t.n_frames), (0, 0)), mode="edge") for t in takes]
    )
    feats = jax.vmap(lambda x: delta_features(x, windows=windows))(jnp.asarray(static, dtype))
    nf = np.array([t.n_frames for t in takes])
    valid = np.arange(n_frames)[None, :] < nf[:, None]
    feats = jnp.where(jnp.asarray(valid)[..., None], feats, 0)
    labels = np.zeros((len(takes), n_steps), np.int32)
    for i, t in enumerate(takes):
        labels[i, : len(t.labels)] = t.labels
    ns = np.array([len(t.labels) for t in takes], np.int32)
    extra = n_takes - len(takes)
    rep = np.arange(extra) % len(takes)
    weight = np.concatenate([np.ones(len(takes)), np.zeros(extra)])
    return TakeBatch(
        jnp.concatenate([feats, feats[rep]]),
        jnp.asarray(np.concatenate([nf, nf[rep]]).astype(np.int32)),
        jnp.asarray(np.concatenate([labels, labels[rep]])),
        jnp.asarray(np.concatenate([ns, ns[rep]])),
        jnp.asarray(weight, dtype),
    )


# ------------------------------------------------------------------------------ statistics
class GaitStatistics(eqx.Module):
    """Sufficient statistics of takes under a model, per (step model, state).

    - `occupancy`: `(step_models, states)` :math:`\\sum_t \\gamma_t(s)`.
    - `first`, `second`: `(step_models, states, feat)` :math:`\\sum_t \\gamma_t(s) o_t`,
      :math:`\\sum_t \\gamma_t(s) o_t^2`.
    - `blocks`: `(step_models, states, n_blocks, block + 1, block + 1)`
      :math:`\\sum_t \\gamma_t(s) \\xi_t \\xi_t^\\top` with :math:`\\xi = [o_{block}; 1]`
      (only for adaptation; ``None`` otherwise).
    - `duration`: `(step_models, states, max_dur)` posterior duration counts.
    - `log_likelihood`: total over takes; `n_frames`: frames counted; `n_failed`: takes whose
      likelihood was not finite under the model (left out of the statistics).
    """

    occupancy: Array
    first: Array
    second: Array
    blocks: Array | None
    duration: Array
    log_likelihood: Array
    n_frames: Array
    n_failed: Array

    def __add__(self, other: GaitStatistics) -> GaitStatistics:
        return jax.tree_util.tree_map(jnp.add, self, other)

    def scale(self, w) -> GaitStatistics:
        return jax.tree_util.tree_map(lambda x: x * w, self)


def _take_statistics(
    model: GaitModel,
    obs: Array,
    n_frames: Array,
    labels: Array,
    n_steps: Array,
    weight: Array,
    *,
    max_duration: int,
    block_size: int | None,
) -> GaitStatistics:
    """Statistics of ONE padded take under ``model``."""
    n_t, n_l = obs.shape[0], labels.shape[0]
    n_s, n_m = model.n_states, model.n_step_models
    dtype = obs.dtype
    chain = model.chain(labels)
    mask = jnp.arange(n_t) < n_frames
    state_mask = jnp.arange(n_l * n_s) < n_steps * n_s
    post = hsmm_posterior(
        chain, obs, max_duration=max_duration, mask=mask, state_mask=state_mask
    )
    ok = jnp.isfinite(post.log_likelihood) & (weight > 0)
    w = weight.astype(dtype)  # what a failed take gives is zeroed below (where ok)
    gamma = jnp.where(mask[:, None] & state_mask[None, :], post.state_occupancy, 0)
    gamma = jnp.where(ok, gamma, 0).reshape(n_t, n_l, n_s).astype(dtype)
    step_valid = jnp.arange(n_l) < n_steps
    onehot = jax.nn.one_hot(labels, n_m, dtype=dtype) * step_valid[:, None]
    g = jnp.einsum("tln,lm->tmn", gamma, onehot)
    chi = jnp.where(state_mask[:, None], post.duration_occupancy, 0)
    chi = jnp.where(ok, chi, 0).reshape(n_l, n_s, max_duration).astype(dtype)
    blocks = None
    if block_size is not None:
        xi = obs.reshape(n_t, -1, block_size)
        xi = jnp.concatenate([xi, jnp.ones(xi.shape[:-1] + (1,), dtype)], axis=-1)
        blocks = w * jnp.einsum("tmn,tbi,tbj->mnbij", g, xi, xi)
    return GaitStatistics(
        occupancy=w * g.sum(0),
        first=w * jnp.einsum("tmn,tf->mnf", g, obs),
        second=w * jnp.einsum("tmn,tf->mnf", g, obs * obs),
        blocks=blocks,
        duration=w * jnp.einsum("lnd,lm->mnd", chi, onehot),
        log_likelihood=jnp.where(ok, post.log_likelihood, 0).astype(dtype) * w,
        n_frames=jnp.where(ok, n_frames, 0).astype(dtype) * w,
        n_failed=((~ok) & (weight > 0)).astype(dtype),
    )


def gait_statistics(
    model: GaitModel,
    batch: TakeBatch,
    *,
    max_duration: int,
    block_size: int | None = None,
    chunk: int = 16,
    mesh=None,
) -> GaitStatistics:
    """Sufficient statistics of a batch of takes under one model, summed over takes.

    Takes are processed ``chunk`` at a time (vmapped inside a chunk, scanned over chunks) so
    that memory stays bounded for hundreds of takes. With ``mesh`` (a one-dimensional
    :class:`jax.sharding.Mesh`, see :mod:`jaxgait._sharding`) the takes are split over its
    devices and the per-device sums added with one ``psum``. Not jitted on its own.
    """
    if int(chunk) < 1:
        raise ConfigurationError(f"gait_statistics: chunk must be at least 1, got {chunk}")
    if mesh is not None:
        from .._sharding import map_sum, pad_rows

        padded = pad_rows(batch, mesh.devices.size)
        n = batch.n_takes
        padded = eqx.tree_at(lambda b: b.weight, padded,
                             jnp.where(jnp.arange(padded.n_takes) < n, padded.weight, 0))
        return map_sum(lambda m, b: gait_statistics(m, b, max_duration=max_duration,
                                                    block_size=block_size, chunk=chunk),
                       model, padded, mesh)
    k = batch.n_takes
    chunk = min(int(chunk), k)  # both at least 1
    n_chunks = -(-k // chunk)
    pad = n_chunks * chunk - k

    def pad_and_split(x, fill_weight=False):
        if pad:
            x = jnp.concatenate([x, jnp.zeros_like(x[:pad]) if fill_weight else x[:pad]])
        return x.reshape((n_chunks, chunk) + x.shape[1:])

    xs = (
        pad_and_split(batch.observations),
        pad_and_split(batch.n_frames),
        pad_and_split(batch.labels),
        pad_and_split(batch.n_steps),
        pad_and_split(batch.weight, fill_weight=True),
    )
    per_take = jax.vmap(
        lambda o, nf, lab, ns, w: _take_statistics(
            model, o, nf, lab, ns, w, max_duration=max_duration, block_size=block_size
        )
    )

    def body(acc, x):
        s = per_take(*x)
        s = jax.tree_util.tree_map(lambda a: a.sum(0), s)
        return (s if acc is None else acc + s), None

    first = jax.tree_util.tree_map(lambda a: a[0], xs)
    init, _ = body(None, first)
    if n_chunks == 1:
        return init
    rest = jax.tree_util.tree_map(lambda a: a[1:], xs)
    out, _ = jax.lax.scan(body, init, rest)
    return out
