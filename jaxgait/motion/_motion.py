"""Host-side motion containers: :class:`Skeleton` and :class:`Motion` (numpy arrays)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .._buckets import power_of_two
from ..errors import ShapeError
from ._rotations import expmap_to_matrix_numpy

__all__ = ["Skeleton", "Motion", "normalize_heading"]


@functools.partial(jax.jit, static_argnums=0)
def _jit_apply(fn, *args):
    return fn(*args)


def on_frames(fn, *arrays: np.ndarray) -> np.ndarray:
    """``fn(*arrays)`` in float64 on the host, jitted once per power-of-two frame bucket.

    ``fn`` (a module-level function, static) maps arrays with a leading ``frames`` axis to one
    with a leading ``frames`` axis, frame-causally (padding is appended by repeating the last
    frame and cut off again), e.g. rotation conversions and ``make_expmap_continuous``. Host
    code that handles takes of many lengths uses this instead of op-by-op jnp calls, which
    would recompile every primitive for every new length.
    """
    n = arrays[0].shape[0]
    if n == 0:
        with jax.enable_x64(True):
            return np.array(fn(*[jnp.asarray(a, jnp.float64) for a in arrays]))
    padded = power_of_two(n, 32)
    args = [
        np.concatenate([a, np.repeat(a[-1:], padded - n, axis=0)]).astype(np.float64)
        for a in arrays
    ]
    with jax.enable_x64(True):
        # cut on the host: slicing the device array would compile one slice per length
        return np.array(np.asarray(_jit_apply(fn, *[jnp.asarray(a) for a in args]))[:n],
                        dtype=np.float64)


def _matrices_to_continuous_expmaps(matrices):
    from ._rotations import make_expmap_continuous, matrix_to_expmap

    return make_expmap_continuous(matrix_to_expmap(matrices))


def matrices_to_continuous_expmaps(matrices: np.ndarray) -> np.ndarray:
    """Rotation matrices `(frames, ..., 3, 3)` to exp maps `(frames, ..., 3)`, continuous."""
    return on_frames(_matrices_to_continuous_expmaps, np.asarray(matrices, np.float64))


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint tree: names, parent indices (-1 for the root) and bone offsets in metres.

    Joints are in topological order (every parent before its children), as in a BVH file.
    ``offsets[j]`` is joint j's position in its parent's frame at rest. End Sites (leaf markers
    without rotations, e.g. toe tips) are kept as ``end_site_parents`` / ``end_site_offsets`` so
    that a file can be written back and foot heights measured at the toe tip.

    ``source_frames[j]`` (`(joints, 3, 3)`, identity for a skeleton read from a file) is the
    rotation ``C_j`` from this skeleton's frame of joint ``j`` to the frame the source rig gave
    that joint. A skeleton re-expressed in other joint frames (see
    :func:`jaxgait.internal.change_frames`) keeps every world position; its local rotations are
    ``R'_j = C_p^T R_j C_j`` and its offsets ``C_p^T o_j`` (``p`` the parent, ``C_p = I`` above the
    root), so the source rig's are ``R_j = C_p R'_j C_j^T`` and ``o_j = C_p o'_j``
    (:func:`jaxgait.internal.to_source`).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_site_parents: tuple[int, ...] = ()
    end_site_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    source_frames: np.ndarray | None = None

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
        frames = (np.broadcast_to(np.eye(3), (n, 3, 3)) if self.source_frames is None
                  else self.source_frames)
        frames = np.array(frames, dtype=np.float64)
        if frames.shape != (n, 3, 3):
            raise ShapeError(f"source_frames must be ({n}, 3, 3), got {frames.shape}")
        object.__setattr__(self, "source_frames", frames)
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

    @property
    def is_source(self) -> bool:
        """True when the joint frames are the source rig's (``source_frames`` all identity)."""
        return bool(np.allclose(self.source_frames, np.eye(3), atol=1e-12))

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
            and np.array_equal(self.source_frames, other.source_frames)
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
    length_scale: float | None = None
    """Metres per length unit of the source file (``None``: the unit named by ``length_unit``)."""
    up_axis: str = "y"
    """The source file's up axis (``"z"`` for a Z-up file, see :func:`jaxgait.read_bvh`); the
    data is always Y-up, and :func:`jaxgait.write_bvh` can write it back in this axis."""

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
        from ._kinematics import world_transforms_numpy

        return world_transforms_numpy(self.skeleton, self.root_positions, self.rotations)[1]

    def slice(self, start: int, stop: int) -> Motion:
        """Frames ``start:stop`` as a new Motion."""
        return Motion(
            self.skeleton, self.fps, self.root_positions[start:stop], self.rotations[start:stop],
            self.length_unit, self.length_scale, self.up_axis,
        )

    def resample(self, fps: float) -> Motion:
        """The motion at another frame rate, over the same time span.

        Frame ``k`` of the result is at time ``k / fps``, i.e. at ``u = k f0 / fps`` in frames
        of this motion (``f0`` its frame rate), for every ``u <= frames - 1``. With
        ``i = floor(u)`` and ``w = u - i``, the root position is interpolated linearly and every
        joint's rotation by spherical linear interpolation of unit quaternions,
        ``q = slerp(q_i, q_{i+1}; w)`` (the shorter arc), then back to continuous exponential
        maps. Integer ratios (60 -> 30 fps) keep every other frame exactly.

        **Arguments:**

        - `fps`: the new frame rate (positive).

        **Returns:** a new :class:`Motion` with the same skeleton and units.

        ```python
        motion_24 = jaxgait.read_bvh("walk.bvh").resample(24)   # a 30 fps take at 24 fps
        ```
        """
        fps = float(fps)
        if not (np.isfinite(fps) and fps > 0):
            raise ShapeError(f"resample: fps must be a positive number, got {fps!r}")
        n = self.n_frames
        if n == 0 or abs(fps - self.fps) <= 1e-9 * self.fps:
            return Motion(self.skeleton, fps, self.root_positions, self.rotations,
                          self.length_unit, self.length_scale, self.up_axis)
        ratio = self.fps / fps
        count = int(np.floor((n - 1) / ratio + 1e-9)) + 1
        u = np.arange(count) * ratio
        i = np.minimum(np.floor(u + 1e-9).astype(int), n - 1)
        w = np.clip(u - i, 0.0, 1.0)
        w = np.where(w < 1e-9, 0.0, w)
        j = np.minimum(i + 1, n - 1)
        root = (1 - w)[:, None] * self.root_positions[i] + w[:, None] * self.root_positions[j]
        from ._rotations import expmap_to_quaternion, quaternion_to_matrix

        q0 = on_frames(expmap_to_quaternion, self.rotations[i])
        q1 = on_frames(expmap_to_quaternion, self.rotations[j])
        dot = np.sum(q0 * q1, axis=-1, keepdims=True)
        q1 = np.where(dot < 0, -q1, q1)
        dot = np.abs(dot)
        angle = np.arccos(np.clip(dot, -1.0, 1.0))
        sin = np.sin(angle)
        ww = w[:, None, None]
        small = sin < 1e-9  # (nearly) the same rotation: linear blend, renormalised
        a = np.where(small, 1 - ww, np.sin((1 - ww) * angle) / np.where(small, 1.0, sin))
        b = np.where(small, ww, np.sin(ww * angle) / np.where(small, 1.0, sin))
        q = a * q0 + b * q1
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        rotations = matrices_to_continuous_expmaps(on_frames(quaternion_to_matrix, q))
        return Motion(self.skeleton, fps, root, rotations, self.length_unit, self.length_scale,
                      self.up_axis)

    def select_joints(self, names, *, max_position_error: float = 1e-6) -> Motion:
        """Keep only the joints ``names`` (in skeleton order), with their world positions.

        Each kept joint ``k`` gets as parent its nearest kept ancestor ``a`` (the topmost kept
        joint becomes the root). Its new local rotation is ``R_w[a]^T R_w[k]``, i.e. the
        rotations of the dropped joints between ``a`` and ``k`` composed with ``k``'s own, so
        kept joints keep their world rotations exactly. Its new offset is
        ``mean_t R_w[a]^T (p_w[k] - p_w[a])``. That vector is constant over time (and the world
        positions preserved exactly) unless a dropped joint between ``a`` and ``k`` rotates
        while ``k`` is away from it; a single fixed offset cannot represent that, so the
        deviation ``max_t |R_w[a]^T (p_w[k] - p_w[a]) - offset|`` is checked against
        ``max_position_error`` (metres) and a :class:`jaxgait.ConfigurationError` names the
        joint when it is larger (raise the bound to accept the approximation, or keep the
        intermediate joint). End Sites of kept joints are kept; those of dropped joints go.

        **Arguments:**

        - `names`: joint names to keep (any order; the skeleton's order is kept).
        - `max_position_error`: metres; largest tolerated change of a kept joint's position.

        **Returns:** a new :class:`Motion` with `rotations` `(frames, len(names), 3)`.

        ```python
        legs = motion.select_joints(["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot"])
        ```
        """
        from ..errors import ConfigurationError
        from ._kinematics import world_transforms_numpy

        skel = self.skeleton
        if isinstance(names, str):
            names = [names]
        wanted = {skel.index(n) for n in names}
        keep = [j for j in range(skel.n_joints) if j in wanted]
        rot_w, pos_w = world_transforms_numpy(skel, self.root_positions, self.rotations)

        def kept_ancestor(j):
            p = skel.parents[j]
            while p >= 0 and p not in wanted:
                p = skel.parents[p]
            return p

        anc = {k: kept_ancestor(k) for k in keep}
        roots = [k for k in keep if anc[k] < 0]
        if len(roots) != 1:
            raise ConfigurationError(
                f"the kept joints must form one tree; {[skel.names[k] for k in roots]} have no "
                "kept ancestor. Keep a common ancestor of them (e.g. the root)."
            )
        new = {old: i for i, old in enumerate(keep)}
        parents, offsets, local = [], [], []
        for k in keep:
            a = anc[k]
            if a < 0:
                parents.append(-1)
                offsets.append(skel.offsets[k])
                local.append(rot_w[:, k])
                continue
            parents.append(new[a])
            ra_t = np.swapaxes(rot_w[:, a], -1, -2)
            rel = np.einsum("tab,tb->ta", ra_t, pos_w[:, k] - pos_w[:, a])
            off = rel.mean(axis=0) if self.n_frames else skel.offsets[k]
            if self.n_frames:
                err = float(np.max(np.linalg.norm(rel - off, axis=-1)))
                if err > max_position_error:
                    raise ConfigurationError(
                        f"dropping the joints between {skel.names[a]!r} and {skel.names[k]!r} "
                        f"moves {skel.names[k]!r} by up to {err:.3g} m (a dropped joint "
                        "rotates and no fixed offset reproduces that); keep the intermediate "
                        f"joint or pass max_position_error >= {err:.3g}"
                    )
            offsets.append(off)
            local.append(ra_t @ rot_w[:, k])
        es = [(new[p], o) for p, o in zip(skel.end_site_parents, skel.end_site_offsets) if p in new]
        skeleton = Skeleton(
            names=tuple(skel.names[k] for k in keep),
            parents=tuple(parents),
            offsets=np.array(offsets, dtype=np.float64).reshape(-1, 3),
            end_site_parents=tuple(p for p, _ in es),
            end_site_offsets=np.array([o for _, o in es], dtype=np.float64).reshape(-1, 3),
            source_frames=skel.source_frames[keep],
        )
        local = np.stack(local, axis=1)
        root_positions = pos_w[:, roots[0]]
        rotations = matrices_to_continuous_expmaps(local)
        return Motion(skeleton, self.fps, root_positions, rotations, self.length_unit,
                      self.length_scale, self.up_axis)

    def __repr__(self) -> str:
        return (
            f"Motion({self.n_frames} frames at {self.fps:g} fps, {self.duration:.2f} s, "
            f"{self.skeleton.n_joints} joints)"
        )


