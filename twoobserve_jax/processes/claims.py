"""Who compiles which executable, among the worker processes of one run: the compiler a
worker's programs are given (``engine.Program.compiler``).

The workers build the same programs (equal shards; seeds and hyperparameters are
arguments), so their chunks' executables and the initial state's are the same. A worker
claims one (creates a file exclusively) before compiling it and marks it compiled after, so
the persistent compilation cache holds it; the others then load it as a cache hit instead of
compiling it again at the same time, and while they wait compile a spare executable nobody
has claimed. Before its initial state a worker takes the first chunk's executable if it is
unclaimed: that is the longest compile a run waits for. Only active with the persistent cache
on (without it another worker's compile saves this one nothing). Executables are not passed
between processes (docs/speed.md says why).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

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

    def compile(self, what: str, build: Callable, spare: dict[str, Callable]):
        """``build()``'s executable ``what``: compiled here if this process claims it first,
        else loaded from the persistent cache once its claimer has compiled it; ``spare``
        (name -> build) are the program's other executables this process may compile
        meanwhile."""
        if not self.active:
            return build()
        if what == "init":
            self._compile_spare(dict(list(spare.items())[:1]))
        while True:
            if self.compiled(what):
                return build()  # a cache hit
            if self.claim(what):
                executable = build()
                self.mark_compiled(what)
                return executable
            if not self._compile_spare(spare):
                time.sleep(0.02)

    def _compile_spare(self, spare: dict[str, Callable]) -> bool:
        """Compile one of ``spare`` that nobody has claimed; False if there is none."""
        for name, build in spare.items():
            if self.claim(name):
                build()
                self.mark_compiled(name)
                return True
        return False
