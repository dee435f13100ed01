"""twoobserve-jax: the 2observe multi-agent learning experiments as pure JAX functions."""

__version__ = "0.1.0"

from twoobserve_jax.gridmap import BUNDLED_MAPS, GridMap, MapError, load_map, parse_map  # noqa: E402

__all__ = ["BUNDLED_MAPS", "GridMap", "MapError", "load_map", "parse_map", "__version__"]
