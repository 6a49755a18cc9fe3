"""The layering of docs/architecture.md holds: every import inside ``jaxgait`` (lazy ones in
function bodies included) goes to a module of the same or a lower layer, every module has a
layer, the generic numerical core imports only the foundations, and there are no import
cycles. Read from the source with ``ast`` (nothing is imported), so a violation names the file
and the line."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "jaxgait"

# The layers of docs/architecture.md, lowest first: a module may import its own layer and below.
LAYERS: dict[str, tuple[str, ...]] = {
    "foundations": ("errors", "_types", "_version", "_progress", "_linalg", "_sharding",
                    "_xla_flags", "_buckets", "io._atomic"),
    "numerical core": ("hsmm", "hsmm._hsmm", "hsmm._duration", "hsmm._forward_backward",
                       "hsmm._features", "hsmm._mlpg"),
    "motion": ("motion", "motion._rotations", "motion._kinematics", "motion._motion",
               "motion._feet", "motion._rig", "motion._root", "io.bvh"),
    "data": ("data", "data._steps", "data._validation", "data._prepare", "io.database",
             "data._takes", "data._synthetic"),
    "model": ("model", "model._model", "io.model_file", "io"),
    "training": ("training", "training._statistics", "training._solvers", "training._em",
                 "io.checkpoint", "training._transforms",
                 "training._adaptation", "training._sat", "training._pipeline"),
    "synthesis and control": ("synthesis", "synthesis._interpolation", "synthesis._limits",
                              "synthesis._contacts",
                              "synthesis._synthesis", "synthesis._batch", "synthesis._control",
                              "synthesis._profile"),
    "front ends": ("render", "render._stick", "render._plots", "render._figures",
                   "render._animation", "cli", "__main__", "internal", ""),
}
LEVEL = {m: i for i, (_, mods) in enumerate(LAYERS.items()) for m in mods}
NAME = dict(enumerate(LAYERS))


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    """``(imported jaxgait module, line)`` for every import of the module, lazy ones included."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    package = [p for p in package if p]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
            target = ".".join(base + ([node.module] if node.module else []))
            cands = [target] + [f"{target}.{a.name}".lstrip(".") for a in node.names]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("jaxgait"):
            target = node.module[len("jaxgait"):].lstrip(".")
            cands = [target] + [f"{target}.{a.name}".lstrip(".") for a in node.names]
        elif isinstance(node, ast.Import):
            cands = [a.name[len("jaxgait"):].lstrip(".") for a in node.names
                     if a.name == "jaxgait" or a.name.startswith("jaxgait.")]
        else:
            continue
        subs = [c for c in cands[1:] if c in MODULES]  # ``from . import _linalg``: the module
        for c in subs or cands[:1]:
            while c and c not in MODULES and "." in c:
                c = c.rsplit(".", 1)[0]
            if c in MODULES and c != name:
                found.append((c, node.lineno))
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def test_the_scan_sees_the_imports():
    """The parser finds real edges (a broken resolver must not make the checks vacuous)."""
    assert any(t == "hsmm._features" for t, _ in GRAPH["hsmm._mlpg"])
    assert any(t == "training._statistics" for t, _ in GRAPH["training._transforms"])
    assert any(t == "io._atomic" for t, _ in GRAPH["io.bvh"])
    assert sum(len(v) for v in GRAPH.values()) > 150


def test_every_module_has_a_layer():
    missing = sorted(set(MODULES) - set(LEVEL))
    assert not missing, f"modules without a layer in docs/architecture.md (and LAYERS): {missing}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers(module):
    bad = [f"{MODULES[module].relative_to(PKG.parent)}:{line} imports {target!r} "
           f"({NAME[LEVEL[target]]}) from layer {NAME[LEVEL[module]]}"
           for target, line in GRAPH[module] if LEVEL[target] > LEVEL[module]]
    assert not bad, "\n".join(bad)


def test_numerical_core_imports_only_foundations():
    core = LEVEL["hsmm._hsmm"]
    bad = [(m, t) for m in LAYERS["numerical core"] for t, _ in GRAPH[m]
           if LEVEL[t] not in (LEVEL["errors"], core)]
    assert not bad, bad


def test_no_import_cycles():
    edges = {m: {t for t, _ in v if t != ""} for m, v in GRAPH.items() if m != ""}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(edges.get(m, ())):
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)


def _lines(name: str) -> list[str]:
    return (Path(__file__).with_name(name)).read_text(encoding="utf-8").split()


def test_public_api_is_unchanged_by_the_layout():
    """The flat API (``jaxgait.X``) and ``jaxgait.internal`` name what they named before the
    modules moved into layer packages (tests/public_api.txt, tests/internal_api.txt: written
    from the flat layout); every name resolves."""
    import jaxgait
    import jaxgait.internal as internal

    assert sorted(jaxgait.__all__) == sorted(_lines("public_api.txt"))
    assert sorted([*internal.__all__, *internal._RENDER]) == sorted(_lines("internal_api.txt"))
    missing = [n for n in jaxgait.__all__ if getattr(jaxgait, n, None) is None]
    assert not missing, missing
    missing = [n for n in internal.__all__ if getattr(internal, n, None) is None]
    assert not missing, missing
