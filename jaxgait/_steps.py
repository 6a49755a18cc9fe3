"""Foot contacts, step segmentation and step labels."""

from __future__ import annotations

__all__ = ["STEP_MODELS"]

STEP_MODELS: tuple[str, ...] = (
    "start_left",
    "start_right",
    "left",
    "right",
    "stop_left",
    "stop_right",
)
"""The step grammar (paper section 4): six step models, 5 states each (30 states).

A step is named after its swinging foot: in a ``left`` step the left foot swings forward while
the right foot is in stance. ``start_*`` is the first step from standing, ``stop_*`` the last
step back to standing. A take reads e.g. ``start_left, right, left, ..., stop_right``.
"""
