"""The XLA:CPU setting the engine relies on, applied when the package is imported, and the
instruction-set level XLA:CPU compiles for (what a run's bits depend on, docs/reproducibility.md).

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
import platform
import re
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


# x86-64 levels, lowest first, as ``--xla_cpu_max_isa`` names them, and the CPU flags (as
# Linux's /proc/cpuinfo spells them) each needs.
X86_LEVELS = ("SSE4_2", "AVX", "AVX2", "AVX512")
X86_FLAGS = {"SSE4_2": {"sse4_2"}, "AVX": {"avx"}, "AVX2": {"avx2", "fma"},
             "AVX512": {"avx512f", "avx512bw", "avx512dq", "avx512vl"}}


def cpu_level(flags: set[str]) -> str:
    """The highest of X86_LEVELS whose flags are all in ``flags`` (and every lower one's)."""
    level = "below SSE4_2"
    for name in X86_LEVELS:
        if not X86_FLAGS[name] <= flags:
            break
        level = name
    return level


def _cpu_flags() -> set[str] | None:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return None


def instruction_set(xla_flags: str | None = None) -> str:
    """The level XLA:CPU compiles this process's programs for: on x86-64 the CPU's highest
    level of X86_LEVELS, lowered to ``--xla_cpu_max_isa`` where ``XLA_FLAGS`` sets it (XLA
    reads it when the process's CPU client starts); elsewhere the machine's name (``aarch64``),
    and ``x86_64`` where the CPU's flags cannot be read."""
    machine = platform.machine().lower()
    if machine not in ("x86_64", "amd64"):
        return machine or "unknown"
    flags = _cpu_flags()
    if flags is None:
        return "x86_64"
    level = cpu_level(flags)
    given = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
    cap = re.search(r"--xla_cpu_max_isa=(\w+)", given)
    if cap and cap.group(1).upper() in X86_LEVELS and level in X86_LEVELS:
        level = min(level, cap.group(1).upper(), key=X86_LEVELS.index)
    return level
