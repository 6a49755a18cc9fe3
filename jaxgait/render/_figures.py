"""Figures of the paper's results: steps compared (Fig. 2) and walking speed against interp.

Every ``plot_*`` function returns a :class:`matplotlib.figure.Figure` built without pyplot (no
global state, any backend), and has a ``save_*`` twin that writes it atomically (temporary file
in the same folder, fsync, ``os.replace``: :func:`jaxgait.io._atomic.atomic_path`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

try:
    from matplotlib.figure import Figure
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "jaxgait.render needs matplotlib (and imageio for animations): install the extra with "
        "`pip install 'jaxgait[render]'`."
    ) from err

from ..errors import ConfigurationError, ShapeError
from ..io._atomic import atomic_path

__all__ = [
    "save_figure",
    "joint_steps",
    "plot_steps_comparison",
    "save_steps_comparison",
    "plot_speed_vs_interp",
    "save_speed_vs_interp",
]

ORIGINAL_COLOR = "0.65"
SYNTHESIZED_COLOR = "black"


def checked_folder(path: str | os.PathLike) -> Path:
    """``path`` as a Path, after checking that its folder exists (a clear error otherwise)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ConfigurationError(
            f"cannot write {path}: the folder {folder} does not exist (create it first)."
        )
    return path


def save_figure(path: str | os.PathLike, figure: Figure, *, dpi: float | None = None) -> Path:
    """Write a matplotlib Figure atomically; the format follows the extension (png, pdf, svg).

    **Arguments:**

    - `path`: the file to write (its folder must exist).
    - `figure`: a :class:`matplotlib.figure.Figure`, e.g. from :func:`plot_speed_vs_interp`.
    - `dpi`: resolution for raster formats (the figure's own by default).

    **Returns:** the path written, as a :class:`pathlib.Path`.

    ```python
    interps = np.array([0.0, 0.5, 1.0])
    speeds = [jaxgait.synthesize(jaxgait.interpolate(slow, fast, t), n_steps=6).speed
              for t in interps]
    save_figure("speed.png", plot_speed_vs_interp(interps, speeds))
    ```
    """
    path = checked_folder(path)
    fmt = path.suffix.lstrip(".").lower()
    if not fmt:
        raise ConfigurationError(f"{path}: give the file an extension (.png, .pdf, .svg)")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format=fmt, dpi=dpi if dpi is not None else "figure")
    return path


# --- steps of a take -------------------------------------------------------------------------


def joint_steps(motion, steps, joint: str | int, *, labels: Sequence[str] = ("left",)):
    """Cut one joint's rotations into steps: the curves of the paper's Figs. 1 and 2.

    Step ``i`` covers frames ``[boundaries[i], boundaries[i+1])`` of the segmentation; only the
    steps whose label is in ``labels`` are kept.

    **Arguments:**

    - `motion`: a :class:`jaxgait.Motion`.
    - `steps`: its step segmentation (``boundaries`` and ``labels``, as from
      ``jaxgait.detect_steps``).
    - `joint`: joint name (e.g. ``"LeftUpLeg"``) or index.
    - `labels`: step models to keep (``jaxgait.STEP_MODELS`` names).

    **Returns:** a list of `(frames, 3)` float arrays (exponential map of the joint), one per
    kept step, in take order.

    ```python
    hips = joint_steps(motion, steps, "LeftUpLeg", labels=("left",))
    ```
    """
    j = motion.skeleton.index(joint) if isinstance(joint, str) else int(joint)
    if not 0 <= j < motion.skeleton.n_joints:
        raise ConfigurationError(
            f"joint index {j} is out of range for a {motion.skeleton.n_joints}-joint skeleton"
        )
    bounds = np.asarray(steps.boundaries, dtype=int)
    keep = set(labels)
    return [
        np.asarray(motion.rotations[bounds[i] : bounds[i + 1], j])
        for i, lab in enumerate(steps.labels)
        if lab in keep
    ]


