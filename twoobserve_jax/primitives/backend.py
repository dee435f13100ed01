"""The XLA:CPU setting the engine relies on, applied when the package is imported.

On XLA:CPU a block's scan is a loop of kernels (thunks), each with a launch cost whatever
the batch. XLA:CPU can instead compile a whole while loop into one function (its
"small call") if the loop holds no scatter, sort or custom call and accesses fewer bytes than
``xla_cpu_small_while_loop_byte_threshold``, whose default is far below any block's. This
module raises that threshold; :mod:`twoobserve_jax.primitives.writes` makes a small chunk's block
scatter-free, so its whole scan runs as one kernel, while a wide chunk keeps its scatters and
the thunk runtime, which is faster there. The arithmetic is the same: metrics and tables are
bit-identical either way (tests/test_engine.py). Measurements: docs/speed.md.

The option is read when JAX creates its CPU client, so it must be in ``XLA_FLAGS`` before
then: importing ``twoobserve_jax`` before running any JAX computation is enough (the CLI, the
scripts and the worker processes do). An ``XLA_FLAGS`` that already sets
``xla_backend_extra_options`` is left as it is, and so is everything when
``TWOOBSERVE_KEEP_XLA_FLAGS`` is set; results do not change, only the small chunks' speed.
"""

from __future__ import annotations

import os
import sys

SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
# Large enough for any block: which loops become one function is decided by their scatters.
SMALL_LOOP_BYTES = 1 << 40
FLAG = f"--xla_backend_extra_options={SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}"


def configure() -> bool:
    """Add ``FLAG`` to ``XLA_FLAGS`` unless the user set backend options or opted out.
    Returns whether the flag is in ``XLA_FLAGS`` now."""
    flags = os.environ.get("XLA_FLAGS", "")
    if SMALL_LOOP_OPTION in flags:
        return True
    if os.environ.get("TWOOBSERVE_KEEP_XLA_FLAGS") or "xla_backend_extra_options" in flags:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
    return True


def _backends_initialized() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # another JAX version: assume the worst
        return True


# Whether this process's CPU client compiles small loops into one function: the flag was in
# ``XLA_FLAGS`` before JAX created its backends.
SMALL_LOOPS = (not _backends_initialized()) and configure()