def normalize_heading(motion: Motion) -> Motion:
    """Rotate a take about the vertical (Y) axis to walk along +Z, starting at the origin.

    With ``d`` the horizontal displacement of the root from the first to the last frame and
    ``psi = atan2(d_x, d_z)`` its heading, every frame is rotated by ``R = R_Y(-psi)``:
    ``p'(t) = R (p(t) - p_h(0))`` with ``p_h(0) = (p_x(0), 0, p_z(0))`` (the height is kept)
    and root rotation ``R'(t) = R R(t)``; other joints' local rotations are unchanged, so
    every world position is rotated by ``R`` about the start point. A take whose root moves
    less than 1 mm horizontally is only translated.

    **Arguments:**

    - `motion`: a :class:`Motion` (Y up, metres).

    **Returns:** the rotated :class:`Motion` (same skeleton, `root_positions` `(frames, 3)`,
    `rotations` `(frames, joints, 3)`), root rotation exp maps made continuous again.

    ```python
    motion = jaxgait.normalize_heading(jaxgait.read_bvh("walk.bvh"))
    motion.root_positions[-1]   # ~ (0, h, distance walked)
    ```
    """
    root = motion.root_positions
    if motion.n_frames == 0:
        return motion
    d = root[-1] - root[0]
    start = np.array([root[0, 0], 0.0, root[0, 2]])
    if np.hypot(d[0], d[2]) < 1e-3:
        rot = np.eye(3)
    else:
        psi = np.arctan2(d[0], d[2])
        c, s = np.cos(-psi), np.sin(-psi)
        rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    new_root = (root - start) @ rot.T
    root_joints = [j for j, p in enumerate(motion.skeleton.parents) if p < 0]
    rotations = motion.rotations.copy()
    m = expmap_to_matrix_numpy(rotations[:, root_joints])
    rotations[:, root_joints] = matrices_to_continuous_expmaps(rot @ m)
    return Motion(motion.skeleton, motion.fps, new_root, rotations, motion.length_unit,
                  motion.length_scale, motion.up_axis)
