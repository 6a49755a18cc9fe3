"""Fig. 1 of the paper: one joint's rotation curves over the steps of walks at several speeds.

Like the other figures, :func:`plot_joint_curves` builds a :class:`matplotlib.figure.Figure`
without pyplot and :func:`save_joint_curves` writes it atomically.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .._types import StepTime
from ..errors import ConfigurationError
from ._figures import joint_steps, save_figure

__all__ = ["plot_joint_curves", "save_joint_curves"]

# slow -> fast: light to dark, the paper's grey scale with a hue so the styles stay apart
_STYLE_COLORS = ("#4c9be8", "#3a7d3a", "#c0392b", "#8e44ad", "#d68910", "#5d6d7e")
_COMPONENTS = ("x", "y", "z")


def _pairs(value, style: str) -> list:
    """One style's walks as a list of ``(motion, steps)`` pairs (a :class:`SynthesizedWalk`
    gives its own motion and steps)."""
    from ._stick import is_walk

    if is_walk(value):
        return [(value.motion, value.steps)]
    if isinstance(value, tuple) and len(value) == 2 and hasattr(value[1], "boundaries"):
        return [value]
    pairs = [(p.motion, p.steps) if is_walk(p) else p for p in value]
    for p in pairs:
        if not (isinstance(p, tuple) and len(p) == 2 and hasattr(p[1], "boundaries")):
            raise ConfigurationError(
                f"walks[{style!r}] must be a SynthesizedWalk, a (motion, steps) pair or a "
                "list of them"
            )
    return pairs


def plot_joint_curves(
    walks: Mapping[str, object],
    joint: str | int,
    *,
    labels: Sequence[str] = ("left",),
    time: StepTime = "seconds",
    title: str | None = None,
    figsize: tuple[float, float] = (6.4, 6.0),
) -> Figure:
    """The exponential-map curves of one joint over the cyclic steps of walks at several speeds.

    Every step ``i`` of every walk (frames ``[boundaries[i], boundaries[i+1])``, only steps whose
    label is in ``labels``) is drawn as one curve per exp-map component ``r_x, r_y, r_z``
    (radians; one panel each), coloured by its style, against time since the step's start
    (``time="seconds"``, steps of faster walks are shorter) or the step's fraction
    (``time="fraction"``, ``(t - t_0) / duration``, shapes compared at equal length). This is
    the paper's Fig. 1: the curves of a subject's slow / normal / fast steps differ in shape
    and amplitude, not only in duration.

    **Arguments:**

    - `walks`: style name -> a :class:`jaxgait.SynthesizedWalk`, a ``(motion, steps)`` pair or
      a list of them (e.g. the takes of one subject from :func:`jaxgait.synthetic_take` or a
      database), in plotting order.
    - `joint`: joint name (e.g. ``"LeftLeg"``) or index.
    - `labels`: the step models to draw (``jaxgait.STEP_MODELS`` names).
    - `time`: ``"seconds"`` or ``"fraction"`` for the horizontal axis.
    - `title`: figure title (default: the joint's name).
    - `figsize`: inches.

    **Returns:** a :class:`matplotlib.figure.Figure` with three panels (one per component).

    ```python
    walks = {st: jaxgait.synthetic_take(0, st, key=key) for st in ("slow", "normal", "fast")}
    fig = jaxgait.render.plot_joint_curves(walks, "LeftLeg")
    ```
    """
    if time not in ("seconds", "fraction"):
        raise ConfigurationError(f"time must be 'seconds' or 'fraction', got {time!r}")
    if not walks:
        raise ConfigurationError("walks is empty: give at least one style's (motion, steps)")
    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    name = None
    for k, (style, value) in enumerate(walks.items()):
        colour = _STYLE_COLORS[k % len(_STYLE_COLORS)]
        n_curves = 0
        for motion, steps in _pairs(value, style):
            j = motion.skeleton.index(joint) if isinstance(joint, str) else int(joint)
            name = motion.skeleton.names[j] if 0 <= j < motion.skeleton.n_joints else joint
            for curve in joint_steps(motion, steps, j, labels=tuple(labels)):
                n = curve.shape[0]
                x = np.arange(n) / motion.fps if time == "seconds" else np.arange(n) / n
                for c in range(3):
                    axes[c].plot(x, curve[:, c], color=colour, lw=1.0, alpha=0.8,
                                 label=style if (c == 0 and n_curves == 0) else None)
                n_curves += 1
        if n_curves == 0:
            raise ConfigurationError(
                f"walks[{style!r}] has no step labelled {tuple(labels)}; check `labels`"
            )
    for c, ax in enumerate(axes):
        ax.set_ylabel(f"$r_{_COMPONENTS[c]}$ (rad)")
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[-1].set_xlabel("time in step (s)" if time == "seconds" else "fraction of the step")
    axes[0].legend(loc="best", fontsize="small", frameon=False)
    fig.suptitle(title if title is not None else f"{name}: exponential map over steps")
    return fig


def save_joint_curves(path: str | os.PathLike, walks, joint, *, dpi: float = 150,
                      **kwargs) -> Path:
    """:func:`plot_joint_curves`, written atomically to ``path`` (png, pdf, svg).

    **Arguments:** `path` (its folder must exist), `walks`, `joint`, `dpi`, and the keyword
    arguments of :func:`plot_joint_curves`.

    **Returns:** the path written.

    ```python
    walks = {st: jaxgait.synthetic_take(0, st, key=key) for st in ("slow", "normal", "fast")}
    save_joint_curves("fig1.png", walks, "LeftUpLeg")
    ```
    """
    return save_figure(path, plot_joint_curves(walks, joint, **kwargs), dpi=dpi)
