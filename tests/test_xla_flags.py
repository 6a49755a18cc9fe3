"""``import jaxgait`` sets its XLA workaround flags (jaxgait._xla_flags) before the backend starts,
leaves a user's own setting alone, and can be turned off."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

FLAG = "--xla_cpu_experimental_ynn_fusion_type="
PROBE = ("import os, json, jaxgait, jax, jax.numpy as jnp; float(jnp.ones(3).sum()); "
         "print(json.dumps(os.environ.get('XLA_FLAGS', '')))")


def _flags_after_import(**env) -> str:
    full = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXGAIT_XLA_FLAGS")}
    full.update(env)
    out = subprocess.run([sys.executable, "-c", PROBE], env=full, capture_output=True,
                         text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _jaxlib_at_least_0_10() -> bool:
    from importlib.metadata import version

    major, minor = (int(x) for x in version("jaxlib").split(".")[:2])
    return (major, minor) >= (0, 10)


@pytest.mark.skipif(not _jaxlib_at_least_0_10(), reason="the flag exists from jaxlib 0.10 on")
def test_import_sets_the_flag_and_jax_accepts_it():
    assert FLAG in _flags_after_import().split()  # and the backend started with it (no abort)


def test_user_setting_and_opt_out_are_respected():
    assert _flags_after_import(XLA_FLAGS="--xla_cpu_experimental_ynn_fusion_type=") == FLAG
    assert _flags_after_import(JAXGAIT_XLA_FLAGS="0") == ""
    assert _flags_after_import(XLA_FLAGS="--xla_force_host_platform_device_count=2").startswith(
        "--xla_force_host_platform_device_count=2")
