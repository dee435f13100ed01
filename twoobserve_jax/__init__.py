"""twoobserve-jax: the 2observe multi-agent learning experiments as pure JAX functions."""

__version__ = "0.1.0"

# Before anything creates JAX's CPU client: small chunks' blocks compile into one kernel.
from twoobserve_jax.primitives import backend as _backend  # noqa: E402,F401

from twoobserve_jax.world.gridmap import BUNDLED_MAPS, GridMap, MapError, load_map, parse_map  # noqa: E402

__all__ = ["BUNDLED_MAPS", "GridMap", "MapError", "load_map", "parse_map", "__version__"]
