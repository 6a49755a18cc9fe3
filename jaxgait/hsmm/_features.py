"""Windows and delta features: ``static (frames, D) -> [static | delta | delta-delta]``.

A *window* is a tuple of an odd number of coefficients, centred on the current frame: window
``c = (c_0, ..., c_{2h})`` maps a static trajectory ``x`` to ``o[t] = sum_j c_j x[t + j - h]``.
A window set is a static tuple of windows (a hashable description that can ride on a static
module field); the default is HTS's :data:`jaxgait.HTS_WINDOWS` ``((1,), (-0.5, 0, 0.5),
(1, -2, 1))``.

Edge convention (HTS): a tap ``t + j - h`` outside ``0 .. frames - 1`` is *missing*.
:func:`delta_features` still returns a finite value there by replicating the boundary frame
(so that features of the first and last frames stay usable as data), and
:func:`window_valid_mask` says which ``(frame, window)`` entries had a missing tap; MLPG
(:func:`jaxgait.mlpg`) gives those rows precision zero, exactly as HTS does.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from .._types import Array, ArrayLike, Bool, Float, Int
from ..errors import ConfigurationError, ShapeError

HTS_WINDOWS: tuple[tuple[float, ...], ...] = ((1.0,), (-0.5, 0.0, 0.5), (1.0, -2.0, 1.0))
"""HTS's windows: static, delta = [-0.5, 0, 0.5], delta-delta = [1, -2, 1] (centred)."""

__all__ = ["Windows", "check_windows", "delta_features", "delta_features_numpy",
           "window_valid_mask"]

Windows = tuple[tuple[float, ...], ...]
"""A static window set: a tuple of windows, each a tuple of an odd number of coefficients."""


def check_windows(windows: Sequence[Sequence[float]]) -> Windows:
    """Validate a window set and return it as a hashable tuple of tuples of floats.

    Raises :class:`jaxgait.ConfigurationError` for an empty set, an empty window or a window of
    even length (windows are centred on the current frame).
    """
    try:
        out = tuple(tuple(float(c) for c in w) for w in windows)
    except TypeError:
        raise ConfigurationError(
            "windows must be a sequence of sequences of numbers, e.g. "
            f"{HTS_WINDOWS}; got {windows!r}"
        ) from None
    if not out:
        raise ConfigurationError("windows is empty; pass at least the static window ((1.0,),)")
    for i, w in enumerate(out):
        if len(w) % 2 != 1:
            raise ConfigurationError(
                f"window {i} {w} has {len(w)} coefficients; windows are centred, so give an odd "
                "number (pad with 0.0)"
            )
    return out


def _half_widths(windows: Windows) -> tuple[int, ...]:
    return tuple(len(w) // 2 for w in windows)


def delta_features(
    static: Float[ArrayLike, "frames static_feat"],
    *,
    windows: Sequence[Sequence[float]] = HTS_WINDOWS,
) -> Float[Array, "frames feat"]:
    r"""Stack the window outputs of a static trajectory: ``[static | delta | delta-delta]``.

    For window :math:`w` with coefficients :math:`c^{(w)}_0 .. c^{(w)}_{2h_w}`,

    .. math::
        o^{(w)}_t = \sum_{j=0}^{2h_w} c^{(w)}_j \, x_{\mathrm{clip}(t + j - h_w)}

    where ``clip`` replicates the boundary frame for taps outside the sequence (HTS treats those
    taps as missing: see :func:`window_valid_mask`, and :func:`jaxgait.mlpg`, which gives such
    rows precision zero). The output keeps the dtype of ``static``.

    **Arguments:**

    - `static`: `(frames, static_feat)` static features (exponential maps).
    - `windows`: static window set, default :data:`jaxgait.HTS_WINDOWS`.

    **Returns:**

    `(frames, windows * static_feat)`, window-major: columns ``w * static_feat + k``.

    ```python
    expmaps = motion.rotations                          # (frames, joints, 3) exponential maps
    feats = jaxgait.delta_features(expmaps.reshape(motion.n_frames, -1))   # (frames, 9 * joints)
    ```
    """
    windows = check_windows(windows)
    static = jnp.asarray(static)
    if static.ndim != 2:
        raise ShapeError(
            f"delta_features takes one sequence (frames, static_feat); got shape {static.shape}. "
            "Batch with eqx.filter_vmap."
        )
    if not jnp.issubdtype(static.dtype, jnp.floating):
        static = static.astype(jnp.result_type(float))
    return _apply_windows(static, windows, jnp)


def delta_features_numpy(
    static: np.ndarray, windows: Sequence[Sequence[float]] = HTS_WINDOWS
) -> np.ndarray:
    """:func:`delta_features` evaluated by numpy in float64 on the host (the same code, nothing
    compiled): for host-side initialisation of training from takes of many lengths."""
    return _apply_windows(np.asarray(static, np.float64), check_windows(windows), np)


def _apply_windows(static, windows, xp):
    """The window sums of :func:`delta_features` with the array module ``xp``."""
    h_max = max(_half_widths(windows))
    padded = xp.pad(static, ((h_max, h_max), (0, 0)), mode="edge")
    n = static.shape[0]
    outs = []
    for w in windows:  # static structure: a handful of windows and taps
        h = len(w) // 2
        acc = xp.zeros_like(static)
        for j, c in enumerate(w):
            if c != 0.0:
                start = h_max + j - h
                acc = acc + xp.asarray(c, static.dtype) * padded[start : start + n]
        outs.append(acc)
    return xp.concatenate(outs, axis=-1)


def window_valid_mask(
    n_frames: int,
    windows: Sequence[Sequence[float]] = HTS_WINDOWS,
    *,
    n_valid: Int[ArrayLike, ""] | None = None,
) -> Bool[Array, "frames windows"]:
    """Which ``(frame, window)`` outputs have every nonzero tap inside the sequence.

    Entry ``[t, w]`` is True when every tap ``t + j - h_w`` with a nonzero coefficient lies in
    ``0 .. n_valid - 1``. With padding (``n_valid < n_frames``, possibly traced) frames at or
    after ``n_valid`` are False for every window.

    **Arguments:**

    - `n_frames`: static number of frames ``frames``.
    - `windows`: static window set, default :data:`jaxgait.HTS_WINDOWS`.
    - `n_valid`: number of valid frames (a prefix); default ``n_frames``.

    **Returns:**

    `(frames, windows)` bool.

    ```python
    window_valid_mask(4)  # [[T, F, F], [T, T, T], [T, T, T], [T, F, F]]
    ```
    """
    windows = check_windows(windows)
    n = jnp.asarray(n_frames if n_valid is None else n_valid)
    t = jnp.arange(int(n_frames))
    cols = []
    for w in windows:
        h = len(w) // 2
        taps = [j - h for j, c in enumerate(w) if c != 0.0]
        lo, hi = (min(taps), max(taps)) if taps else (0, 0)
        cols.append((t + lo >= 0) & (t + hi < n) & (t < n))
    return jnp.stack(cols, axis=-1)
