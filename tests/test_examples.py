"""Every documented example runs as written (issue 12 item 1).

Collected: every ```python block in the docstring of every public name (``jaxgait.__all__``;
for classes also their public methods and properties) and of the public modules
(``jaxgait``, ``jaxgait.errors``, ``jaxgait.internal``, ``jaxgait.io``, ``jaxgait.cli``,
``jaxgait.render``; the public callables of ``jaxgait.render``, and the functions and
classes of ``jaxgait.internal`` that are not public names). Each
block runs in a fresh copy of ONE namespace, in its own temporary working folder; it may
print, it must not raise (and must not use a deprecated jaxgait name). A failure names its
docstring: ``test_docstring_example[<name>: block k]``.

The namespace is the contract docstring examples may rely on (built once per test process):

- modules: ``jax``, ``jnp`` (``jax.numpy``), ``np`` (numpy), ``jaxgait``, and every public
  jaxgait and jaxgait.render name unqualified (``from jaxgait import *``,
  ``from jaxgait.render import *``);
- files in the working folder:
  ``gait.h5``: ``jaxgait.synthetic_database("gait.h5", n_subjects=3, takes_per_style=2,
  key=jax.random.key(0), progress=False)`` (subjects s01..s03, styles slow/normal/fast);
  ``walk.bvh``: the take ``motion`` below, written in centimetres with ``jaxgait.write_bvh``;
  ``average.h5``, ``bank.h5``: ``average`` and ``bank`` saved with ``jaxgait.save_model``
  (the bank's metadata holds its ``keys``);
- names:
  ``db``: ``jaxgait.GaitDatabase.open("gait.h5")`` (read-only, left open);
  ``average``, ``bank``, ``keys``: ``jaxgait.train_gait_models("gait.h5", em_iterations=3,
  sat_iterations=0, progress=False)``; ``average_model`` is ``average``;
  ``slow``, ``fast`` (also ``slow_model``, ``fast_model``): s01's adapted models
  (``jaxgait.select_model(bank, keys, "s01", "slow")``); ``model`` is ``slow``;
  ``labels``: ``jaxgait.walk_labels(6)``;
  ``walk``: ``jaxgait.synthesize(model, n_steps=6)``, a SynthesizedWalk (its labels are
  ``labels``);
  ``motion``, ``steps``: ``jaxgait.synthetic_take(0, "normal", key=jax.random.key(1))``, a
  recorded synthetic take's Motion and StepSegmentation;
  ``skel``: ``motion.skeleton``;
  ``take``: ``db.load(("s01", "normal", 0))``; ``takes``: the database's "normal" Takes;
  ``key``: ``jax.random.key(0)``.

README.md's ```python blocks run as written, in order, in one namespace, in a temporary
folder, in a fresh interpreter (as a reader would paste them; the project's check
``../shared/checks/readme_blocks.py`` does the same). That test trains on the README's own
sizes and is marked slow.
"""

from __future__ import annotations

import importlib
import inspect
import re
import shutil
import subprocess
import sys
import textwrap
import types
import warnings
from pathlib import Path

import pytest

import jaxgait

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
PUBLIC_MODULES = ("jaxgait", "jaxgait.errors", "jaxgait.internal", "jaxgait.io", "jaxgait.cli",
                  "jaxgait.render")
FILES = ("gait.h5", "walk.bvh", "average.h5", "bank.h5")


def _blocks(doc: str | None) -> list[str]:
    return BLOCK.findall(inspect.cleandoc(doc)) if doc else []


def _documented() -> dict[str, str | None]:
    """``{label: docstring}`` of the public modules, names and (for classes) their members."""
    docs: dict[str, str | None] = {m: importlib.import_module(m).__doc__ for m in PUBLIC_MODULES}
    for name in jaxgait.__all__:
        obj = getattr(jaxgait, name)
        if isinstance(obj, types.ModuleType):
            docs.setdefault(f"jaxgait.{name}", obj.__doc__)
        elif inspect.isclass(obj):
            docs[name] = obj.__doc__
            for attr, raw in vars(obj).items():
                if attr.startswith("_"):
                    continue
                member = raw.fget if isinstance(raw, property) else getattr(obj, attr)
                if callable(member) or isinstance(raw, property):
                    docs[f"{name}.{attr}"] = member.__doc__
        elif callable(obj):  # constants (tuples, dicts) carry their type's docstring
            docs[name] = obj.__doc__
    internal = importlib.import_module("jaxgait.internal")
    public = {id(getattr(jaxgait, n)) for n in jaxgait.__all__}
    for name in internal.__all__:  # the semi-private namespace's own functions and classes
        obj = getattr(internal, name)
        if (id(obj) not in public and not isinstance(obj, types.ModuleType)
                and (callable(obj) or inspect.isclass(obj))):
            docs.setdefault(f"jaxgait.internal.{name}", obj.__doc__)
    render = importlib.import_module("jaxgait.render")
    for name in dir(render):
        obj = getattr(render, name)
        if (not name.startswith("_") and callable(obj)
                and getattr(obj, "__module__", "").startswith("jaxgait.render")):
            docs[f"jaxgait.render.{name}"] = obj.__doc__
    return docs


