"""pytest plugin of benchmarks/mutation.py: which tests run which lines of some modules.

Loaded with ``-p _mutation_coverage`` (the runner copies this file next to the code it tests)
and two environment variables: ``JAXGAIT_MUTATION_TARGET``, the absolute paths of the module
files (separated by ``os.pathsep``), and ``JAXGAIT_MUTATION_COVERAGE``, the JSON file to
write. For each test it records the lines of each target executed while the test (its setup,
call and teardown) ran, and how long that took; lines run while a fixture was set up are
recorded for the fixture, and the runner gives them to every test that uses the fixture.
Lines run outside any test (imports, module constants, default arguments) are recorded under
``"<import>"``. Host callbacks (``jax.debug.callback``) run on XLA's threads and are traced
there too.

jax traces a jitted function once per process and shape: a second test calling it with the
same shapes would not run its Python lines again, and would look as if it did not use them.
So the jit caches are cleared before each test (the persistent compilation cache still gives
the compiled programs back; only the tracing is repeated, which is what is measured here).
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time

import pytest

TARGETS = {os.path.realpath(p) for p in os.environ["JAXGAIT_MUTATION_TARGET"].split(os.pathsep)}
OUT = os.environ["JAXGAIT_MUTATION_COVERAGE"]

_stack: list[str] = ["<import>"]
_lines: dict[tuple[str, str], set[int]] = {}  # (file, context) -> lines
_seconds: dict[str, float] = {}
_fixtures: dict[str, list[str]] = {}
_filenames: dict[str, str | None] = {}
_in_fixtures = [0.0]  # fixture set-up time inside the running test


def _target(filename: str) -> str | None:
    if filename not in _filenames:
        real = os.path.realpath(filename)
        _filenames[filename] = real if real in TARGETS else None
    return _filenames[filename]


def _local(frame, event, arg):
    if event == "line":
        _lines.setdefault((_filenames[frame.f_code.co_filename], _stack[-1]),
                          set()).add(frame.f_lineno)
    return _local


def _global(frame, event, arg):
    target = _target(frame.f_code.co_filename)
    if target is not None:
        _lines.setdefault((target, _stack[-1]), set()).add(frame.f_lineno)
        return _local
    return None


sys.settrace(_global)
threading.settrace(_global)


def _trace_host_callbacks() -> None:
    """``jax.debug.callback`` runs its function on a thread of XLA's runtime, which neither
    ``sys.settrace`` nor ``threading.settrace`` reach (the progress sink of ``adapt_all`` looked
    as if no test ran it): wrap each such function so that it traces its own thread."""
    import jax

    original = jax.debug.callback

    def callback(fn, *args, **kwargs):
        def traced(*a, **k):
            previous = sys.gettrace()
            sys.settrace(_global)
            try:
                return fn(*a, **k)
            finally:
                sys.settrace(previous)

        return original(traced, *args, **kwargs)

    jax.debug.callback = callback


_trace_host_callbacks()


@pytest.hookimpl(hookwrapper=True)
def pytest_fixture_setup(fixturedef, request):
    name = f"<fixture {fixturedef.baseid}::{fixturedef.argname}>"
    _stack.append(name)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        dt = time.perf_counter() - t0
        _seconds[name] = _seconds.get(name, 0.0) + dt
        if len(_stack) == 3:  # a fixture set up by the test itself, not by another fixture
            _in_fixtures[0] += dt
        _stack.pop()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    import jax

    jax.clear_caches()
    _stack.append(item.nodeid)
    _fixtures[item.nodeid] = [
        f"<fixture {d.baseid}::{d.argname}>"
        for name in item.fixturenames
        for d in (item._fixtureinfo.name2fixturedefs.get(name) or ())
    ]
    _in_fixtures[0] = 0.0
    t0 = time.perf_counter()
    try:
        yield
    finally:  # the test's own time; its fixtures' time is added for each test that uses them
        _seconds[item.nodeid] = time.perf_counter() - t0 - _in_fixtures[0]
        _stack.pop()


def pytest_sessionfinish(session, exitstatus):
    sys.settrace(None)
    targets = {}
    for target in sorted(TARGETS):
        tests = {}
        for nodeid, fixtures in _fixtures.items():
            lines = set(_lines.get((target, nodeid), ()))
            cost = _seconds.get(nodeid, 0.0)
            for f in fixtures:
                lines |= _lines.get((target, f), set())
                cost += _seconds.get(f, 0.0)
            tests[nodeid] = {"lines": sorted(lines), "seconds": cost}
        targets[target] = {"import": sorted(_lines.get((target, "<import>"), ())),
                           "tests": tests}
    data = {"targets": targets, "exitstatus": int(exitstatus)}
    tmp = OUT + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(data, fh)
    os.replace(tmp, OUT)
