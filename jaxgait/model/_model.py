"""The gait model: six step models of five states each, plus what synthesis needs."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._types import Array, ArrayLike, Float, Int
from ..data._steps import STEP_MODELS
from ..errors import ShapeError
from ..hsmm._features import HTS_WINDOWS
from ..hsmm._hsmm import LeftRightHSMM
from ..motion._motion import Skeleton
from ..motion._rig import nearest_rotations

__all__ = ["GaitModel", "HTS_WINDOWS"]

class GaitModel(eqx.Module):
    """A trajectory HSMM of gait: one left-to-right HSMM per step model of the grammar.

    Observation features are ``[static | delta | delta-delta]`` of the exponential maps of every
    joint of ``skeleton`` (``feat = len(windows) * 3 * joints``). Array fields may carry leading
    ``models`` axes: a bank of models (subjects x styles) is one GaitModel whose arrays are
    stacked, and interpolation is arithmetic on those arrays.

    **Fields:**

    - `duration_mean`, `duration_variance`: `(*models, step_models, states)` in frames.
    - `mean`, `variance`: `(*models, step_models, states, feat)`.
    - `offsets`: `(*models, joints, 3)` bone offsets of the skeleton (metres).
    - `end_site_offsets`: `(*models, end_sites, 3)`.
    - `source_frames`: `(*models, joints, 3, 3)` the joint frames of the model's skeleton
      relative to the source rig (``Skeleton.source_frames``; identity unless the model was
      trained in the aligned convention of :mod:`jaxgait.motion._rig`, where they make the features
      the deviations from the training data's mean pose).
    - `stride_scale`: `(*models,)` the ratio of the training recordings' root path to the path
      their stance feet explain (1 for recordings whose feet do not slide); the synthesized
      root's horizontal motion is scaled by it.
    - static: `step_names`, `joint_names`, `parents`, `end_site_parents`, `fps`, `windows`;
      `max_duration` (the support ``1 .. max_duration`` the duration pdfs were trained on, or
      ``None``), `trained_steps` (the step models that saw training data; synthesis uses only
      those), `feet` (``(left, right)`` foot joint names chosen at training, or ``None`` to find
      them by name), `training` (json: how the model was trained, the jaxgait version and the
      settings of each stage; written to model files and shown by ``jaxgait info``).
    """

    duration_mean: Float[Array, "*models step_models states"]
    duration_variance: Float[Array, "*models step_models states"]
    mean: Float[Array, "*models step_models states feat"]
    variance: Float[Array, "*models step_models states feat"]
    offsets: Float[Array, "*models joints 3"]
    end_site_offsets: Float[Array, "*models end_sites 3"]
    source_frames: Float[Array, "*models joints 3 3"]
    stride_scale: Float[Array, "*models"]
    step_names: tuple[str, ...] = eqx.field(static=True)
    joint_names: tuple[str, ...] = eqx.field(static=True)
    parents: tuple[int, ...] = eqx.field(static=True)
    end_site_parents: tuple[int, ...] = eqx.field(static=True)
    fps: float = eqx.field(static=True)
    windows: tuple[tuple[float, ...], ...] = eqx.field(static=True)
    max_duration: int | None = eqx.field(static=True)
    trained_steps: tuple[str, ...] = eqx.field(static=True)
    feet: tuple[tuple[str, ...], tuple[str, ...]] | None = eqx.field(static=True)
    training: str = eqx.field(static=True)

    def __init__(
        self,
        duration_mean: Float[ArrayLike, "*models step_models states"],
        duration_variance: Float[ArrayLike, "*models step_models states"],
        mean: Float[ArrayLike, "*models step_models states feat"],
        variance: Float[ArrayLike, "*models step_models states feat"],
        skeleton: Skeleton | None = None,
        *,
        fps: float,
        step_names: Sequence[str] = STEP_MODELS,
        windows: Sequence[Sequence[float]] = HTS_WINDOWS,
        offsets: Float[ArrayLike, "*models joints 3"] | None = None,
        end_site_offsets: Float[ArrayLike, "*models end_sites 3"] | None = None,
        joint_names: Sequence[str] | None = None,
        parents: Sequence[int] | None = None,
        end_site_parents: Sequence[int] | None = None,
        source_frames: Float[ArrayLike, "*models joints 3 3"] | None = None,
        stride_scale: Float[ArrayLike, "*models"] | None = None,
        max_duration: int | None = None,
        trained_steps: Sequence[str] | None = None,
        feet=None,
        training: str = "",
    ):
        self.duration_mean = jnp.asarray(duration_mean)
        self.duration_variance = jnp.asarray(duration_variance)
        self.mean = jnp.asarray(mean)
        self.variance = jnp.asarray(variance)
        if skeleton is not None:
            joint_names = skeleton.names
            parents = skeleton.parents
            end_site_parents = skeleton.end_site_parents
            offsets = skeleton.offsets if offsets is None else offsets
            end_site_offsets = (
                skeleton.end_site_offsets if end_site_offsets is None else end_site_offsets
            )
            source_frames = skeleton.source_frames if source_frames is None else source_frames
        if joint_names is None or parents is None or offsets is None:
            raise ShapeError("GaitModel needs a skeleton (or joint_names, parents and offsets)")
        self.offsets = jnp.asarray(offsets, dtype=self.mean.dtype)
        self.end_site_offsets = jnp.asarray(
            np.zeros((0, 3)) if end_site_offsets is None else end_site_offsets,
            dtype=self.mean.dtype,
        )
        self.joint_names = tuple(str(n) for n in joint_names)
        self.parents = tuple(int(p) for p in parents)
        self.end_site_parents = tuple(int(p) for p in (end_site_parents or ()))
        self.step_names = tuple(str(s) for s in step_names)
        self.fps = float(fps)
        self.windows = tuple(tuple(float(c) for c in w) for w in windows)
        n_j = len(self.joint_names)
        if source_frames is None:
            source_frames = np.broadcast_to(
                np.eye(3), self.offsets.shape[:-2] + (n_j, 3, 3))
        self.source_frames = jnp.asarray(source_frames, dtype=self.mean.dtype)
        self.stride_scale = jnp.broadcast_to(
            jnp.asarray(1.0 if stride_scale is None else stride_scale, dtype=self.mean.dtype),
            self.duration_mean.shape[:-2])
        self.max_duration = None if max_duration is None else int(max_duration)
        self.trained_steps = (self.step_names if trained_steps is None
                              else tuple(str(s) for s in trained_steps))
        self.feet = None if feet is None else (
            tuple(str(n) for n in feet[0]), tuple(str(n) for n in feet[1]))
        self.training = str(training)

    def __check_init__(self):
        m, n = len(self.step_names), self.duration_mean.shape[-1]
        if self.duration_mean.shape[-2:] != (m, n):
            raise ShapeError(
                f"duration_mean must end in (step_models={m}, states); "
                f"got {self.duration_mean.shape}"
            )
        if self.duration_variance.shape != self.duration_mean.shape:
            raise ShapeError("duration_variance and duration_mean shapes differ")
        feat = len(self.windows) * 3 * len(self.joint_names)
        if self.mean.shape != self.duration_mean.shape + (feat,):
            raise ShapeError(
                f"mean must be {self.duration_mean.shape + (feat,)} ({len(self.windows)} "
                f"windows x 3 x {len(self.joint_names)} joints); got {self.mean.shape}"
            )
        if self.variance.shape != self.mean.shape:
            raise ShapeError("variance and mean shapes differ")
        if self.source_frames.shape[-3:] != (len(self.joint_names), 3, 3):
            raise ShapeError(
                f"source_frames must end in (joints={len(self.joint_names)}, 3, 3); got "
                f"{self.source_frames.shape}")
        unknown = [s for s in self.trained_steps if s not in self.step_names]
        if unknown:
            raise ShapeError(f"trained_steps {unknown} are not step models {self.step_names}")

    def replace(self, **changes) -> GaitModel:
        """A copy with some fields changed (static ones too, which ``eqx.tree_at`` cannot)."""
        fields = dict(
            duration_mean=self.duration_mean, duration_variance=self.duration_variance,
            mean=self.mean, variance=self.variance, offsets=self.offsets,
            end_site_offsets=self.end_site_offsets, source_frames=self.source_frames,
            stride_scale=self.stride_scale,
            fps=self.fps, step_names=self.step_names, windows=self.windows,
            joint_names=self.joint_names, parents=self.parents,
            end_site_parents=self.end_site_parents, max_duration=self.max_duration,
            trained_steps=self.trained_steps, feet=self.feet, training=self.training,
        )
        unknown = set(changes) - set(fields)
        if unknown:
            raise ShapeError(f"GaitModel has no fields {sorted(unknown)}")
        fields.update(changes)
        return GaitModel(**fields)

    # ----------------------------------------------------------------- structure
    @property
    def n_step_models(self) -> int:
        return len(self.step_names)

    @property
    def n_states(self) -> int:
        """States per step model (5 in the paper)."""
        return self.duration_mean.shape[-1]

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_static(self) -> int:
        """Static features per frame (3 per joint)."""
        return 3 * self.n_joints

    @property
    def n_features(self) -> int:
        return self.mean.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading ``models`` axes (``()`` for a single model)."""
        return self.duration_mean.shape[:-2]

    @property
    def skeleton(self) -> Skeleton:
        """The host-side :class:`Skeleton` (single models only)."""
        if self.batch_shape:
            raise ShapeError(
                f"a bank of models {self.batch_shape} has one skeleton per model; index it first"
            )
        return Skeleton(
            self.joint_names,
            self.parents,
            np.asarray(self.offsets, dtype=np.float64),
            self.end_site_parents,
            np.asarray(self.end_site_offsets, dtype=np.float64),
            source_frames=nearest_rotations(self.source_frames),
        )

    def step_index(self, name: str) -> int:
        try:
            return self.step_names.index(name)
        except ValueError:
            raise ShapeError(f"no step model {name!r}; step models are {self.step_names}") from None

    def chain(self, labels: Int[ArrayLike, " steps"]) -> LeftRightHSMM:
        """The left-to-right chain of a label sequence (step-model indices), for one model.

        Returns a :class:`LeftRightHSMM` with ``steps * states`` states.
        """
        labels = jnp.asarray(labels)
        n = labels.shape[0] * self.n_states
        return LeftRightHSMM(
            self.duration_mean[..., labels, :].reshape(*self.batch_shape, n),
            self.duration_variance[..., labels, :].reshape(*self.batch_shape, n),
            self.mean[..., labels, :, :].reshape(*self.batch_shape, n, self.n_features),
            self.variance[..., labels, :, :].reshape(*self.batch_shape, n, self.n_features),
        )

    def __getitem__(self, index) -> GaitModel:
        """Index the leading ``models`` axes of a bank: ``bank[3]``, ``bank[2, 0]``.

        An integer index outside the bank raises ``IndexError`` (JAX would clamp it to the
        last model and return that one without a word), as does an integer index into a
        single model, which has no ``models`` axis."""
        import jax

        parts = index if isinstance(index, tuple) else (index,)
        if all(isinstance(i, int | np.integer | slice) and not isinstance(i, bool)
               for i in parts):
            shape = self.batch_shape
            for axis, i in enumerate(parts):
                if isinstance(i, slice):
                    continue
                if axis >= len(shape):
                    raise IndexError(
                        f"index {index!r} has more model indices than the bank's shape "
                        f"{shape} has axes (a single model has none)")
                if not -shape[axis] <= int(i) < shape[axis]:
                    raise IndexError(
                        f"model index {int(i)} is out of range for a bank of {shape[axis]} "
                        f"models (axis {axis} of {shape})")
        return jax.tree_util.tree_map(lambda x: x[index], self)
