"""Start-up time of the command line: ``jaxgait --help`` and ``import jaxgait`` in fresh processes.

Every row is the median (and min) wall time of 5 subprocess runs, reported against
``python -c pass`` run in the same loop (alternately, so that load from other processes hits
both alike), as an absolute time and a ratio. The target is ``jaxgait --help`` under 0.5 s: the
console script imports ``jaxgait/__init__.py`` and then ``jaxgait.cli``, so both must stay free
of jax; the last row loads ``cli.py`` on its own (without the package ``__init__``), which is
what cli.py itself costs.

    python benchmarks/bench_cli.py
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

REPEATS = 5
ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).with_name("jaxgait")
CLI_ALONE = (
    "import importlib.util, sys\n"
    f"spec = importlib.util.spec_from_file_location('cli_alone', "
    f"{str(ROOT / 'jaxgait/cli.py')!r})\n"
    "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
    "m.build_parser().format_help()\n"
)
CASES = {
    "jaxgait --help": [str(SCRIPT), "--help"],
    "python -c 'import jaxgait'": [sys.executable, "-c", "import jaxgait"],
    "python -c 'import jaxgait.cli'": [sys.executable, "-c", "import jaxgait.cli"],
    "cli.py alone + build_parser": [sys.executable, "-c", CLI_ALONE],
}
REFERENCE = [sys.executable, "-c", "pass"]


def wall(cmd) -> float:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {out.stderr.strip()[-400:]}")
    return dt


def main() -> None:
    for cmd in (REFERENCE, *CASES.values()):  # warm the file cache once
        wall(cmd)
    print(f"python {sys.version.split()[0]}, median (min) of {REPEATS} fresh processes")
    for name, cmd in CASES.items():
        ours, ref = [], []
        for _ in range(REPEATS):
            ours.append(wall(cmd))
            ref.append(wall(REFERENCE))
        m, r = statistics.median(ours), statistics.median(ref)
        print(f"{name:32s} {m * 1e3:8.1f} ms (min {min(ours) * 1e3:7.1f}), "
              f"python -c pass {r * 1e3:6.1f} ms, ratio {m / r:6.1f}x"
              + ("   [target < 500 ms]" if name == "jaxgait --help" else ""))


if __name__ == "__main__":
    main()
