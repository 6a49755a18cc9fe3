"""The code, tests, benchmarks and notebooks pass ruff (issue 12 item 7): run here so that a lint
error fails the suite, with ruff's own report as the message."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_check_passes():
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "."], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"ruff check failed:\n{proc.stdout}\n{proc.stderr}"
    # the notebooks are among the files checked (ruff reads .ipynb cells)
    listed = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache",
                             "--show-files", "."], cwd=ROOT, capture_output=True, text=True,
                            timeout=300)
    files = listed.stdout
    assert "06_speed_profiles.ipynb" in files and "jaxgait/cli.py" in files, files[-2000:]
