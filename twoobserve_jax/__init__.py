"""twoobserve-jax: the 2observe multi-agent learning experiments as pure JAX functions.

The package is in layers (docs/architecture.md). A module of the flat tree before them
(``twoobserve_jax.results``, ``twoobserve_jax.env``, ...) is refused on import with its new
name (``MOVED``), until version ``MOVED_UNTIL``, which removes these messages.
"""

import importlib.abc
import sys

__version__ = "0.1.0"

# Before anything creates JAX's CPU client: small chunks' blocks compile into one kernel.
from twoobserve_jax.primitives import backend as _backend  # noqa: E402,F401
from twoobserve_jax.world.gridmap import BUNDLED_MAPS, GridMap, MapError  # noqa: E402
from twoobserve_jax.world.mapfile import load_map, parse_map  # noqa: E402

# The flat tree's modules and where each went; the version that stops naming them.
MOVED_UNTIL = "0.3.0"
MOVED = {
    "backend": "primitives.backend", "rng": "primitives.rng", "writes": "primitives.writes",
    "gridmap": "world.gridmap", "dynamics": "world.dynamics",
    "env": "world.env (the step) and twoobserve_jax.world.tables (build_tables)",
    "gla": "learners.gla", "glanet": "learners.glanet", "features": "learners.features",
    "cache": "run.compile_cache", "outputs": "files.outputs", "reading": "files.reading",
    "results": "files.results", "checkpoint": "files.checkpoint",
    "report": "analysis.report", "plots": "analysis.plots", "config": "run.config",
    "experiment": "run.experiment", "memory": "run.memory", "host": "run.host",
    "execution": "run.execution", "progress": "run.progress", "protocol": "protocols.common",
    "paper": "protocols.paper", "suite": "protocols.suite", "commands": "cli.commands",
}


class _MovedModules(importlib.abc.MetaPathFinder):
    """Refuses an import of a moved module with an error that names its new place."""

    def find_spec(self, fullname, path=None, target=None):
        prefix, _, name = fullname.partition(".")
        if prefix == __name__ and name in MOVED:
            raise ModuleNotFoundError(f"{fullname} moved to {__name__}.{MOVED[name]} (this "
                                      f"notice goes in {MOVED_UNTIL})", name=fullname)
        return None


if not any(isinstance(finder, _MovedModules) for finder in sys.meta_path):
    sys.meta_path.insert(0, _MovedModules())


def __getattr__(name):
    """``from twoobserve_jax import results`` and the like: refused with the new place."""
    if name in MOVED:
        raise ImportError(f"{__name__}.{name} moved to {__name__}.{MOVED[name]} (this notice "
                          f"goes in {MOVED_UNTIL})", name=name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["BUNDLED_MAPS", "GridMap", "MapError", "load_map", "parse_map", "__version__"]
