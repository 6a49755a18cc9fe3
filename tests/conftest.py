"""Shared test configuration.

float64 is *available* in tests (``jax_enable_x64``) so that oracles and gradient checks can run
in double precision; library code keeps the dtype of its inputs, so float32 tests pass float32
arrays explicitly. Tests that need the real motion capture in ../shared/data use the
``shared_data`` fixture, which skips with a reason when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("JAXGAIT_SHARED_DATA", REPO.parent / "shared" / "data"))
BANDAI = SHARED_DATA / "bandai-namco-motiondataset"


@pytest.fixture
def rng() -> np.random.Generator:
    """A numpy generator with a fixed seed (tests are deterministic)."""
    return np.random.default_rng(20260613)


@pytest.fixture
def key() -> jax.Array:
    return jax.random.key(0)


@pytest.fixture(scope="session")
def bandai_dir() -> Path:
    """The Bandai-Namco walks in ../shared/data (skips when absent)."""
    if not BANDAI.is_dir():
        pytest.skip(f"real motion capture not found at {BANDAI} (../shared/data is absent)")
    return BANDAI


def bandai_files(subset: str = "dataset-2") -> list[Path]:
    d = BANDAI / subset
    return sorted(d.glob("*.bvh")) if d.is_dir() else []