EXAMPLES = [
    pytest.param(code, id=f"{label}: block {k}")
    for label, doc in _documented().items()
    for k, code in enumerate(_blocks(doc), start=1)
]


def test_examples_are_collected():
    """The collector finds the examples (a broken regex must not make the suite vacuous)."""
    assert len(EXAMPLES) >= 40, f"only {len(EXAMPLES)} docstring examples found"


@pytest.fixture(scope="session")
def example_world(tmp_path_factory):
    """``(folder with FILES, namespace)``: the contract in this module's docstring."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    folder = tmp_path_factory.mktemp("examples")
    db_path = str(folder / "gait.h5")
    jaxgait.synthetic_database(db_path, n_subjects=3, takes_per_style=2,
                               key=jax.random.key(0), progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ConvergenceWarning: 3 EM iterations on purpose
        average, bank, keys = jaxgait.train_gait_models(
            db_path, em_iterations=3, sat_iterations=0, progress=False)
    jaxgait.save_model(folder / "average.h5", average)
    jaxgait.save_model(folder / "bank.h5", bank, metadata={"keys": [list(k) for k in keys]})
    slow = jaxgait.select_model(bank, keys, "s01", "slow")
    fast = jaxgait.select_model(bank, keys, "s01", "fast")
    labels = jaxgait.walk_labels(6)
    walk = jaxgait.synthesize(slow, n_steps=6)
    motion, steps = jaxgait.synthetic_take(0, "normal", key=jax.random.key(1))
    jaxgait.write_bvh(folder / "walk.bvh", motion, length_unit="cm")  # as mocap files are
    db = jaxgait.GaitDatabase.open(db_path)
    namespace = {"__name__": "__main__", "jax": jax, "jnp": jnp, "np": np, "jaxgait": jaxgait}
    exec("from jaxgait import *", namespace)
    exec("from jaxgait.render import *", namespace)
    namespace.update(
        db=db, average=average, average_model=average, bank=bank, keys=keys,
        slow=slow, fast=fast, slow_model=slow, fast_model=fast, model=slow,
        labels=labels, walk=walk, motion=motion, steps=steps, skel=motion.skeleton,
        take=db.load(("s01", "normal", 0)),
        takes=[db.load(k) for k in db.takes(style="normal")],
        key=jax.random.key(0),
    )
    yield folder, namespace
    db.close(commit=False)


@pytest.mark.parametrize("code", EXAMPLES)
def test_docstring_example(code, example_world, tmp_path, monkeypatch):
    folder, namespace = example_world
    for name in FILES:
        shutil.copy(folder / name, tmp_path / name)
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", r"jaxgait\.\w+ is deprecated", DeprecationWarning)
        exec(compile(code, "<docstring example>", "exec"), dict(namespace))


# The README's blocks in a fresh interpreter: as written, in order, one namespace, in cwd.
_README_RUNNER = textwrap.dedent("""
    import re, sys
    text = open(sys.argv[1], encoding="utf-8").read()
    blocks = re.findall(r"^```python\\n(.*?)^```", text, flags=re.S | re.M)
    assert blocks, "README.md has no ```python block"
    namespace = {"__name__": "__main__"}
    for i, code in enumerate(blocks, start=1):
        exec(compile(code, f"README.md python block {i}", "exec"), namespace)
    print(f"{len(blocks)} README python blocks ran")
""")


@pytest.mark.slow
def test_readme_python_blocks(tmp_path):
    done = subprocess.run([sys.executable, "-c", _README_RUNNER, str(ROOT / "README.md")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, f"README python block failed:\n{done.stderr[-4000:]}"
