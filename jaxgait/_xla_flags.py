"""XLA flags jaxgait sets before JAX starts its CPU backend (and only then), with the reason.

- ``--xla_cpu_experimental_ynn_fusion_type=`` (no library fusions through YNNPACK): with jaxlib
  0.10, XLA:CPU hands some fusions (transposes, reductions) to YNNPACK, and on AMD EPYC hosts a
  YNNPACK transpose inside ``adapt_all``'s compiled program crashes the process
  (SIGSEGV in ``slinky::internal::can_fuse``, ``ynn::make_transpose_impl``; reproduced on
  ``train_gait_models`` of a 3-subject synthetic database, 2026-12-21). Without those fusions
  XLA compiles the same computations itself; benchmarks/README.md had found the YNNPACK fusions
  slower here anyway (a length-2 ``jnp.sum`` became a 0.6 ms YNNPACK call).

``XLA_FLAGS`` is read when the backend starts (the first computation), so setting it at
``import jaxgait`` works even when ``jax`` was imported first, but not after a computation has
run; a flag the user already set in ``XLA_FLAGS`` is left alone, and ``JAXGAIT_XLA_FLAGS=0``
turns these defaults off. Only jaxlib versions known to have the flag get it (an unknown flag
in ``XLA_FLAGS`` is a fatal error in XLA).
"""

from __future__ import annotations

import os

__all__ = ["apply_xla_workarounds", "WORKAROUND_FLAGS"]

# flag -> the first jaxlib (major, minor) known to have it
WORKAROUND_FLAGS = {"--xla_cpu_experimental_ynn_fusion_type=": (0, 10)}


def _jaxlib_version() -> tuple[int, int] | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        parts = version("jaxlib").split(".")
        return int(parts[0]), int(parts[1])
    except (PackageNotFoundError, ValueError, IndexError):
        return None


def apply_xla_workarounds() -> list[str]:
    """Add :data:`WORKAROUND_FLAGS` to ``XLA_FLAGS`` where they apply; returns those added."""
    if os.environ.get("JAXGAIT_XLA_FLAGS", "1") == "0":
        return []
    current = os.environ.get("XLA_FLAGS", "")
    have = _jaxlib_version()
    added = [flag for flag, since in WORKAROUND_FLAGS.items()
             if have is not None and have >= since and flag.split("=")[0] not in current]
    if added:
        os.environ["XLA_FLAGS"] = " ".join([current, *added]).strip()
    return added
