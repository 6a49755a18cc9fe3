"""Progress bars: tqdm's notebook widget where it can be drawn, its text bar elsewhere.

``tqdm.auto`` warns ("IProgress not found. Please update jupyter and ipywidgets") in every
notebook without ipywidgets, on import, even when no bar is shown; the library's notebooks
carried that warning in their outputs. :func:`progress_bar` asks for the widget only when
ipywidgets is installed, and nothing is imported until a bar is made.
"""

from __future__ import annotations


def progress_bar(*args, **kwargs):
    """A ``tqdm`` bar (same arguments): the notebook widget when ipywidgets is importable,
    else the text bar (which tqdm draws on a terminal and in a notebook alike)."""
    try:
        import ipywidgets  # noqa: F401  (tqdm.auto draws its widget with it)
    except ImportError:
        from tqdm.std import tqdm
    else:
        from tqdm.auto import tqdm
    return tqdm(*args, **kwargs)
