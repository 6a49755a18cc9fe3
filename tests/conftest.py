"""Shared test configuration.

float64 is *available* in tests (``jax_enable_x64``) so that oracles and gradient checks can run
in double precision; library code keeps the dtype of its inputs, so float32 tests pass float32
arrays explicitly. Tests that need the real motion capture in ../shared/data use the
``shared_data`` fixture, which skips with a reason when it is absent.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

# Compiled XLA programs are shared through JAX's persistent compilation cache by both xdist
# workers and by every process the tests start (CLI runs, notebook kernels, the README), which
# inherit this environment: most of the suite's time is compilation, and many tests compile the
# same training or synthesis programs. Set before jax is imported; a JAX_COMPILATION_CACHE_DIR
# of the caller's stands. The cache is keyed by the program, jax version and flags, so a stale
# entry can never be used for changed code.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(tempfile.gettempdir()) / f"jaxgait-tests-xla-{os.getuid()}"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(4 * 1024**3))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("JAXGAIT_SHARED_DATA", REPO.parent / "shared" / "data"))
BANDAI = SHARED_DATA / "bandai-namco-motiondataset"


# Every XLA:CPU executable keeps a few memory mappings (about 3.5 per compiled function,
# measured with jax 0.10.2) until it is dropped. A test worker that compiles thousands of
# functions reaches Linux's vm.max_map_count (65530 by default): the next compile then fails
# to map memory and the worker dies (segfault or abort inside backend_compile; three CI runs
# lost one test each this way, at 49k mappings seen in a live worker). So a worker drops the
# compiled functions (jax.clear_caches; they recompile when next used) whenever its mappings
# pass MAX_MAPPINGS.
MAX_MAPPINGS = 30_000
_MAPS = Path("/proc/self/maps")


def _mappings() -> int:
    try:
        with open(_MAPS, "rb") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux: no such limit to watch
        return 0


@pytest.fixture(autouse=True)
def _bounded_compiled_code():
    yield
    if _mappings() > MAX_MAPPINGS:
        jax.clear_caches()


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
