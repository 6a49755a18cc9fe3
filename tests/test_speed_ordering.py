"""estimate_interp orders recorded walks by their speed (issue 14 item 4), Bandai-Namco dataset-2.

Every take of an actor group (the session groups of ``notebooks/paper_experiments.py``) is
placed between that group's lowest-speed and fast models by ``estimate_interp``; Spearman's
rank correlation between the estimated interps and the takes' recorded speeds must be at least
0.8 in every group. The measurement is ``notebooks/speed_ordering.py``'s, the one whose numbers
are in ``notebooks/results/speed_ordering.md``; it is computed once per test run (under
pytest-xdist by the first worker that needs it, as in tests/test_realdata.py).

The rank correlation itself is checked against ``scipy.stats.spearmanr`` (no data needed).
"""

from __future__ import annotations

import fcntl
import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("JAXGAIT_SHARED_DATA", REPO.parent / "shared" / "data"))
DATASET2 = SHARED / "bandai-namco-motiondataset" / "dataset-2"
TAKES_PER_STYLE = 10  # every take of dataset-2 in ../shared/data, as in the results file
EM_ITERATIONS = 5


def _script():
    sys.path.insert(0, str(REPO / "notebooks"))
    spec = importlib.util.spec_from_file_location("speed_ordering",
                                                  REPO / "notebooks" / "speed_ordering.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_spearman_matches_scipy():
    from scipy.stats import spearmanr

    so = _script()
    rng = np.random.default_rng(0)
    for n in (5, 12, 30):
        x = rng.normal(size=n)
        y = x + rng.normal(scale=0.7, size=n)
        y[: n // 3] = np.round(y[: n // 3], 0)  # ties
        assert so.spearman(x, y) == pytest.approx(spearmanr(x, y).statistic, abs=1e-12)
    np.testing.assert_array_equal(so.ranks([3.0, 1.0, 3.0, 2.0]), [3.5, 1.0, 3.5, 2.0])
    assert so.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert so.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)


def _measured_once(tmp_path_factory) -> dict:
    def measure(folder: Path) -> dict:
        return _script().measure(DATASET2, folder, takes=TAKES_PER_STYLE,
                                 em_iterations=EM_ITERATIONS, progress=False)

    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return measure(tmp_path_factory.mktemp("speed_ordering"))
    shared = tmp_path_factory.getbasetemp().parent
    out = shared / "speed_ordering.json"
    with open(shared / "speed_ordering.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if out.is_file():
            return json.loads(out.read_text())
        result = measure(tmp_path_factory.mktemp("speed_ordering"))
        out.write_text(json.dumps(result))
        return result


@pytest.fixture(scope="module")
def ordering(tmp_path_factory):
    if not DATASET2.is_dir():
        pytest.skip(f"Bandai-Namco dataset-2 not found at {DATASET2} (../shared/data is absent; "
                    "set JAXGAIT_SHARED_DATA to its folder)")
    return _measured_once(tmp_path_factory)


# Measured 2026-12-24 (notebooks/results/speed_ordering.md), the full likelihood of the
# interpolated model (objective="hsmm", variances="interpolated", the notebook's settings):
# groupA 0.950, groupB 0.842, groupC 0.802. With estimate_interp's defaults (the trajectory
# objective, the variances held at interp 0.5: made for walks synthesized at the MLPG mean)
# 0.917, 0.744, 0.786: every take lands near its own style's model, a style classifier, and
# those styles' recorded speeds overlap (a perfect style classifier reaches only 0.780 and
# 0.642 in groupB and groupC). The notebook's docstring gives all four settings.
@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.parametrize("group", ["groupA", "groupB", "groupC"])
def test_estimated_interps_order_the_takes_by_speed(ordering, group):
    groups = ordering["groups"]
    assert set(groups) == {"groupA", "groupB", "groupC"}
    assert (ordering["settings"]["objective"], ordering["settings"]["variances"]) == (
        "hsmm", "interpolated")
    rows = groups[group]["takes"]
    assert len(rows) == TAKES_PER_STYLE * len({x["style"] for x in rows}), group
    assert all(np.isfinite(x["interp"]) for x in rows), group
    assert groups[group]["rho"] >= 0.8, groups[group]["rho"]
