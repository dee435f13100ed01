"""JAX's persistent compilation cache, so a second run of the same program skips compiling.

XLA:CPU compiles for the CPU it runs on, and JAX's cache key holds ``XLA_FLAGS`` but not the
CPU: a cache shared by machines of different CPUs (a cluster's home folder) would hand one
CPU's executables to another. So the cache keeps one folder per instruction-set level
(``primitives.backend.instruction_set``)."""

from __future__ import annotations

import os
from pathlib import Path

from twoobserve_jax.primitives.backend import instruction_set

DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "twoobserve_jax"


def cache_folder(directory: str | os.PathLike | None = None) -> Path:
    """The folder this process's programs are cached in: LEVEL under ``directory`` (default:
    $TWOOBSERVE_CACHE or ~/.cache/twoobserve_jax)."""
    return Path(directory or os.environ.get("TWOOBSERVE_CACHE", DEFAULT_CACHE)) / instruction_set()


def enable_compilation_cache(directory: str | os.PathLike | None = None) -> Path:
    """Turn the cache on in :func:`cache_folder` for every program, however fast it compiled."""
    return use_cache_folder(cache_folder(directory))


def use_cache_folder(path: str | os.PathLike) -> Path:
    """Turn the cache on in ``path`` itself (a worker process takes its parent's folder)."""
    import jax

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
