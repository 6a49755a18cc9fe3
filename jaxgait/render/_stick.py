"""Stick figures of a Motion: the paper's Fig. 3 strips (poses every few frames side by side).

The pipeline is pure: :func:`stick_figure` turns a :class:`jaxgait.Motion` into world points
(joints by forward kinematics, then End Sites) and bones; a view projects them onto the
picture plane; :func:`render_strip` draws with matplotlib's Agg canvas and returns the pixels;
:func:`save_strip` only writes them. Left limbs are blue, right limbs vermillion (a colour-blind
safe pair), the trunk and head dark grey.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

try:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "jaxgait.render needs matplotlib (and imageio for animations): install the extra with "
        "`pip install 'jaxgait[render]'`."
    ) from err

from .._buckets import power_of_two
from .._types import FORWARD_AXIS, UP_AXIS, View
from ..errors import ConfigurationError, JaxgaitError, ShapeError
from ..io._atomic import atomic_path
from ..motion._feet import side_of
from ._figures import checked_folder

__all__ = [
    "StickFigure",
    "stick_figure",
    "limb_side",
    "render_strip",
    "save_strip",
    "plot_strips",
    "LEFT_COLOR",
    "RIGHT_COLOR",
    "CENTRE_COLOR",
]

LEFT_COLOR = "#0072B2"
RIGHT_COLOR = "#D55E00"
CENTRE_COLOR = "#3C3C3C"
TRAJECTORY_COLOR = "#2CA02C"
GROUND_COLOR = "#8C8C8C"
SIDE_COLORS = (LEFT_COLOR, RIGHT_COLOR, CENTRE_COLOR)
LEFT, RIGHT, CENTRE = 0, 1, 2

# view name -> (horizontal world axis, vertical world axis, depth axis, depth sign).
# Points farther from the viewer have larger sign * coordinate and are drawn first.
# side: the viewer stands on the walker's right (-X), +Z to the right, +Y up.
# front: the viewer stands ahead of the walker (+Z) facing it, +X (walker's left) to the right.
# top: the viewer looks down (-Y), +Z to the right, +X (walker's left) up.
VIEWS: dict[str, tuple[int, int, int, float]] = {
    "side": (FORWARD_AXIS, UP_AXIS, 0, 1.0),
    "front": (0, UP_AXIS, FORWARD_AXIS, -1.0),
    "top": (FORWARD_AXIS, 0, UP_AXIS, -1.0),
}
AXIS_NAMES = ("x", "y", "z")

_FOOT = re.compile(r"foot|toe|ankle|heel", re.IGNORECASE)
_HEAD = re.compile(r"head", re.IGNORECASE)


def limb_side(name: str) -> int:
    """0 for a left-side joint, 1 for right, 2 for the trunk, judged from the joint's name.

    The library's one side rule (:func:`jaxgait.motion._feet.side_of`): ``LeftArm`` / ``left_arm``,
    ``Foot_L`` / ``hand.l``, ``LHip`` / ``L_Hip``, ``CC_Base_L_Foot``, ``Bip01 L Thigh``,
    ``lfemur`` and the same for the right side; ``Clavicle`` or ``Pelvis`` are trunk.
    """
    return {"left": LEFT, "right": RIGHT}.get(side_of(name), CENTRE)


@dataclasses.dataclass(frozen=True)
class StickFigure:
    """World geometry of a posed skeleton, ready to project and draw.

    - `points`: `(frames, joints + end_sites, 3)` world positions, metres (joints first).
    - `bones`: `(bones, 2)` indices into points, parent first.
    - `bone_side`: `(bones,)` 0 left, 1 right, 2 trunk (the child's side).
    - `feet`: per side (left, right), the indices of the points that can touch the ground.
    - `head`: `(frames, 3)` centre of the head circle, or ``None`` when no joint is a head.
    - `head_radius`: radius of the head circle, metres.
    - `trajectory`: `(frames, 3)` the root's world trajectory.
    - `ground`: height of the ground plane: the median over frames of the lowest point (the
      stance foot), robust to a toe that dips below the floor for a few frames.
    - `fps`: frames per second of the motion.
    """

    points: np.ndarray
    bones: np.ndarray
    bone_side: np.ndarray
    feet: tuple[np.ndarray, np.ndarray]
    head: np.ndarray | None
    head_radius: float
    trajectory: np.ndarray
    ground: float
    fps: float

    @property
    def n_frames(self) -> int:
        return self.points.shape[0]

    def foot_points(self) -> np.ndarray:
        """`(frames, 2, 3)` the lowest foot point of the left and the right foot per frame."""
        out = np.empty((self.n_frames, 2, 3))
        for side in (LEFT, RIGHT):
            pts = self.points[:, self.feet[side]]  # (T, k, 3)
            low = np.argmin(pts[..., UP_AXIS], axis=1)
            out[:, side] = pts[np.arange(self.n_frames), low]
        return out


def _frame_bucket(n_frames: int) -> int:
    """Pad lengths to powers of two (at least 64) so FK compiles once per bucket, not per take."""
    return power_of_two(n_frames, 64)


@functools.cache
def _jitted_world_transforms():
    import jax

    from ..motion._kinematics import world_transforms

    return jax.jit(world_transforms, static_argnums=0)


def world_points(motion) -> np.ndarray:
    """`(frames, joints + end_sites, 3)` world positions of joints then End Sites (float64).

    The library's forward kinematics (:func:`jaxgait.motion._kinematics.world_transforms`, the same
    recursion as :func:`jaxgait.forward_kinematics`), jitted once per frame-count bucket; End
    Sites are ``p[parent] + R_w[parent] @ offset`` on the host.
    """
    import jax
    import jax.numpy as jnp

    skel = motion.skeleton
    n = motion.n_frames
    pad = _frame_bucket(n) - n
    root = np.concatenate([motion.root_positions, np.repeat(motion.root_positions[-1:], pad, 0)])
    rot = np.concatenate([motion.rotations, np.repeat(motion.rotations[-1:], pad, 0)])
    with jax.enable_x64(True):
        rot_w, pos_w = _jitted_world_transforms()(
            tuple(skel.parents), jnp.asarray(skel.offsets), jnp.asarray(root), jnp.asarray(rot)
        )
        rot_w, pos_w = np.asarray(rot_w)[:n], np.asarray(pos_w)[:n]
    par = np.asarray(skel.end_site_parents, dtype=int)
    ends = pos_w[:, par] + np.einsum("tjab,jb->tja", rot_w[:, par], skel.end_site_offsets)
    return np.concatenate([pos_w, ends], axis=1)


def stick_figure(motion) -> StickFigure:
    """Forward kinematics of a Motion into a :class:`StickFigure` (world points and bones).

    Joints and End Sites come from :func:`world_points` (the library's forward kinematics, in
    float64). Sides come from the joint
    names (:func:`limb_side`); End Sites take their parent's side.

    **Arguments:**

    - `motion`: a :class:`jaxgait.Motion` in metres, Y up.

    **Returns:** a :class:`StickFigure`.

    ```python
    fig = stick_figure(motion)
    fig.points.shape  # (frames, joints + end_sites, 3)
    ```
    """
    skel = motion.skeleton
    if motion.n_frames == 0:
        raise ShapeError("cannot draw a Motion with no frames")
    points = world_points(motion)
    n_joints = skel.n_joints
    joint_side = np.array([limb_side(n) for n in skel.names], dtype=int)
    es_par = np.asarray(skel.end_site_parents, dtype=int)
    point_side = np.concatenate([joint_side, joint_side[es_par]]) if es_par.size else joint_side
    bones = [(p, j) for j, p in enumerate(skel.parents) if p >= 0]
    bones += [(int(p), n_joints + e) for e, p in enumerate(es_par)]
    bones_arr = np.asarray(bones, dtype=int).reshape(-1, 2)
    bone_side = point_side[bones_arr[:, 1]] if bones_arr.size else np.zeros(0, int)

    is_foot_joint = np.array([bool(_FOOT.search(n)) for n in skel.names], dtype=bool)
    is_foot = np.concatenate([is_foot_joint, is_foot_joint[es_par]]) if es_par.size else (
        is_foot_joint
    )
    feet = []
    for side in (LEFT, RIGHT):
        idx = np.flatnonzero(is_foot & (point_side == side))
        if idx.size == 0:  # no foot by name: the side's points (the lowest one is the foot)
            idx = np.flatnonzero(point_side == side)
        if idx.size == 0:  # no sides at all (a toy chain): every point
            idx = np.arange(points.shape[1])
        feet.append(idx)

    head, head_radius = None, 0.0
    heads = [j for j, n in enumerate(skel.names) if _HEAD.search(n)]
    if heads:  # a circle through the head joint and the top of the head
        h = heads[0]
        tops = [n_joints + e for e, p in enumerate(es_par) if p == h]
        if tops:
            head = 0.5 * (points[:, h] + points[:, tops[0]])
            head_radius = 0.5 * float(np.linalg.norm(skel.end_site_offsets[tops[0] - n_joints]))
            keep = bones_arr[:, 1] != tops[0]  # the circle replaces the head-top bone
            bones_arr, bone_side = bones_arr[keep], bone_side[keep]
        else:
            head = points[:, h].copy()
        head_radius = head_radius if head_radius > 0.02 else 0.09

    return StickFigure(
        points=points,
        bones=bones_arr,
        bone_side=bone_side,
        feet=(feet[0], feet[1]),
        head=head,
        head_radius=head_radius,
        trajectory=points[:, 0].copy(),
        ground=float(np.median(points[..., UP_AXIS].min(axis=1))),
        fps=float(motion.fps),
    )


def is_walk(value) -> bool:
    """A :class:`jaxgait.SynthesizedWalk` (its motion, boundaries and steps), by its fields."""
    return all(hasattr(value, a) for a in ("motion", "boundaries", "labels", "steps"))


def resolve_contacts(motion, contacts) -> np.ndarray | None:
    """`(frames, 2)` bool [left, right] contacts to display, or ``None`` to show none.

    ``contacts=None`` takes a :class:`jaxgait.SynthesizedWalk`'s own stance feet (its steps say
    which foot is down; nothing is re-detected), and asks :func:`jaxgait.foot_contacts` for a
    recorded motion (a skeleton it cannot judge, e.g. one without feet, shows no contacts);
    ``False`` shows none; an array is checked and used as it is.
    """
    if contacts is False:
        return None
    if contacts is None and is_walk(motion):
        return np.asarray(motion.steps.contacts, dtype=bool)
    if contacts is None:
        from ..data._steps import foot_contacts

        try:
            return np.asarray(foot_contacts(motion), dtype=bool)
        except JaxgaitError as err:
            warnings.warn(f"foot contacts not shown: {err}", stacklevel=3)
            return None
    c = np.asarray(contacts)
    if c.shape != (motion.n_frames, 2):
        raise ShapeError(
            f"contacts must be (frames, 2) = ({motion.n_frames}, 2) bool [left, right], "
            f"got shape {c.shape}"
        )
    return c.astype(bool)


def contact_runs(contacts: np.ndarray) -> list[tuple[int, int, int]]:
    """``(side, start, stop)`` for every run of consecutive contact frames ``[start, stop)``."""
    runs = []
    for side in (LEFT, RIGHT):
        c = np.concatenate([[False], contacts[:, side], [False]]).astype(int)
        edges = np.flatnonzero(np.diff(c))
        runs += [(side, int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]
    return sorted(runs, key=lambda r: r[1])


def footprints(stick: StickFigure, contacts: np.ndarray, view: str, shift=None):
    """``(side, (x0, x1, y))`` per stance phase: the foot's horizontal extent, heel to toe,
    over the phase, drawn on the ground (side and front views) or at the foot (top view)."""
    h, v, _, _ = view_angles(view)
    shift = np.zeros(stick.n_frames) if shift is None else shift
    out = []
    for side, a, b in contact_runs(contacts):
        pts = stick.points[a:b][:, stick.feet[side]]  # (frames, k, 3)
        xs = pts[..., h] + shift[a:b, None]
        y = stick.ground if view != "top" else float(pts[..., v].mean())
        out.append((side, (float(xs.min()), float(xs.max()), y)))
    return out


def view_angles(view: View) -> tuple[int, int, int, float]:
    try:
        return VIEWS[view]
    except KeyError:
        raise ConfigurationError(f"view must be one of {sorted(VIEWS)}, got {view!r}") from None


def bone_order(stick: StickFigure, view: View) -> np.ndarray:
    """Bones sorted far to near (mean depth over the motion), so near limbs are drawn on top."""
    _, _, d, sign = view_angles(view)
    depth = sign * stick.points[:, :, d].mean(axis=0)
    bone_depth = depth[stick.bones].mean(axis=1)
    return np.argsort(-bone_depth, kind="stable")


def _pose_segments(points2d: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """`(bones, 2, 2)` line segments of one projected pose."""
    return points2d[bones]


def head_circles(centres: np.ndarray, radius: float, linewidth: float, alpha: float,
                 filled: bool = True):
    """Head circles with a dark rim, in data units (they scale with the picture); white-filled
    (hiding what is behind the head), or hollow for the top view, where the body is below."""
    return PatchCollection(
        [Circle((float(x), float(y)), radius) for x, y in centres],
        facecolor="white" if filled else "none", edgecolor=CENTRE_COLOR, linewidths=linewidth,
        alpha=alpha, zorder=4,
    )


def legend_handles(with_contacts: bool) -> list[Line2D]:
    handles = [
        Line2D([], [], color=LEFT_COLOR, lw=2, label="left"),
        Line2D([], [], color=RIGHT_COLOR, lw=2, label="right"),
        Line2D([], [], color=TRAJECTORY_COLOR, lw=1.2, ls="--", label="root path"),
    ]
    if with_contacts:
        handles.append(
            Line2D([], [], color="0.3", lw=0, marker="o", ms=5, mfc="white", label="foot contact")
        )
    return handles


def _draw_strip(
    ax,
    stick: StickFigure,
    contacts: np.ndarray | None,
    *,
    frames: np.ndarray,
    view: str,
    spacing: float,
    linewidth: float,
    alpha: float,
) -> tuple[float, float, float, float]:
    """Draw the strip into ``ax``; returns the data bounds ``(x0, x1, y0, y1)`` it covers."""
    h, v, _, _ = view_angles(view)
    shift = np.zeros((len(frames), 2))
    shift[:, 0] = spacing * np.arange(len(frames))
    pts = stick.points[frames][..., [h, v]] + shift[:, None, :]  # (n, P, 2)
    order = bone_order(stick, view)
    bones = stick.bones[order]
    colors = [SIDE_COLORS[s] for s in stick.bone_side[order]]
    segs = pts[:, bones].reshape(-1, 2, 2)  # pose-major: later poses over earlier ones
    lc = LineCollection(segs, colors=colors * len(frames), linewidths=linewidth, alpha=alpha,
                        capstyle="round", joinstyle="round", zorder=3)
    ax.add_collection(lc)
    lo, hi = pts.reshape(-1, 2).min(axis=0), pts.reshape(-1, 2).max(axis=0)
    if stick.head is not None:
        hp = stick.head[frames][:, [h, v]] + shift
        ax.add_collection(head_circles(hp, stick.head_radius, linewidth, alpha,
                                       filled=view != "top"))
        lo = np.minimum(lo, hp.min(axis=0) - stick.head_radius)
        hi = np.maximum(hi, hp.max(axis=0) + stick.head_radius)

    # the path and the footprints follow the spread-out poses (spacing between frames is
    # interpolated linearly)
    t_shift = np.zeros((stick.n_frames, 2))
    t_shift[:, 0] = np.interp(np.arange(stick.n_frames), frames, shift[:, 0])
    traj = stick.trajectory[:, [h, v]] + t_shift
    ax.plot(traj[:, 0], traj[:, 1], color=TRAJECTORY_COLOR, lw=1.2, ls="--", zorder=2)
    lo = np.minimum(lo, traj.min(axis=0))
    hi = np.maximum(hi, traj.max(axis=0))

    if view != "top":
        ax.axhline(stick.ground, color=GROUND_COLOR, lw=1.5, zorder=1)
    if contacts is not None:
        feet = stick.foot_points()  # (T, 2, 3)
        # footprints: every stance phase as a thick bar, heel to toe, on the ground
        for side, (x0, x1, y) in footprints(stick, contacts, view, t_shift[:, 0]):
            ax.plot([x0, x1], [y, y], color=SIDE_COLORS[side], lw=5, alpha=0.45,
                    solid_capstyle="butt", zorder=1)
        # the feet in contact in the drawn poses
        drawn = feet[frames][..., [h, v]] + shift[:, None, :]
        for side in (LEFT, RIGHT):
            p = drawn[contacts[frames, side], side]
            if p.size:
                ax.plot(p[:, 0], p[:, 1], ls="none", marker="o", ms=4.5, mfc="white",
                        mec=SIDE_COLORS[side], mew=1.4, zorder=5)
    lo[1] = min(lo[1], stick.ground)
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def style_axes(ax, view: str) -> None:
    h, v, _, _ = view_angles(view)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{AXIS_NAMES[h]} (m)")
    ax.set_ylabel(f"{AXIS_NAMES[v]} (m)", labelpad=2)
    ax.spines[["top", "right"]].set_visible(False)
    ax.tick_params(labelsize=8)
    ax.grid(True, color="0.93", lw=0.6, zorder=0)


def frame_indices(n_frames: int, every: int) -> np.ndarray:
    every = int(every)
    if every < 1:
        raise ConfigurationError(f"every must be a positive number of frames, got {every}")
    return np.arange(0, n_frames, every)


def figure_pixels(fig: Figure) -> np.ndarray:
    """Render a matplotlib Figure with Agg and return its `(H, W, 3)` uint8 pixels."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


