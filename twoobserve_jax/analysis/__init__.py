"""Reading results: statistics, the report of a result directory, and figures.

``statistics`` has the moving averages, IQM / mean / median with bootstrap intervals and the
settling point; ``report`` turns a result directory into tables and curves; ``plots`` draws
figures from arrays; ``gla_distance`` reads what 2observe's GLAs learned by distance. No JAX
at import (``gla_distance`` loads the GLA layer when it evaluates one): a reader's machine
needs none to look at results.
"""



def __getattr__(name):
    """``twoobserve_jax.analysis`` was one module: a name of its statistics is refused with
    its new place (a submodule is found as usual)."""
    import importlib

    statistics = importlib.import_module(f"{__name__}.statistics")
    if hasattr(statistics, name) and not name.startswith("_"):
        raise ImportError(f"twoobserve_jax.analysis.{name} moved to "
                          f"twoobserve_jax.analysis.statistics.{name}", name=name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
