"""Training over several devices (issue 13 item 6, the part that is built): the average
model's EM E-step with ``mesh=`` gives the model of one device.

JAX fixes its device count when it is imported, so the comparison runs in a fresh Python
process with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``: it trains the same
average model on one device and on a 4-device mesh from 5 takes (they do not split evenly over
4 devices, so the weight-0 padding path runs too), in float64, and prints the largest relative
difference of every model parameter as JSON.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import json
    from collections import namedtuple
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    import jaxgait
    from jax.sharding import Mesh
    assert len(jax.devices()) == 4, jax.devices()
    Key = namedtuple("Key", "subject style take")
    Take = namedtuple("Take", "key motion steps")
    key = jax.random.key(5)
    takes = []
    for i, s in enumerate(("s00", "s01", "s02")):
        for k in range(2 if i < 2 else 1):
            m, steps = jaxgait.synthetic_take(i, "normal", take=k, key=key)
            takes.append(Take(Key(s, "normal", k), m, steps))
    assert len(takes) == 5
    mesh = Mesh(np.array(jax.devices()), ("data",))
    def rel(x, y):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        return float(np.max(np.abs(x - y)) / max(np.max(np.abs(x)), 1e-30))
    out = {}
    for dtype in ("float64",):
        one, sharded = (jaxgait.train_average_model(
            takes, max_iterations=3, progress=False, dtype=getattr(jnp, dtype), mesh=m)
            for m in (None, mesh))
        assert sharded.mean.dtype == getattr(jnp, dtype)
        for f in ("mean", "variance", "duration_mean", "duration_variance"):
            out[dtype + "." + f] = rel(getattr(one, f), getattr(sharded, f))
    print("RESULT " + json.dumps(out))
    """
)


@pytest.mark.slow
def test_mesh_e_step_gives_the_one_device_model():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          env=env, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads([x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1][7:])
    # float64: the observation pdfs are the same computation up to the order of the sums. The
    # duration pdfs are held to 1e-2: a state whose count sits at the M-step's min_count, or
    # whose best of three candidates is a near-tie, switches on a rounding-sized change of the
    # statistics (measured 2026-12-15: one state's mean duration 4.6e-3 relative, its variance
    # at the floor on both). In float32 those switches feed back through EM: after 3 iterations
    # the means differed by 1.6e-4 relative and a duration variance by 1.8x, so float32 does
    # not meet the 1e-5 (reported, not asserted; the M-step's discrete choices would
    # need a tie-tolerant rule first).
    for f in ("mean", "variance"):
        assert out[f"float64.{f}"] <= 1e-9, json.dumps(out)
    for f in ("duration_mean", "duration_variance"):
        assert out[f"float64.{f}"] <= 1e-2, json.dumps(out)


def test_a_mesh_of_two_axes_is_refused():
    from collections import namedtuple

    import jax
    import numpy as np
    from jax.sharding import Mesh

    import jaxgait
    from jaxgait.errors import ShapeError

    key_t = namedtuple("Key", "subject style take")
    take_t = namedtuple("Take", "key motion steps")
    motion, steps = jaxgait.synthetic_take(0, "normal", take=0, key=jax.random.key(0))
    mesh = Mesh(np.array(jax.devices()[:1]).reshape(1, 1), ("a", "b"))
    with pytest.raises(ShapeError, match="one-dimensional"):
        jaxgait.train_average_model([take_t(key_t("s00", "normal", 0), motion, steps)],
                                    max_iterations=1, progress=False, mesh=mesh)