# margins of a strip in pixels: left, right, bottom, top
_MARGINS = (58, 16, 42, 52)
_DPI = 100


def render_strip(
    motion,
    *,
    every: int = 3,
    view: View = "side",
    contacts=None,
    spacing: float = 0.0,
    height: int = 360,
    max_width: int = 4000,
    title: str | None = None,
    linewidth: float = 1.6,
    alpha: float = 0.9,
) -> np.ndarray:
    """Draw a motion as stick figures every few frames side by side (the paper's Fig. 3).

    Each drawn pose is the skeleton at frame ``0, every, 2 every, ...`` at its world position,
    projected by ``view``: ``"side"`` (Z right, Y up, seen from the walker's right), ``"front"``
    (X right, Y up, seen from ahead) or ``"top"`` (Z right, X up). The picture also shows the
    ground line (where the stance foot stands), the root's trajectory (dashed green) and the
    feet in contact (white dots on the poses and stance bars on the ground). The scale is equal
    on both axes: ``height`` pixels fit the figure's height, the width follows the walk.

    **Arguments:**

    - `motion`: a :class:`jaxgait.Motion` (metres, Y up, walking along +Z).
    - `every`: draw every `every`-th frame.
    - `view`: ``"side"``, ``"front"`` or ``"top"``.
    - `contacts`: `(frames, 2)` bool [left, right]; ``None`` uses ``jaxgait.foot_contacts``
      when available, ``False`` shows no contacts.
    - `spacing`: extra metres between consecutive poses (spreads overlapping poses apart;
      useful for the front view).
    - `height`: image height in pixels.
    - `max_width`: the largest image width; a longer walk is drawn at a smaller scale.
    - `title`: a title (a description of the motion by default).
    - `linewidth`, `alpha`: the stick lines.

    **Returns:** `(H, W, 3)` uint8 RGB image with ``H == height``.

    ```python
    image = render_strip(walk.motion.slice(0, 40), every=3)
    ```
    """
    stick = stick_figure(motion)
    frames = frame_indices(stick.n_frames, every)
    c = resolve_contacts(motion, contacts)
    if height < 120:
        raise ConfigurationError(f"height must be at least 120 pixels, got {height}")

    fig = Figure(dpi=_DPI)
    ax = fig.add_axes((0, 0, 1, 1))
    x0, x1, y0, y1 = _draw_strip(ax, stick, c, frames=frames, view=view, spacing=spacing,
                                 linewidth=linewidth, alpha=alpha)
    pad = 0.12
    x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - 0.06, y1 + 0.08
    ml, mr, mb, mt = _MARGINS
    axes_h = height - mb - mt
    scale = axes_h / (y1 - y0)  # pixels per metre
    axes_w = (x1 - x0) * scale
    if axes_w > max_width - ml - mr:  # too long: shrink the scale, centre vertically
        scale = (max_width - ml - mr) / (x1 - x0)
        extra = axes_h / scale - (y1 - y0)
        y0, y1 = y0 - extra / 2, y1 + extra / 2
        axes_w = max_width - ml - mr
    min_w = 420 - ml - mr
    if axes_w < min_w:  # too short for the title: widen the view around the poses
        extra = (min_w - axes_w) / scale
        x0, x1, axes_w = x0 - extra / 2, x1 + extra / 2, min_w
    width = int(round(axes_w)) + ml + mr
    fig.set_size_inches(width / _DPI, height / _DPI)
    ax.set_position((ml / width, mb / height, (width - ml - mr) / width, axes_h / height))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    style_axes(ax, view)
    if title is None:
        title = (f"{motion.n_frames} frames at {motion.fps:g} fps ({motion.duration:.2f} s), "
                 f"every {int(every)} frames, {view} view")
    fig.text(ml / width, 1 - 6 / height, title, ha="left", va="top", fontsize=9)
    ax.legend(handles=legend_handles(c is not None), loc="lower left",
              bbox_to_anchor=(0.0, 1.0), ncol=4, frameon=False, fontsize=8,
              handlelength=1.6, borderaxespad=0.1, columnspacing=1.2)
    image = figure_pixels(fig)
    if image.shape[0] != height:  # pragma: no cover - matplotlib rounding guard
        raise RuntimeError(f"rendered {image.shape} for height {height}")
    return image


