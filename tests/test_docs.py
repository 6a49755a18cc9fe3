"""The documentation site builds strictly and documents the whole public API.

- ``mkdocs build --strict`` (mkdocs.yml: the README sections included, an API reference by
  mkdocstrings from the docstrings) succeeds: a name that no longer exists, a README heading an
  include relies on, or a broken link fails it. About 3 s.
- The pages carry the docstrings themselves (the first line of each checked docstring, as
  ``inspect`` reads it from the library) and the README's example.
- Every public name of ``jaxgait/__init__.py`` has exactly one ``::: jaxgait.<name>`` entry on
  a reference page (a new export without a documentation entry fails; this part needs no
  mkdocs).
"""

from __future__ import annotations

import html
import importlib.util
import inspect
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

import jaxgait

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
ENTRY = re.compile(r"^::: jaxgait\.(\w+)\s*$", re.MULTILINE)


def _public_names() -> set[str]:
    return {
        n for n in jaxgait.__all__
        if not n.startswith("_") and not isinstance(getattr(jaxgait, n), types.ModuleType)
    }


def _entries() -> dict[str, list[str]]:
    """Reference entries by name: the pages that hold ``::: jaxgait.<name>``."""
    out: dict[str, list[str]] = {}
    for page in sorted(DOCS.glob("*.md")):
        for name in ENTRY.findall(page.read_text(encoding="utf-8")):
            out.setdefault(name, []).append(page.name)
    return out


def test_every_public_name_has_one_reference_entry():
    entries = _entries()
    public = _public_names()
    missing = sorted(public - set(entries))
    assert not missing, (
        f"public names without a `::: jaxgait.<name>` entry in docs/reference-*.md: {missing}"
    )
    unknown = sorted(set(entries) - public)
    assert not unknown, f"reference entries for names jaxgait does not export: {unknown}"
    twice = {n: p for n, p in entries.items() if len(p) > 1}
    assert not twice, f"names documented more than once: {twice}"


def _missing_tools() -> list[str]:
    modules = {"mkdocs": "mkdocs", "mkdocstrings": "mkdocstrings",
               "mkdocstrings_handlers.python": "mkdocstrings[python]",
               "mkdocs_include_markdown_plugin": "mkdocs-include-markdown-plugin"}
    missing = []
    for module, package in modules.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:  # the parent package is absent
            found = False
        if not found:
            missing.append(package)
    return missing


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    missing = _missing_tools()
    if missing:
        # dev dependencies: a missing one is a broken set-up, never a silently skipped check
        pytest.fail(f"documentation tools not installed: {missing} (pip install -e '.[dev]')",
                    pytrace=False)
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
         str(ROOT / "mkdocs.yml"), "--site-dir", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


def _page(site: Path, name: str) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", (site / name / "index.html").read_text("utf-8")))


@pytest.mark.parametrize(
    "page, names",
    [
        ("reference-hsmm", ["mlpg", "hsmm_posterior", "LeftRightHSMM"]),
        ("reference-motion", ["read_bvh", "Motion", "matrix_to_expmap"]),
        ("reference-training", ["GaitModel", "adapt"]),
        ("reference-synthesis", ["synthesize", "fit_interp_to_speed"]),
        ("reference-files", ["save_model", "load_checkpoint"]),
        ("reference-errors", ["BVHError"]),
    ],
)
def test_reference_pages_carry_the_docstrings(site, page, names):
    text = _page(site, page)
    for name in names:
        doc = inspect.getdoc(getattr(jaxgait, name))
        assert doc, f"jaxgait.{name} has no docstring"
        first = doc.splitlines()[0].replace("`", "")  # `code` renders as code, sans ticks
        assert f"jaxgait.{name}" in text, f"{page}: no heading for jaxgait.{name}"
        assert first in text, f"{page}: the docstring of jaxgait.{name} ({first!r}) is missing"


def test_getting_started_and_home_include_the_readme(site):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    python_block = readme.split("```python\n", 1)[1].split("```", 1)[0]
    first_code_line = python_block.splitlines()[0]
    assert first_code_line in _page(site, "getting-started")
    home = (site / "index.html").read_text("utf-8")
    images = re.findall(r'<img[^>]+src="([^"]+)"', home)
    assert images, "the README's pictures are not on the home page"
    for src in images:
        assert (site / src).is_file(), f"home page image {src} is not in the site"
