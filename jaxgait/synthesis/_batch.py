"""Batch synthesis: a bank of model pairs x a grid of interp values in one compiled call.

:func:`synthesize_batch` runs the synthesis core (:func:`jaxgait.synthesize_arrays`) over a
bank of model pairs ``(a_i, b_i)`` (e.g. slow and fast of 41 subjects, or 123 subject x style
models against a reference) and over a grid of interp values, so that ``models x interps``
walks cost one compilation and one dispatch: its stages vmapped per walk, with one MLPG over
all walks (walks folded into MLPG's ``static_feat`` axis) in between. Walks have different
lengths; all are padded to one static ``n_frames`` (the longest walk of the grid, rounded up),
and padding never changes a walk (see :mod:`jaxgait.synthesis._synthesis`), so every row equals the
single call.

**Several devices.** Pass ``mesh=jax.sharding.Mesh(jax.devices(), ("models",))``: the bank is
padded to a multiple of the device count, laid out with ``NamedSharding(mesh,
PartitionSpec("models"))`` and the same jitted function runs with each device synthesizing its
slice of the models (the computation is embarrassingly parallel, so XLA's sharding propagation
inserts no communication); results are identical to one device. On one machine with several
GPUs, ``jax.devices()`` lists them all. On several machines (multi-host), start every process
with ``jax.distributed.initialize(coordinator_address="host0:1234", num_processes=N,
process_id=i)`` (on SLURM or Cloud TPU the arguments are found automatically), build the mesh
from ``jax.devices()`` (which then lists the devices of every host), and run the same program
on every host (SPMD): each host passes the full bank (or builds its shard with
``jax.make_array_from_process_local_data``) and reads its part of the result through
``out.rotations.addressable_shards``. On CPU, test with
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` set before JAX is imported.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .._buckets import round_up
from .._types import ArrayLike, FirstFoot, Float
from ..errors import ShapeError
from ..hsmm._mlpg import mlpg_walks
from ..model._model import GaitModel
from ._interpolation import interpolate
from ._synthesis import (
    SynthesisArrays,
    finish_walk,
    frame_gaussians,
    integer_durations,
    state_durations,
    synthesize_arrays,
    walk_labels,
)

__all__ = ["synthesize_batch", "batch_frames"]

FRAME_BUCKET = 32
"""Static frame counts are rounded up to a multiple of this (fewer recompilations)."""


def _one(model_a, model_b, interp, labels, n_frames, relaxed, temperature):
    m = interpolate(model_a, model_b, interp)
    d = state_durations(m, labels)
    return synthesize_arrays(m, labels, d, n_frames=n_frames, relaxed=relaxed,
                             temperature=temperature)


def _grid(fn):
    """``fn(a, b, t)`` over the ``models x interps`` grid (``a, b`` vmapped together)."""
    over_interps = jax.vmap(fn, in_axes=(None, None, 0))
    return jax.vmap(over_interps, in_axes=(0, 0, None))


# Walks synthesized per pass of the pipeline: a bigger grid is a lax.map over chunks of models,
# so that the per-walk temporaries stay in the caches (measured 2026-12-23, 2-core CPU: 0.36 ms a
# walk at 56 walks in one pass, 0.50 ms at 224 and 896, whose temporaries are 86-339 MiB).
_CHUNK_WALKS = 56


@eqx.filter_jit
def _batch_core(bank_a, bank_b, interps, labels, n_frames, relaxed, temperature, chunked=True):
    """Every walk of the ``models x interps`` grid: one pass of :func:`_grid_walks`, or a
    ``lax.map`` over chunks of about ``_CHUNK_WALKS`` walks (whole models; the last chunk padded
    with copies of the last model, then dropped)."""
    n_models, n_interps = bank_a.batch_shape[0], interps.shape[0]
    per_chunk = max(1, _CHUNK_WALKS // n_interps)
    if not chunked or n_models <= 2 * per_chunk:
        return _grid_walks(bank_a, bank_b, interps, labels, n_frames, relaxed, temperature)
    k = -(-n_models // per_chunk)
    chunks = lambda bank: jax.tree_util.tree_map(  # noqa: E731
        lambda x: x.reshape((k, per_chunk) + x.shape[1:]), _pad_models(bank, k * per_chunk))
    out = jax.lax.map(
        lambda ab: _grid_walks(*ab, interps, labels, n_frames, relaxed, temperature),
        (chunks(bank_a), chunks(bank_b)))
    return jax.tree_util.tree_map(lambda x: x.reshape((k * per_chunk,) + x.shape[2:])[:n_models],
                                  out)


def _grid_walks(bank_a, bank_b, interps, labels, n_frames, relaxed, temperature):
    # Measured (benchmarks/README.md, bench_synthesis): the per-walk stages run vmapped (the
    # frame-level Gaussians, then the poses, root and speed), and in between mlpg_walks solves
    # every walk, chunks of walks folded into the lanes of one solve (independent per column,
    # so each walk is solved exactly as on its own) instead of a batch axis on a scan of D
    # lanes per walk.

    def gaussians(a, b, t):
        m = interpolate(a, b, t)
        mean, var, ends, _ = frame_gaussians(m, labels, state_durations(m, labels),
                                             n_frames=n_frames, relaxed=relaxed,
                                             temperature=temperature)
        return mean, var, ends

    def build(operands):
        # (models, interps, frames, feat): every walk's frame-level Gaussians, walk-major (the
        # layout vmap writes; mlpg_walks folds chunks of walks into its lanes)
        return _grid(gaussians)(*operands)

    operands = (bank_a, bank_b, interps)
    if relaxed:  # (under autodiff a conditional would save and transpose every residual)
        mean, var, ends = build(operands)
    else:
        # Built once, inside a conditional: left to itself XLA:CPU fuses their construction
        # (the interpolation's exp per variance, the frame gather, the transpose) into each of
        # MLPG's first passes, i.e. once per frame and window tap (measured: 75 of 130 ms for
        # 56 walks). optimization_barrier does not stop it (XLA:CPU expands barriers before
        # fusion); the outputs of a conditional's branch are materialised. Both branches are
        # the same computation: the predicate changes nothing but where it runs.
        mean, var, ends = jax.lax.cond(jnp.all(jnp.isfinite(interps)), build, build, operands)
    n_models, n_interps = mean.shape[:2]
    tau = float(temperature) if relaxed else None
    walks = lambda x: x.reshape((n_models * n_interps,) + x.shape[2:])  # noqa: E731
    static = mlpg_walks(walks(mean), walks(var), bank_a.windows)
    static = static.reshape((n_models, n_interps) + static.shape[1:])

    def finish(a, b, t, static, ends):
        return finish_walk(interpolate(a, b, t), labels, static, ends, tau=tau)

    over_interps = jax.vmap(finish, in_axes=(None, None, 0, 0, 0))
    over_models = jax.vmap(over_interps, in_axes=(0, 0, None, 0, 0))
    return over_models(bank_a, bank_b, interps, static, ends)


@eqx.filter_jit
def _walk_lengths(bank_a, bank_b, interps, labels):
    def length(a, b, t):
        m = interpolate(a, b, t)
        return jnp.sum(integer_durations(state_durations(m, labels)))

    return jax.vmap(jax.vmap(length, (None, None, 0)), (0, 0, None))(bank_a, bank_b, interps)


def batch_frames(bank_a: GaitModel, bank_b: GaitModel, interps, labels) -> int:
    """The static frame count that holds every walk of the grid (rounded up to 32)."""
    n = int(jnp.max(_walk_lengths(bank_a, bank_b, jnp.asarray(interps, bank_a.mean.dtype),
                                  jnp.asarray(labels))))
    return round_up(n, FRAME_BUCKET)


def _pad_models(bank: GaitModel, n: int) -> GaitModel:
    extra = n - bank.batch_shape[0]
    if extra == 0:
        return bank
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)], axis=0), bank
    )


def synthesize_batch(
    bank_a: GaitModel,
    bank_b: GaitModel,
    interps: Float[ArrayLike, " interps"],
    *,
    n_steps: int = 6,
    first_foot: FirstFoot = "left",
    n_frames: int | None = None,
    relaxed: bool = False,
    temperature: float = 0.25,
    mesh: Mesh | None = None,
) -> SynthesisArrays:
    """Synthesize ``interpolate(bank_a[i], bank_b[i], interps[k])`` for every ``i, k`` at once.

    One ``eqx.filter_jit``-compiled call of the synthesis core over the grid (mean
    durations, integer path by default). Row ``[i, k]`` equals
    ``synthesize_arrays(interpolate(a_i, b_i, t_k), labels, durations, n_frames=n_frames)``.

    **Arguments:**

    - `bank_a`, `bank_b`: banks with one leading ``models`` axis of equal size (pass the same
      reference model stacked ``models`` times to interpolate a bank against one model).
    - `interps`: `(interps,)` interp values.
    - `n_steps`, `first_foot`: the walk (:func:`jaxgait.walk_labels`).
    - `n_frames`: static padded length; default :func:`batch_frames` of the grid.
    - `relaxed`, `temperature`: the differentiable relaxation (see :func:`jaxgait.synthesize`).
    - `mesh`: a 1-D :class:`jax.sharding.Mesh` whose axis shards the ``models`` axis over
      devices (see the module docstring); None runs on the default device.

    **Returns:** :class:`SynthesisArrays` with leading ``(models, interps)`` axes; per walk,
    ``n_valid`` frames are the walk and the rest hold its last pose.

    ```python
    slow_bank = bank[np.array([keys.index((s, "slow")) for s in ("s01", "s02", "s03")])]
    fast_bank = bank[np.array([keys.index((s, "fast")) for s in ("s01", "s02", "s03")])]
    out = synthesize_batch(slow_bank, fast_bank, jnp.linspace(-1, 2, 7), n_steps=8)
    out.n_valid.shape   # (3, 7): 3 subjects x 7 interps
    ```
    """
    for name, bank in (("bank_a", bank_a), ("bank_b", bank_b)):
        if len(bank.batch_shape) != 1:
            raise ShapeError(f"{name} must have one leading models axis; got {bank.batch_shape}")
    if bank_a.batch_shape != bank_b.batch_shape:
        raise ShapeError(f"bank_a {bank_a.batch_shape} and bank_b {bank_b.batch_shape} differ")
    interps = jnp.asarray(interps, bank_a.mean.dtype)
    if interps.ndim != 1:
        raise ShapeError(f"interps must be (interps,), got {interps.shape}")
    labels = jnp.asarray(walk_labels(n_steps, first_foot, bank_a.step_names, bank_a.trained_steps))
    if n_frames is None:
        n_frames = batch_frames(bank_a, bank_b, interps, labels)
        if relaxed:
            n_frames += FRAME_BUCKET
    n_models = bank_a.batch_shape[0]
    if mesh is None:
        return _batch_core(bank_a, bank_b, interps, labels, int(n_frames), relaxed,
                           float(temperature))
    # sharded: each device's models in one pass (chunks would gather across the devices)
    if len(mesh.axis_names) != 1:
        raise ShapeError(f"mesh must be one-dimensional (its axis shards models); got "
                         f"{mesh.axis_names}")
    n_dev = mesh.devices.size
    padded = round_up(n_models, n_dev)
    sharding = NamedSharding(mesh, PartitionSpec(mesh.axis_names[0]))
    replicated = NamedSharding(mesh, PartitionSpec())

    def place(bank):
        bank = _pad_models(bank, padded)
        arrays, static = eqx.partition(bank, eqx.is_array)
        arrays = jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), arrays)
        return eqx.combine(arrays, static)

    out = _batch_core(place(bank_a), place(bank_b), jax.device_put(interps, replicated),
                      jax.device_put(labels, replicated), int(n_frames), relaxed,
                      float(temperature), chunked=False)
    return jax.tree_util.tree_map(lambda x: x[:n_models], out)
