"""A small mutation runner for the training maths (issue 15).

mutmut and cosmic-ray do not work well with equinox's jit (they rewrite or import modules in
ways that the tracer and the compilation caches do not follow), so this runner is plain: take
ONE snapshot of the code (``git archive HEAD`` by default: others edit the working tree while
a run lasts, and a mutant of a newer file in an older copy fails for the wrong reason;
``--worktree`` snapshots the working tree instead), copy it to a temporary folder per worker,
apply ONE mutant to ONE module, run that module's fast test files with ``pytest -x -q``
(per-mutant timeout), record killed/survived, restore the module, next mutant. Line numbers
are those of the snapshot. Each worker keeps a persistent XLA compilation cache, so that only
the programs a mutant changes are compiled again (a surviving mutant costs about a third of a
cold run).

Test selection (the default; ``--all-tests`` turns it off): a first run of each test file on
the unmutated snapshot records which tests run which lines of the module
(benchmarks/_mutation_coverage.py, a ``sys.settrace`` pytest plugin that clears the jit
caches before each test so that a test's tracing shows its lines) and how long each test
takes. A mutant then runs only the tests that execute a line of the innermost statement
holding it, cheapest first, with ``-x``: a mutant no test executes survives without a run, and
a statement that also runs at import (module constants, default arguments) gets the whole
files. Measured on ``_interpolation`` (22 mutants, 2 workers, the 2-core box): 89 s in all
(coverage 30 s) against ~600 s running the whole file per mutant, with the same 22 kills.

Mutants (found with ``ast``, applied one at a time by rewriting the module with
``ast.unparse``; comments and formatting are lost in the mutated copy, semantics are kept):

- arithmetic operators of ``BinOp`` / ``AugAssign``: ``+ <-> -``, ``* <-> /``, ``** -> *``;
- numeric constants: ``0 -> 1``, ``1 -> 0`` and ``1 -> 2``, ``2 -> 3``, ``0.5 -> 1``
  (ints stay ints, floats stay floats);

skipping what is not arithmetic of the maths: docstrings, f-strings and the arguments of
``raise`` / ``warnings.warn`` (messages), and ``__all__``.

Sampling: with ``--limit K`` a module's mutants are sampled deterministically (``--seed``,
default 0: ``random.Random(seed).sample``), so that a run fits a time budget; the table says
how many of how many were run. Baseline: the unmutated module, unparsed, must parse back to
the same ``ast.dump`` (so a mutant differs from the library by its one change only);
``--baseline`` also runs the tests on it first (a failing baseline stops that module).

    python benchmarks/mutation.py --module _em --limit 20 --jobs 2
    python benchmarks/mutation.py --list --module _duration     # mutants, no tests

Output: a line per mutant as it finishes, then a table of survival rates per module, and
(``--json PATH``) every result.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# the fast test files that cover each module, fastest-to-fail first (pytest -x stops at the
# first failure, so a killed mutant usually costs seconds)
MODULES: dict[str, list[str]] = {
    "_em": ["tests/test_em.py", "tests/test_training_oracles.py"],
    "_statistics": ["tests/test_em.py", "tests/test_training_oracles.py"],
    "_solvers": ["tests/test_linalg.py", "tests/test_training_oracles.py", "tests/test_em.py"],
    "_transforms": ["tests/test_training_oracles.py", "tests/test_adaptation.py"],
    "_adaptation": ["tests/test_adapt_all_oracles.py", "tests/test_adaptation.py",
                    "tests/test_training_oracles.py"],
    "_sat": ["tests/test_adapt_all_oracles.py", "tests/test_training_oracles.py",
             "tests/test_adaptation.py"],
    "_duration": ["tests/test_hsmm.py", "tests/test_training_oracles.py"],
    "_interpolation": ["tests/test_interpolation.py"],
}

OPS = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
       ast.Pow: ast.Mult}
CONSTANTS = {0: (1,), 1: (0, 2), 2: (3,), 0.5: (1.0,)}


@dataclass(frozen=True)
class Mutant:
    module: str
    index: int  # position in the module's list of mutation sites (ast.walk order)
    line: int
    col: int
    kind: str  # "op" or "const"
    before: str
    after: str

    def label(self) -> str:
        return f"{self.module}.py:{self.line}:{self.col} {self.before} -> {self.after}"


@dataclass
class Result:
    mutant: Mutant
    outcome: str  # killed | survived | timeout | error
    seconds: float
    detail: str = ""



def _module_path(root: Path, module: str) -> Path:
    """``jaxgait/<layer>/<module>.py`` (or ``jaxgait/<module>.py``) of a module such as ``_em``."""
    found = sorted((root / "jaxgait").rglob(f"{module}.py"))
    if len(found) != 1:
        raise SystemExit(f"{module}: expected one jaxgait/**/{module}.py, found {found}")
    return found[0]

def _skipped_nodes(tree: ast.AST) -> set[int]:
    """ids of nodes under docstrings, f-strings, raise / warn messages and __all__."""
    skip: set[int] = set()

    def mark(node):
        for n in ast.walk(node):
            skip.add(id(n))

    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr | ast.Raise):
            mark(node)
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name == "warn":
                mark(node)
        elif isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            mark(node)
    return skip


def _sites(tree: ast.AST):
    """(node, kind, replacement) for every mutation site, in ast.walk order."""
    skip = _skipped_nodes(tree)
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.BinOp | ast.AugAssign) and type(node.op) in OPS:
            yield node, "op", OPS[type(node.op)]
        elif (isinstance(node, ast.Constant) and type(node.value) in (int, float)
              and node.value in CONSTANTS):
            for new in CONSTANTS[node.value]:
                yield node, "const", type(node.value)(new)


_SYMBOL = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}


def find_mutants(module: str, root: Path = REPO) -> list[Mutant]:
    tree = ast.parse(_module_path(root, module).read_text())
    out = []
    for i, (node, kind, new) in enumerate(_sites(tree)):
        if kind == "op":
            before, after = _SYMBOL[type(node.op)], _SYMBOL[new]
        else:
            before, after = repr(node.value), repr(new)
        out.append(Mutant(module, i, node.lineno, node.col_offset, kind, before, after))
    return out


def mutated_source(module: str, index: int | None, root: Path = REPO) -> str:
    """The module unparsed, with mutant ``index`` applied (None: unmutated baseline)."""
    tree = ast.parse(_module_path(root, module).read_text())
    if index is not None:
        node, kind, new = list(_sites(tree))[index]
        if kind == "op":
            node.op = new()
        else:
            node.value = new
    return ast.unparse(tree) + "\n"


def snapshot(dest: Path, worktree: bool = False) -> None:
    """jaxgait/, tests/ and pyproject.toml of HEAD (or of the working tree) into ``dest``."""
    dest.mkdir(parents=True)
    if not worktree:
        archive = subprocess.run(["git", "archive", "HEAD", "jaxgait", "tests", "pyproject.toml"],
                                 cwd=REPO, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        return
    _copy_repo(dest, REPO)


def _copy_repo(dest: Path, source: Path) -> None:
    for name in ("jaxgait", "tests"):
        shutil.copytree(source / name, dest / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copy(source / "pyproject.toml", dest / "pyproject.toml")


def _env(workdir: Path, **extra: str) -> dict[str, str]:
    # one persistent XLA compilation cache per worker copy: a mutant changes the programs that
    # contain its line only, every other jitted function of the test files is read back from
    # the cache instead of compiled again (test_em.py + test_training_oracles.py: 208 s with a
    # cold cache, 72 s warm, measured 2026-12-22 on the 2-core box)
    return dict(os.environ, PYTHONPATH=str(workdir), JAX_PLATFORMS="cpu",
                PYTHONDONTWRITEBYTECODE="1",
                JAX_COMPILATION_CACHE_DIR=str(workdir / ".jax-cache"),
                JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0", **extra)


_PYTEST = ["-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:randomly",
           "-m", "not slow", "-W", "ignore"]


def coverage_of(workdir: Path, modules: list[str], test_file: str,
                timeout: float) -> dict[str, dict]:
    """Which tests of ``test_file`` run which lines of each of ``modules`` (benchmarks/
    _mutation_coverage.py), and each test's seconds, on the unmutated snapshot in
    ``workdir``: ``{module: {"import": lines, "tests": {nodeid: {"lines", "seconds"}}}}``.
    Its tests must pass (this run is also the baseline of the selection)."""
    shutil.copy(REPO / "benchmarks" / "_mutation_coverage.py",
                workdir / "_mutation_coverage.py")
    out = workdir / f".coverage-{Path(test_file).stem}.json"
    paths = {m: str(_module_path(workdir, m).resolve()) for m in modules}
    env = _env(workdir, JAXGAIT_MUTATION_TARGET=os.pathsep.join(paths.values()),
               JAXGAIT_MUTATION_COVERAGE=str(out))
    proc = subprocess.run([sys.executable, *_PYTEST, "-p", "_mutation_coverage", test_file],
                          cwd=workdir, env=env, capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0 or not out.exists():
        raise SystemExit(f"coverage run of {test_file} failed (rc "
                         f"{proc.returncode}):\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    targets = json.loads(out.read_text())["targets"]
    return {m: targets[p] for m, p in paths.items()}


def statement_span(module: str, root: Path) -> dict[int, tuple[int, int]]:
    """mutant index -> (first, last) line of the innermost statement holding its site."""
    tree = ast.parse(_module_path(root, module).read_text())
    parent = {id(c): n for n in ast.walk(tree) for c in ast.iter_child_nodes(n)}
    spans = {}
    for i, (node, _, _) in enumerate(_sites(tree)):
        stmt = node
        while not isinstance(stmt, ast.stmt):
            stmt = parent[id(stmt)]
        spans[i] = (stmt.lineno, stmt.end_lineno or stmt.lineno)
    return spans


def select_tests(coverages: list[dict], span: tuple[int, int]) -> list[str] | None:
    """The tests that run a line of ``span``, cheapest first; ``None`` (all the files) when
    the statement also runs at import (module constants, default arguments), where a test's
    lines do not tell whether it depends on it."""
    lo, hi = span
    hits = []
    for cov in coverages:
        if any(lo <= ln <= hi for ln in cov["import"]):
            return None
        hits += [(d["seconds"], t) for t, d in cov["tests"].items()
                 if any(lo <= ln <= hi for ln in d["lines"])]
    return [t for _, t in sorted(hits)]


def _run_tests(workdir: Path, module: str, timeout: float,
               tests: list[str] | None = None) -> tuple[str, str]:
    env = _env(workdir)
    cmd = [sys.executable, *_PYTEST, "-x", *(MODULES[module] if tests is None else tests)]
    try:
        proc = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", ""
    tail = [ln for ln in proc.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))]
    if proc.returncode == 0:
        return "survived", ""
    if proc.returncode == 1:
        return "killed", tail[0] if tail else ""
    return "error", (tail[0] if tail else proc.stdout[-300:] + proc.stderr[-300:])


def run_mutant(workdir: Path, mutant: Mutant | None, module: str, timeout: float,
               root: Path, tests: list[str] | None = None) -> Result:
    """Run ``tests`` (node ids; ``None``: the module's whole test files) on the mutant."""
    if tests is not None and not tests:
        return Result(mutant, "survived", 0.0, "no test runs this statement")
    target = _module_path(workdir, module)
    original = target.read_text()
    t0 = time.perf_counter()
    try:
        target.write_text(mutated_source(module, None if mutant is None else mutant.index,
                                         root))
        outcome, detail = _run_tests(workdir, module, timeout, tests)
    finally:
        target.write_text(original)
    return Result(mutant, outcome, time.perf_counter() - t0, detail)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--module", action="append", choices=sorted(MODULES),
                    help="module(s) to mutate (default: all four)")
    ap.add_argument("--limit", type=int, default=None,
                    help="at most this many mutants per module (deterministic sample)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--index", type=int, action="append",
                    help="run only these mutant indices (with one --module)")
    ap.add_argument("--jobs", type=int, default=1, help="parallel workers (one copy each)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per mutant")
    ap.add_argument("--baseline", action="store_true",
                    help="also run the tests on the unmutated, unparsed modules first")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--worktree", action="store_true",
                    help="mutate the working tree (default: the code of git HEAD)")
    ap.add_argument("--json", type=Path, help="write every result here")
    ap.add_argument("--all-tests", action="store_true",
                    help="run every test of the module's files on each mutant (default: only "
                         "the tests that run the mutated statement, from a coverage run)")
    args = ap.parse_args(argv)
    modules = args.module or list(MODULES)

    tmp = tempfile.TemporaryDirectory(prefix="jaxgait-mutation-")
    root = Path(tmp.name) / "snapshot"
    snapshot(root, args.worktree)
    plan: list[Mutant] = []
    totals = {}
    for m in modules:
        tree = ast.parse(_module_path(root, m).read_text())
        if ast.dump(ast.parse(mutated_source(m, None, root))) != ast.dump(tree):
            raise SystemExit(f"{m}: ast.unparse does not round-trip; cannot mutate it")
        muts = find_mutants(m, root)
        totals[m] = len(muts)
        if args.index:
            muts = [mu for mu in muts if mu.index in set(args.index)]
        elif args.limit is not None and args.limit < len(muts):
            muts = sorted(random.Random(args.seed).sample(muts, args.limit),
                          key=lambda mu: mu.index)
        plan.extend(muts)
    if args.list:
        for mu in plan:
            print(mu.index, mu.label())
        print({m: totals[m] for m in modules})
        tmp.cleanup()
        return 0

    with tmp:
        workers = [Path(tmp.name) / f"w{i}" for i in range(max(1, args.jobs))]
        for w in workers:
            _copy_repo(w, root)
        free = list(workers)
        import threading

        lock = threading.Lock()

        selection: dict[tuple[str, int], list[str] | None] = {}
        if not args.all_tests:
            todo = sorted({mu.module for mu in plan})
            files = sorted({f for m in todo for f in MODULES[m]})

            def cover(test_file):  # one run per test file, for every module it tests
                with lock:
                    w = free.pop()
                try:
                    mods = [m for m in todo if test_file in MODULES[m]]
                    return coverage_of(w, mods, test_file, args.timeout * 4)
                finally:
                    with lock:
                        free.append(w)

            t0 = time.perf_counter()
            with ThreadPoolExecutor(len(workers)) as ex:
                covs = dict(zip(files, ex.map(cover, files), strict=True))
            for m in todo:
                mine = [covs[f][m] for f in MODULES[m]]
                spans = statement_span(m, root)
                for mu in plan:
                    if mu.module == m:
                        selection[m, mu.index] = select_tests(mine, spans[mu.index])
            print(f"coverage of {', '.join(todo)}: {time.perf_counter() - t0:.0f} s", flush=True)

        def job(item):
            mutant, module = item
            with lock:
                w = free.pop()
            try:
                tests = None if mutant is None else selection.get((module, mutant.index))
                r = run_mutant(w, mutant, module, args.timeout, root, tests)
            finally:
                with lock:
                    free.append(w)
            what = "baseline " + module if mutant is None else mutant.label()
            print(f"{r.outcome:9s} {r.seconds:6.1f}s  {what}  {r.detail}", flush=True)
            return r

        if args.baseline:
            with ThreadPoolExecutor(len(workers)) as ex:
                base = list(ex.map(job, [(None, m) for m in modules]))
            bad = {r_m for r, r_m in zip(base, modules) if r.outcome != "survived"}
            if bad:
                print(f"baseline fails for {sorted(bad)}: not mutating them", flush=True)
                plan = [mu for mu in plan if mu.module not in bad]
        with ThreadPoolExecutor(len(workers)) as ex:
            results = list(ex.map(job, [(mu, mu.module) for mu in plan]))

    print(f"\n{'module':16s} {'mutants':>8s} {'run':>5s} {'killed':>7s} {'survived':>9s} "
          f"{'timeout':>8s} {'error':>6s} {'survival':>9s}")
    for m in modules:
        rs = [r for r in results if r.mutant.module == m]
        c = {k: sum(r.outcome == k for r in rs) for k in ("killed", "survived", "timeout",
                                                           "error")}
        rate = c["survived"] / len(rs) if rs else float("nan")
        print(f"{m:16s} {totals[m]:8d} {len(rs):5d} {c['killed']:7d} {c['survived']:9d} "
              f"{c['timeout']:8d} {c['error']:6d} {rate:9.1%}")
    survivors = [r for r in results if r.outcome == "survived"]
    if survivors:
        print("\nsurvivors:")
        for r in survivors:
            print("  ", r.mutant.label())
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in results], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
