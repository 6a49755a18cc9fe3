"""The ``jaxtyping`` annotations are checked contracts (issue 16 item 6), on a marked subset.

jaxtyping's pytest hook (``--jaxtyping-packages=jaxgait,beartype.beartype``) instruments every
annotated function of jaxgait at import, so that each call checks its arguments' and results'
dtypes and shapes against the dimension names of ``_types.py`` (consistently within a call).
Run over the whole suite this would take it past 15 minutes on 2 cores (the checks run at
every trace and every host call), so it runs here, in a child pytest, over the modules whose
functions are the numerical contracts: rotations, delta features and MLPG
(``CONTRACT_FILES``). The two tests that feed deliberately wrong shapes to get jaxgait's own
``ShapeError`` are left out there (the hook rejects those calls first, with a TypeCheckError),
and run, as every test does, in the normal suite. Measured: ~60 tests, 1-2.5 minutes on 2 cores.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONTRACT_FILES = ("tests/test_rotations.py", "tests/test_features.py", "tests/test_mlpg.py")
WRONG_SHAPES_ON_PURPOSE = ("test_bad_windows_and_shapes", "test_shape_errors")

try:  # a dev dependency: its absence is a broken set-up, not a reason to skip the contracts
    import beartype  # noqa: F401
except ImportError:
    pytest.fail("beartype (the dev extra: pip install -e '.[dev]') runs the shape contracts",
                pytrace=False)


@pytest.mark.slow
def test_annotated_core_satisfies_its_shape_annotations():
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p", "no:xdist",
           "-o", "addopts=", "-W", "ignore::pytest.PytestAssertRewriteWarning",
           "--jaxtyping-packages=jaxgait,beartype.beartype",
           "-k", " and ".join(f"not {t}" for t in WRONG_SHAPES_ON_PURPOSE), *CONTRACT_FILES]
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=580)
    tail = out.stdout[-4000:] + out.stderr[-2000:]
    assert out.returncode == 0, tail
    summary = out.stdout.strip().splitlines()[-1]
    assert " passed" in summary and "failed" not in summary and "error" not in summary, tail
    assert int(summary.split(" passed")[0].split()[-1]) >= 50, summary  # the hook saw the suite
