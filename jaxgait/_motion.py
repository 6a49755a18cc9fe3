"""Host-side motion containers: :class:`Skeleton` and :class:`Motion` (numpy arrays)."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from .errors import ShapeError

__all__ = ["Skeleton", "Motion"]


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint tree: names, parent indices (-1 for the root) and bone offsets in metres.

    Joints are in topological order (every parent before its children), as in a BVH file.
    ``offsets[j]`` is joint j's position in its parent's frame at rest. End Sites (leaf markers
    without rotations, e.g. toe tips) are kept as ``end_site_parents`` / ``end_site_offsets`` so
    that a file can be written back and foot heights measured at the toe tip.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_site_parents: tuple[int, ...] = ()
    end_site_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        parents = tuple(int(p) for p in self.parents)
        offsets = np.asarray(self.offsets, dtype=np.float64)
        es_par = tuple(int(p) for p in self.end_site_parents)
        es_off = np.asarray(self.end_site_offsets, dtype=np.float64).reshape(-1, 3)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "end_site_parents", es_par)
        object.__setattr__(self, "end_site_offsets", es_off)
        n = len(names)
        if len(parents) != n or offsets.shape != (n, 3):
            raise ShapeError(
                f"Skeleton with {n} names needs {n} parents and offsets of shape ({n}, 3); "
                f"got {len(parents)} parents and offsets {offsets.shape}."
            )
        if len(set(names)) != n:
            dup = sorted({x for x in names if names.count(x) > 1})
            raise ShapeError(f"Skeleton joint names must be unique; repeated: {dup}")
        for j, p in enumerate(parents):
            if p >= j or p < -1:
                raise ShapeError(
                    f"Skeleton joint {j} ({names[j]!r}) has parent {p}; parents must be -1 (root) "
                    "or an earlier joint (topological order)."
                )
        if len(es_par) != es_off.shape[0]:
            raise ShapeError("end_site_parents and end_site_offsets have different lengths")
        if any(p < 0 or p >= n for p in es_par):
            raise ShapeError("end_site_parents must index joints of the skeleton")

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the joint called ``name`` (KeyError-free: a clear ShapeError otherwise)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ShapeError(f"no joint named {name!r}; joints are {list(self.names)}") from None

    def children(self, j: int) -> list[int]:
        return [c for c, p in enumerate(self.parents) if p == j]

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Skeleton)
            and self.names == other.names
            and self.parents == other.parents
            and np.array_equal(self.offsets, other.offsets)
            and self.end_site_parents == other.end_site_parents
            and np.array_equal(self.end_site_offsets, other.end_site_offsets)
        )

    def __hash__(self):
        return hash((self.names, self.parents, self.offsets.tobytes()))

    def __repr__(self) -> str:
        return f"Skeleton({self.n_joints} joints: {', '.join(self.names)})"


@dataclass(frozen=True, eq=False)
class Motion:
    """A motion: skeleton, frame rate, root positions and local joint rotations (numpy).

    ``root_positions`` is ``(frames, 3)``, the world position of the root joint in metres;
    ``rotations`` is ``(frames, joints, 3)``, local exponential maps in radians. Use
    :meth:`to_jax` to get JAX arrays for jitted code, :meth:`positions` for world joint
    positions by forward kinematics.
    """

    skeleton: Skeleton
    fps: float
    root_positions: np.ndarray
    rotations: np.ndarray
    length_unit: str = "m"
    """How the source file's lengths were interpreted (e.g. ``"cm (inferred)"``); data is in m."""

    def __post_init__(self):
        root = np.asarray(self.root_positions, dtype=np.float64)
        rot = np.asarray(self.rotations, dtype=np.float64)
        object.__setattr__(self, "root_positions", root)
        object.__setattr__(self, "rotations", rot)
        object.__setattr__(self, "fps", float(self.fps))
        if root.ndim != 2 or root.shape[1] != 3:
            raise ShapeError(f"root_positions must be (frames, 3), got {root.shape}")
        if rot.shape != (root.shape[0], self.skeleton.n_joints, 3):
            raise ShapeError(
                f"rotations must be (frames, joints, 3) = ({root.shape[0]}, "
                f"{self.skeleton.n_joints}, 3), got {rot.shape}"
            )
        if not self.fps > 0:
            raise ShapeError(f"fps must be positive, got {self.fps}")

    @property
    def n_frames(self) -> int:
        return self.root_positions.shape[0]

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.n_frames / self.fps

    def to_jax(self, dtype=None):
        """``(root_positions, rotations)`` as JAX arrays (float32 unless ``dtype`` says)."""
        dtype = dtype or jnp.float32
        return jnp.asarray(self.root_positions, dtype), jnp.asarray(self.rotations, dtype)

    def positions(self) -> np.ndarray:
        """World joint positions ``(frames, joints, 3)`` in metres (float64, numpy)."""
        from ._kinematics import forward_kinematics

        import jax

        with jax.enable_x64(True):
            out = forward_kinematics(
                self.skeleton, jnp.asarray(self.root_positions), jnp.asarray(self.rotations)
            )
            return np.asarray(out)

    def slice(self, start: int, stop: int) -> Motion:
        """Frames ``start:stop`` as a new Motion."""
        return Motion(
            self.skeleton, self.fps, self.root_positions[start:stop], self.rotations[start:stop],
            self.length_unit,
        )

    def __repr__(self) -> str:
        return (
            f"Motion({self.n_frames} frames at {self.fps:g} fps, {self.duration:.2f} s, "
            f"{self.skeleton.n_joints} joints)"
        )
