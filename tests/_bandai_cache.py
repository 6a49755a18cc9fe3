"""Each real BVH file is read once per test process (test_bvh and test_steps share it)."""

from __future__ import annotations

import functools
from pathlib import Path

from jaxgait import read_bvh


@functools.cache
def read_cached(path: Path):
    return read_bvh(path)
