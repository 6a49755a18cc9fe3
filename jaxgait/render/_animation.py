"""Stick-figure animations of a Motion: frames as pixels, written as GIF (always) or MP4.

:func:`render_frames` builds one matplotlib Agg figure, then for every frame only moves the
artists (bones, head, the root trail, the feet in contact, footprints, the clock) and the
camera window, draws, and copies the pixel buffer: no figure is rebuilt per frame.
:func:`save_animation` writes the frames with imageio (Pillow for GIF; imageio-ffmpeg or PyAV
for MP4, when installed).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np

try:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle
    from matplotlib.transforms import Affine2D
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "jaxgait.render needs matplotlib (and imageio for animations): install the extra with "
        "`pip install 'jaxgait[render]'`."
    ) from err

from .._types import View
from ..errors import ConfigurationError
from ..io._atomic import atomic_path
from ._figures import checked_folder
from ._stick import (
    AXIS_NAMES,
    CENTRE_COLOR,
    GROUND_COLOR,
    LEFT,
    RIGHT,
    SIDE_COLORS,
    TRAJECTORY_COLOR,
    bone_order,
    contact_runs,
    footprints,
    frame_indices,
    legend_handles,
    resolve_contacts,
    stick_figure,
    style_axes,
    view_angles,
)

__all__ = ["render_frames", "save_animation", "mp4_writer"]

_DPI = 100
# margins in pixels: left, right, bottom, top
_MARGINS = (64, 12, 38, 40)
ANIMATION_FORMATS = (".gif", ".mp4")


def render_frames(
    motion,
    *,
    view: View = "side",
    every: int = 1,
    contacts=None,
    size: tuple[int, int] = (640, 360),
    follow: bool | None = None,
    title: str | None = None,
    linewidth: float = 2.2,
) -> np.ndarray:
    """Draw a motion as a stick-figure animation and return its frames as pixels.

    Every output frame shows the pose at one frame of the motion (every `every`-th), the ground
    line, the root's path so far (solid green; the whole path faint dashed), footprints of the
    stance phases that have begun (bars on the ground) and white dots on the feet in contact,
    and the time. The scale is equal on both axes; with ``follow`` the camera tracks the root
    along the walking direction (the x-axis ticks move with the ground).

    **Arguments:**

    - `motion`: a :class:`jaxgait.Motion` (metres, Y up, walking along +Z).
    - `view`: ``"side"``, ``"front"`` or ``"top"`` (as in :func:`jaxgait.render.render_strip`).
    - `every`: draw every `every`-th frame of the motion (subsampling makes long takes fast).
    - `contacts`: `(frames, 2)` bool [left, right]; ``None`` uses ``jaxgait.foot_contacts``
      when available, ``False`` shows none.
    - `size`: ``(width, height)`` in pixels (rounded up to even numbers, as video codecs want).
    - `follow`: track the root; by default whenever the walk is longer than the window
      (side and top views).
    - `title`: text in the top-left corner (a description of the motion by default).
    - `linewidth`: stick line width in points.

    **Returns:** `(frames, H, W, 3)` uint8 RGB, ``frames = ceil(motion.n_frames / every)``.

    ```python
    frames = render_frames(walk, every=2)
    ```
    """
    stick = stick_figure(motion)
    idx = frame_indices(stick.n_frames, every)
    c = resolve_contacts(motion, contacts)
    h, v, _, _ = view_angles(view)
    width, height = (int(s) + int(s) % 2 for s in size)
    if width < 160 or height < 120:
        raise ConfigurationError(f"size must be at least (160, 120) pixels, got {size}")
    ml, mr, mb, mt = _MARGINS
    axes_w, axes_h = width - ml - mr, height - mb - mt

    pts2 = stick.points[..., [h, v]]  # (T, P, 2)
    traj = stick.trajectory[:, [h, v]]
    lo, hi = pts2.reshape(-1, 2).min(0), pts2.reshape(-1, 2).max(0)
    if stick.head is not None:
        hp = stick.head[:, [h, v]]
        lo = np.minimum(lo, hp.min(0) - stick.head_radius)
        hi = np.maximum(hi, hp.max(0) + stick.head_radius)
    if view != "top":
        lo[1] = min(lo[1], stick.ground)
    y0, y1 = lo[1] - 0.1, hi[1] + 0.15
    if y1 - y0 < 1.2:  # a top view: show some room around the walker
        mid = 0.5 * (y0 + y1)
        y0, y1 = mid - 0.6, mid + 0.6
    window = (y1 - y0) * axes_w / axes_h  # metres across, for an equal scale
    if follow is None:
        follow = view != "front" and (hi[0] - lo[0]) > window * 0.9
    if follow:  # room under the ground for the travelling metre marks
        y0 -= 0.12 * (y1 - y0)
        window = (y1 - y0) * axes_w / axes_h
    if not follow and (hi[0] - lo[0]) + 0.3 > window:  # fit everything: widen and heighten
        window = (hi[0] - lo[0]) + 0.3
        extra = window * axes_h / axes_w - (y1 - y0)
        y0, y1 = y0 - extra / 2, y1 + extra / 2
    centre = 0.5 * (lo[0] + hi[0])

    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((ml / width, mb / height, axes_w / width, axes_h / height))
    style_axes(ax, view)
    ax.set_ylim(y0, y1)
    ax.set_xlim(-window / 2, window / 2) if follow else ax.set_xlim(
        centre - window / 2, centre + window / 2
    )
    # World-coordinate artists are drawn through a camera translation (updated per frame);
    # the static background (axes, labels, legend, ground line) is drawn once and restored.
    camera = Affine2D()
    world = camera + ax.transData
    moving = []

    def add(artist):
        artist.set_transform(world)
        artist.set_animated(True)
        moving.append(artist)
        return artist

    if view != "top":
        ax.axhline(stick.ground, color=GROUND_COLOR, lw=1.5, zorder=1)
    if follow:  # the x ticks travel with the ground: marks every 0.5 m, labels every metre
        ax.grid(False, axis="x")
        ax.tick_params(axis="x", bottom=False, labelbottom=False)
        ax.spines["bottom"].set_visible(False)
        ax.set_xlabel(f"{AXIS_NAMES[h]} (m), the camera follows the walker")
        base = stick.ground if view != "top" else y0 + 0.13 * (y1 - y0)
        marks = np.arange(np.floor(lo[0] * 2) / 2 - 1.0, hi[0] + 1.0, 0.5)
        tall = np.isclose(marks % 1.0, 0.0)
        tick_h = 0.025 * (y1 - y0)
        ticks = LineCollection([[(m, base), (m, base - tick_h * (2 if t else 1))]
                                for m, t in zip(marks, tall)], colors=GROUND_COLOR, lw=1,
                               zorder=1)
        ax.add_collection(ticks)
        add(ticks)
        labels = [(m, add(ax.text(m, base - 2.6 * tick_h, f"{m:g}", ha="center", va="top",
                                  fontsize=7, color="0.35", clip_on=True)))
                  for m in marks[tall]]
    else:
        labels = []
    add(ax.plot(traj[:, 0], traj[:, 1], color=TRAJECTORY_COLOR, lw=1.0, ls="--", alpha=0.45,
                zorder=2)[0])
    (trail,) = ax.plot([], [], color=TRAJECTORY_COLOR, lw=1.8, zorder=2)
    add(trail)

    order = bone_order(stick, view)
    bones = stick.bones[order]
    bone_lines = add(LineCollection(np.zeros((len(bones), 2, 2)),
                                    colors=[SIDE_COLORS[s] for s in stick.bone_side[order]],
                                    linewidths=linewidth, capstyle="round", zorder=3))
    ax.add_collection(bone_lines)
    head = None
    if stick.head is not None:
        head = Circle((0.0, 0.0), stick.head_radius, edgecolor=CENTRE_COLOR, lw=linewidth,
                      facecolor="white" if view != "top" else "none", zorder=4)
        ax.add_patch(head)
        add(head)

    foot_markers, prints, feet2 = [], None, None
    if c is not None:
        feet2 = stick.foot_points()[..., [h, v]]
        runs = contact_runs(c)
        print_segs, print_cols = [], []
        for side, (x0, x1, y) in footprints(stick, c, view):
            print_segs.append([(x0, y), (x1, y)])
            print_cols.append(SIDE_COLORS[side])
        run_start = np.array([a for _, a, _ in runs], dtype=int)
        prints = add(LineCollection([], linewidths=6, alpha=0.45, capstyle="butt", zorder=1))
        ax.add_collection(prints)
        for side in (LEFT, RIGHT):
            (m,) = ax.plot([], [], ls="none", marker="o", ms=6, mfc="white",
                           mec=SIDE_COLORS[side], mew=1.8, zorder=5)
            foot_markers.append(add(m))

    if title is None:
        title = f"{motion.n_frames} frames at {motion.fps:g} fps, {view} view"
    fig.text(ml / width, 1 - 6 / height, title, ha="left", va="top", fontsize=9)
    clock = fig.text(1 - mr / width, 1 - 6 / height, "", ha="right", va="top", fontsize=9,
                     family="monospace", animated=True)
    ax.legend(handles=legend_handles(c is not None), loc="lower left", bbox_to_anchor=(0, 1),
              ncol=4, frameon=False, fontsize=7, handlelength=1.4, borderaxespad=0.1,
              columnspacing=1.0)
    moving.sort(key=lambda a: a.get_zorder())
    label_ids = {id(text) for _, text in labels}

    canvas.draw()  # everything static, once
    background = canvas.copy_from_bbox(fig.bbox)
    out = np.empty((len(idx), height, width, 3), dtype=np.uint8)
    pixels = np.asarray(canvas.buffer_rgba())  # a view of the Agg buffer
    for k, t in enumerate(idx):
        cam = traj[t, 0] if follow else 0.0
        camera.clear().translate(-cam, 0.0)
        bone_lines.set_segments(pts2[t][bones])
        if head is not None:
            head.set_center(tuple(stick.head[t, [h, v]]))
        trail.set_data(traj[: t + 1, 0], traj[: t + 1, 1])
        if c is not None:
            begun = np.flatnonzero(run_start <= t)
            prints.set_segments([print_segs[i] for i in begun])
            prints.set_color([print_cols[i] for i in begun])
            for side in (LEFT, RIGHT):
                if c[t, side]:
                    foot_markers[side].set_data([feet2[t, side, 0]], [feet2[t, side, 1]])
                else:
                    foot_markers[side].set_data([], [])
        canvas.restore_region(background)
        for artist in moving:
            if id(artist) not in label_ids:
                ax.draw_artist(artist)
        for m, text in labels:  # only the metre labels inside the window
            if abs(m - cam) < window / 2 - 0.05:
                ax.draw_artist(text)
        clock.set_text(f"t = {t / stick.fps:5.2f} s  frame {t:4d}")
        fig.draw_artist(clock)
        out[k] = pixels[..., :3]
    return out


# colours every frame uses, kept exact in the GIF palette
_KEY_COLOURS = ("#FFFFFF", "#000000", CENTRE_COLOR, GROUND_COLOR, TRAJECTORY_COLOR,
                *SIDE_COLORS[:2])


def _palette_lut(colours: np.ndarray, exact: int) -> np.ndarray:
    """A `(64, 64, 64)` map from 6-bit RGB cells to the nearest palette entry; the cells of the
    first ``exact`` colours map to those colours, so that they come out unchanged."""
    centres = (np.arange(64) * 4 + 1.5).astype(np.float32)
    pal = colours.astype(np.float32)
    lut = np.empty((64, 64, 64), dtype=np.uint8)
    g, b = np.meshgrid(centres, centres, indexing="ij")
    gb = np.stack([g.ravel(), b.ravel()], axis=1)  # (4096, 2)
    for r in range(64):  # one red slice at a time keeps memory small
        d = (centres[r] - pal[None, :, 0]) ** 2 + ((gb[:, None, :] - pal[None, :, 1:]) ** 2).sum(-1)
        lut[r] = np.argmin(d, axis=1).reshape(64, 64)
    for k in range(exact):
        r, g_, b_ = (colours[k] >> 2).tolist()
        lut[r, g_, b_] = k
    return lut


def write_gif(path, frames: np.ndarray, *, duration_ms: int) -> None:
    """Write `(frames, H, W, 3)` uint8 frames as a looping GIF with ONE shared palette.

    The palette is the drawing's own colours (kept exact) plus a median cut of a sample of
    frames (the antialiased blends); every frame is mapped onto it through a 6-bit lookup
    table, without dithering. About ten times faster than a palette per frame, and colours do
    not flicker from frame to frame.
    """
    from PIL import Image

    sample = frames[:: max(1, len(frames) // 8)]
    cut = Image.fromarray(np.concatenate(list(sample), axis=0)).quantize(
        colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
    )
    cut_rgb = np.asarray(cut.getpalette()[: 3 * 128], dtype=np.uint8).reshape(-1, 3)
    keys = np.array([[int(c[i : i + 2], 16) for i in (1, 3, 5)] for c in _KEY_COLOURS],
                    dtype=np.uint8)
    colours = np.concatenate([keys, cut_rgb])[:256]
    lut = _palette_lut(colours, exact=len(keys)).ravel()
    flat_palette = colours.ravel().tolist() + [0] * (768 - colours.size)
    images = []
    for f in frames:
        q = (f >> 2).astype(np.uint32)
        cell = (q[..., 0] << 12) | (q[..., 1] << 6) | q[..., 2]
        im = Image.fromarray(np.take(lut, cell), mode="P")
        im.putpalette(flat_palette)
        images.append(im)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=duration_ms, loop=0, optimize=False)


def mp4_writer() -> str | None:
    """The MP4 writer imageio can use here: ``"FFMPEG"`` (imageio-ffmpeg), ``"pyav"``, or None."""
    if importlib.util.find_spec("imageio_ffmpeg") is not None:
        return "FFMPEG"
    if importlib.util.find_spec("av") is not None:
        return "pyav"
    return None


def save_animation(
    path: str | os.PathLike, motion, *, fps: float | None = None, every: int = 1, **kwargs
) -> Path:
    """Render a motion with :func:`render_frames` and write it as an animated GIF or an MP4.

    The format follows the extension: ``.gif`` always works (Pillow, loops forever); ``.mp4``
    needs an ffmpeg writer for imageio (``pip install imageio-ffmpeg``, or PyAV) and raises a
    :class:`jaxgait.ConfigurationError` saying so, before rendering anything, when none is
    installed. The file is written atomically.

    **Arguments:**

    - `path`: ``*.gif`` or ``*.mp4`` (its folder must exist).
    - `motion`: a :class:`jaxgait.Motion`.
    - `fps`: playback rate; real time by default (``motion.fps / every``).
    - `every`: draw every `every`-th frame.
    - `**kwargs`: the other arguments of :func:`render_frames` (view, contacts, size, ...).

    **Returns:** the path written.

    ```python
    save_animation("walk.gif", walk, every=2)
    ```
    """
    path = checked_folder(path)
    ext = path.suffix.lower()
    if ext not in ANIMATION_FORMATS:
        raise ConfigurationError(
            f"{path}: animations are written as {' or '.join(ANIMATION_FORMATS)}; "
            f"got {ext or 'no extension'}"
        )
    writer = mp4_writer() if ext == ".mp4" else "pillow"
    if writer is None:
        raise ConfigurationError(
            f"cannot write {path}: MP4 needs an ffmpeg writer for imageio, and neither "
            "imageio-ffmpeg nor PyAV is installed. Install one (`pip install imageio-ffmpeg`) "
            "or save a .gif instead."
        )
    rate = float(fps) if fps is not None else motion.fps / int(every)
    if not rate > 0:
        raise ConfigurationError(f"fps must be positive, got {fps}")
    frames = render_frames(motion, every=every, **kwargs)
    import imageio.v3 as iio

    with atomic_path(path) as tmp:
        if writer == "pillow":
            # GIF delays are whole centiseconds: the nearest one to 1/rate
            write_gif(tmp, frames, duration_ms=10 * max(1, round(100 / rate)))
        elif writer == "FFMPEG":
            iio.imwrite(tmp, frames, extension=".mp4", plugin="FFMPEG", fps=rate,
                        codec="libx264", macro_block_size=2)
        else:
            iio.imwrite(tmp, frames, extension=".mp4", plugin="pyav", codec="libx264",
                        fps=max(1, round(rate)))
    return path
