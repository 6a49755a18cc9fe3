"""Compile buckets: the padded sizes jitted code is compiled for, so that inputs of many sizes
share a few compilations. Two rules, one home:

- :func:`round_up`: the next multiple of ``step`` (walk lengths: 32 frames, duration supports: 8),
  which keeps the padding, and so the wasted work, under one step;
- :func:`power_of_two`: the next power of two (at least ``minimum``), for host-side conversions
  of takes of any length, where the number of compilations matters more than the padding;
- :func:`walk_frames`: a synthesized walk's padded length: a power of two up to 1024 frames
  (the walks a user synthesizes at several interps or step counts share two or three
  compilations; a walk's solve takes milliseconds, its compilation seconds), multiples of 256
  above (the padding, and the memory it takes, stay under a quarter).
"""

from __future__ import annotations

import math

__all__ = ["round_up", "power_of_two", "walk_frames"]


def round_up(n: float, step: int) -> int:
    """The smallest multiple of ``step`` that is >= ``n`` (``n`` may be fractional)."""
    return int(math.ceil(float(n) / step) * step)


def power_of_two(n: int, minimum: int = 32) -> int:
    """The smallest power of two that is >= ``n`` and >= ``minimum``."""
    return max(int(minimum), 1 << (max(int(n), 1) - 1).bit_length())


def walk_frames(n: int) -> int:
    """The padded frame count of a walk of ``n`` frames (see the module docstring)."""
    return power_of_two(n, 64) if n <= 1024 else round_up(n, 256)