# --- Fig. 2: original against synthesized steps ---------------------------------------------


def _as_curves(steps, what: str) -> list[np.ndarray]:
    curves = []
    for i, s in enumerate(steps):
        a = np.asarray(s, dtype=float)
        if a.ndim == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[0] == 0:
            raise ShapeError(
                f"{what}[{i}] must be a (frames,) or (frames, channels) array with at least one "
                f"frame, got shape {a.shape}"
            )
        curves.append(a)
    return curves


def plot_steps_comparison(
    original_steps,
    synthesized_steps,
    *,
    channel_names: Sequence[str] | None = None,
    title: str | None = "Original steps (grey) and synthesized steps (black)",
    ylabel: str = "exp. map (rad)",
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Plot recorded steps in grey and synthesized steps in black, channel against frame (Fig. 2).

    Each step is drawn from its own frame 0, so that step durations and amplitudes compare
    directly (the paper's Fig. 2: the left hip's exponential map during left steps).

    **Arguments:**

    - `original_steps`: a sequence of `(frames,)` or `(frames, channels)` arrays (steps may
      differ in length), or a mapping ``{group: steps}`` (e.g. ``{"slow": ..., "fast": ...}``),
      which gives one column per group.
    - `synthesized_steps`: the same structure (a mapping with the same keys when
      `original_steps` is a mapping).
    - `channel_names`: one name per channel (rows of subplots), e.g. ``("x", "y", "z")``.
    - `title`: the figure title (``None`` for none).
    - `ylabel`: the y-axis label of every row.
    - `figsize`: inches; a size that fits the grid by default.

    **Returns:** a :class:`matplotlib.figure.Figure` with a ``channels x groups`` grid of axes;
    each axes holds one line per original step followed by one line per synthesized step.

    ```python
    orig = joint_steps(take.motion, take.steps, "LeftUpLeg")
    synth = joint_steps(walk.motion, walk.steps, "LeftUpLeg")
    plot_steps_comparison(orig, synth, channel_names=("x", "y", "z"))
    ```
    """
    if isinstance(original_steps, Mapping):
        if not isinstance(synthesized_steps, Mapping) or set(synthesized_steps) != set(
            original_steps
        ):
            raise ConfigurationError(
                "when original_steps is a mapping {group: steps}, synthesized_steps must be a "
                f"mapping with the same keys; got {list(original_steps)} and "
                f"{list(synthesized_steps) if isinstance(synthesized_steps, Mapping) else '?'}"
            )
        groups = list(original_steps)
        pairs = [(original_steps[g], synthesized_steps[g]) for g in groups]
    else:
        groups = [None]
        pairs = [(original_steps, synthesized_steps)]

    curves = [
        (_as_curves(o, "original_steps"), _as_curves(s, "synthesized_steps")) for o, s in pairs
    ]
    widths = {c.shape[1] for orig, synth in curves for c in (*orig, *synth)}
    if not widths:
        raise ConfigurationError("plot_steps_comparison needs at least one step to draw")
    if len(widths) != 1:
        raise ShapeError(f"all steps must have the same number of channels, got {sorted(widths)}")
    n_channels = widths.pop()
    if channel_names is not None and len(channel_names) != n_channels:
        raise ShapeError(f"{len(channel_names)} channel_names for {n_channels} channels")

    n_cols = len(groups)
    if figsize is None:
        figsize = (3.6 * n_cols + 0.8, 2.1 * n_channels + 0.9)
    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(n_channels, n_cols, squeeze=False, sharex="col", sharey="row")
    for col, (group, (orig, synth)) in enumerate(zip(groups, curves)):
        for row in range(n_channels):
            ax = axes[row, col]
            for k, c in enumerate(orig):
                ax.plot(c[:, row], color=ORIGINAL_COLOR, lw=1.2,
                        label="original" if k == 0 else None)
            for k, c in enumerate(synth):
                ax.plot(c[:, row], color=SYNTHESIZED_COLOR, lw=1.4,
                        label="synthesized" if k == 0 else None)
            ax.grid(True, color="0.92", lw=0.6)
            ax.spines[["top", "right"]].set_visible(False)
            if col == 0:
                name = channel_names[row] if channel_names is not None else None
                ax.set_ylabel(f"{name}: {ylabel}" if name else ylabel)
            if row == 0 and group is not None:
                ax.set_title(str(group))
            if row == n_channels - 1:
                ax.set_xlabel("frame in step")
    axes[0, -1].legend(loc="best", frameon=False, fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def save_steps_comparison(path, original_steps, synthesized_steps, *, dpi=150, **kwargs) -> Path:
    """:func:`plot_steps_comparison`, written atomically to ``path`` (png, pdf, svg)."""
    return save_figure(path, plot_steps_comparison(original_steps, synthesized_steps, **kwargs),
                       dpi=dpi)


# --- speed against interp -------------------------------------------------------------------


def plot_speed_vs_interp(
    interps,
    speeds,
    *,
    labels: Sequence[str] | None = None,
    title: str | None = "Walking speed against interpolation factor",
    figsize: tuple[float, float] = (5.5, 3.8),
) -> Figure:
    """Plot measured walking speed against the interpolation factor (paper Section 6).

    ``interp = 0`` and ``interp = 1`` are the two recorded speed models (e.g. slow and fast);
    the band between them is shaded: inside it the models are interpolated, outside they are
    extrapolated (``pdf = pdf_0 + interp * (pdf_1 - pdf_0)``).

    **Arguments:**

    - `interps`: `(n,)` interpolation factors.
    - `speeds`: `(n,)` speeds in m/s, or `(groups, n)` for several walkers (one line each).
    - `labels`: one legend label per group (e.g. subject names).
    - `title`: the figure title (``None`` for none).
    - `figsize`: inches.

    **Returns:** a :class:`matplotlib.figure.Figure` with one axes holding one line per group.

    ```python
    interps = np.array([0.0, 0.5, 1.0])
    speeds = [jaxgait.synthesize(jaxgait.interpolate(slow, fast, t), n_steps=6).speed
              for t in interps]
    fig = plot_speed_vs_interp(interps, speeds)
    ```
    """
    x = np.asarray(interps, dtype=float)
    y = np.asarray(speeds, dtype=float)
    if x.ndim != 1:
        raise ShapeError(f"interps must be (n,), got shape {x.shape}")
    if y.ndim == 1:
        y = y[None]
    if y.ndim != 2 or y.shape[1] != x.shape[0]:
        raise ShapeError(
            f"speeds must be (n,) or (groups, n) with n = {x.shape[0]} interps, got {y.shape}"
        )
    if labels is not None and len(labels) != y.shape[0]:
        raise ShapeError(f"{len(labels)} labels for {y.shape[0]} groups of speeds")
    order = np.argsort(x)
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.add_subplot()
    ax.axvspan(0.0, 1.0, color="0.93", zorder=0, label="interpolation (0..1)")
    single = y.shape[0] == 1
    for g in range(y.shape[0]):
        ax.plot(x[order], y[g, order], marker="o", ms=4, lw=1.6,
                color="black" if single else None,
                label=labels[g] if labels is not None else None)
    ax.set_xlabel("interp")
    ax.set_ylabel("walking speed (m/s)")
    ax.grid(True, color="0.9", lw=0.6)
    ax.spines[["top", "right"]].set_visible(False)
    if np.unique(x).size <= 12:
        ax.set_xticks(np.unique(x))
    ax.legend(frameon=False, fontsize="small", loc="best")
    if title:
        ax.set_title(title)
    return fig


def save_speed_vs_interp(path, interps, speeds, *, dpi=150, **kwargs) -> Path:
    """:func:`plot_speed_vs_interp`, written atomically to ``path`` (png, pdf, svg)."""
    return save_figure(path, plot_speed_vs_interp(interps, speeds, **kwargs), dpi=dpi)
