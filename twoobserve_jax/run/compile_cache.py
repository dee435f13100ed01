"""JAX's persistent compilation cache, so a second run of the same program skips compiling."""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "twoobserve_jax"


def enable_compilation_cache(directory: str | os.PathLike | None = None) -> Path:
    """Turn the cache on (default: $TWOOBSERVE_CACHE or ~/.cache/twoobserve_jax) for every
    program, however fast it compiled."""
    import jax

    path = Path(directory or os.environ.get("TWOOBSERVE_CACHE", DEFAULT_CACHE))
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