def save_strip(path: str | os.PathLike, motion, **kwargs) -> Path:
    """:func:`render_strip`, written atomically to ``path`` (any format imageio writes: png...).

    **Arguments:** `path` (its folder must exist), `motion`, and the keyword arguments of
    :func:`render_strip`.

    **Returns:** the path written.

    ```python
    save_strip("walk.png", walk, every=3)
    ```
    """
    import imageio.v3 as iio

    path = checked_folder(path)
    image = render_strip(motion, **kwargs)
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, image, extension=path.suffix or ".png")
    return path


def plot_strips(
    motions: Sequence,
    *,
    titles: Sequence[str] | None = None,
    every: int = 3,
    view: View = "side",
    contacts: Sequence | None = None,
    spacing: float = 0.3,
    row_height: float = 2.0,
    title: str | None = None,
) -> Figure:
    """Several motions as stacked strips at one common scale (the paper's Fig. 3 layout).

    Each row is :func:`render_strip`'s drawing of one motion (e.g. a synthesized left step at
    interp 0, 0.5, 1 and 2); every row has the same metres per inch, so pose sizes and the
    distances walked compare directly. Each strip starts at its own first root position.

    **Arguments:**

    - `motions`: a sequence of :class:`jaxgait.Motion`.
    - `titles`: one title per row (e.g. ``"interp = 0.5"``).
    - `every`, `view`: as in :func:`render_strip`.
    - `spacing`: extra metres between consecutive poses, 0.3 by default so that the poses of
      one step stand apart as in the paper's figure (0 draws them at their world positions).
    - `contacts`: one `(frames, 2)` bool array (or ``None`` / ``False``) per motion.
    - `row_height`: inches per row.
    - `title`: the figure title.

    **Returns:** a :class:`matplotlib.figure.Figure` with one axes per motion.

    ```python
    walks = [jaxgait.synthesize(jaxgait.interpolate(slow, fast, t), n_steps=4)
             for t in (0.0, 0.5, 1.0)]
    fig = plot_strips(walks, titles=["interp 0", "interp 0.5", "interp 1"])
    ```
    """
    motions = list(motions)
    if not motions:
        raise ConfigurationError("plot_strips needs at least one motion")
    if titles is not None and len(titles) != len(motions):
        raise ShapeError(f"{len(titles)} titles for {len(motions)} motions")
    if contacts is not None and len(contacts) != len(motions):
        raise ShapeError(f"{len(contacts)} contact arrays for {len(motions)} motions")
    h, _, _, _ = view_angles(view)
    sticks = [stick_figure(m) for m in motions]
    cs = [resolve_contacts(m, None if contacts is None else contacts[i])
          for i, m in enumerate(motions)]
    fig = Figure(dpi=_DPI)
    axes, bounds = [], []
    for i, stick in enumerate(sticks):
        # each strip starts at its own first root position
        start = _unit(h) * stick.trajectory[0, h]
        moved = dataclasses.replace(
            stick, points=stick.points - start, trajectory=stick.trajectory - start,
            head=None if stick.head is None else stick.head - start,
        )
        ax = fig.add_axes((0, 0, 1, 1))
        bounds.append(_draw_strip(ax, moved, cs[i], frames=frame_indices(moved.n_frames, every),
                                  view=view, spacing=spacing, linewidth=1.4, alpha=0.9))
        style_axes(ax, view)
        if titles is not None:
            ax.set_title(titles[i], loc="left", fontsize=9, pad=3)
        axes.append(ax)
    b = np.asarray(bounds)
    x0, x1 = b[:, 0].min() - 0.12, b[:, 1].max() + 0.12
    y0, y1 = b[:, 2].min() - 0.06, b[:, 3].max() + 0.08
    # manual layout in inches: every row has the same metres per inch (equal aspect)
    ml, mr, gap, mb = 0.62, 0.15, 0.3, 0.45
    mt = 0.3 + (0.3 if title else 0.0)
    axes_h = row_height - gap
    scale = axes_h / (y1 - y0)
    axes_w = (x1 - x0) * scale
    if axes_w > 16.0 - ml - mr:
        scale = (16.0 - ml - mr) / (x1 - x0)
        extra = axes_h / scale - (y1 - y0)
        y0, y1, axes_w = y0 - extra / 2, y1 + extra / 2, 16.0 - ml - mr
    if axes_w < 4.5:
        extra = (4.5 - axes_w) / scale
        x0, x1, axes_w = x0 - extra / 2, x1 + extra / 2, 4.5
    width = ml + axes_w + mr
    height = mt + len(motions) * row_height + mb
    fig.set_size_inches(width, height)
    for i, ax in enumerate(axes):
        bottom = mb + (len(motions) - 1 - i) * row_height
        ax.set_position((ml / width, bottom / height, axes_w / width, axes_h / height))
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        if i < len(axes) - 1:
            ax.set_xlabel("")
            ax.tick_params(labelbottom=False)
    fig.legend(handles=legend_handles(any(c is not None for c in cs)), loc="upper right",
               bbox_to_anchor=(1 - mr / width, 1 - (0.3 if title else 0.02) / height), ncol=4,
               frameon=False, fontsize=8, handlelength=1.6, columnspacing=1.2)
    if title:
        fig.text(ml / width, 1 - 0.08 / height, title, ha="left", va="top", fontsize=11)
    return fig


def _unit(axis: int) -> np.ndarray:
    e = np.zeros(3)
    e[axis] = 1.0
    return e
