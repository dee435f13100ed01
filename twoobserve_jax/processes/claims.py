"""Who compiles which executable, among the worker processes of one run.

The workers build the same programs (equal shards; seeds and hyperparameters are
arguments), so their chunks' executables and the initial state's are the same. A worker
claims one (creates a file exclusively) before compiling it and marks it compiled after, so
the persistent compilation cache holds it; the others then load it as a cache hit instead of
compiling it again at the same time. Only active with the persistent cache on. (Passing the
executables themselves, serialized, lost a kernel now and then: "Function
broadcast_multiply_fusion.1 not found".)
"""

from __future__ import annotations

import os
from pathlib import Path

import jax


class CompileClaims:
    """The claims of one program (``name``, the same in every worker) in a run's directory."""

    def __init__(self, directory, name: str):
        self.directory, self.name = Path(directory), name

    def _path(self, what: str, suffix: str) -> Path:
        return self.directory / f"{self.name}-{what}.{suffix}"

    @property
    def active(self) -> bool:
        """Whether compiles are coordinated: the persistent compilation cache is on (without
        it another worker's compile saves this one nothing)."""
        return bool(jax.config.jax_enable_compilation_cache
                    and jax.config.jax_compilation_cache_dir)

    def claim(self, what: str) -> bool:
        """True if this process is the first to claim ``what``."""
        try:
            os.close(os.open(self._path(what, "claim"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return False
        return True

    def mark_compiled(self, what: str) -> None:
        self._path(what, "compiled").touch()

    def compiled(self, what: str) -> bool:
        """Whether the worker that claimed ``what`` has compiled it (into the cache)."""
        return self._path(what, "compiled").exists()
