"""The four learners behind one interface (:class:`~twoobserve_jax.learners.base.Learner`).

``make_learner(name, tables, **static)`` builds one; ``sizes(map)`` reports how
many values each learns on a map (the paper's Section 4 table).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

from twoobserve_jax.learners.base import HPARAM_SPECS, Decision, HParams, Learner
from twoobserve_jax.learners.tabular import make_il, make_js, make_mmdp
from twoobserve_jax.learners.twoobserve import (DANGER_MODES, FALLBACKS, FEEDBACKS,
                                                make_twoobserve)
from twoobserve_jax import gla, glanet
from twoobserve_jax.options import LEARNER_NAMES


def _network(value):
    """'single' or canonical layer widths ('4-1'); raises ValueError with the rule."""
    if isinstance(value, glanet.GlaModel) or value == "single":
        return value
    return "-".join(str(w) for w in glanet.parse_widths(value))


LEARNERS = {"il": make_il, "js": make_js, "mmdp": make_mmdp, "2observe": make_twoobserve}
assert tuple(LEARNERS) == LEARNER_NAMES

# The array hyperparameters (HPARAM_SPECS) each learner reads; another is refused.
Q_PARAMS = ("alpha", "epsilon", "gamma")
HYPERPARAMETERS = {"il": Q_PARAMS, "js": Q_PARAMS, "mmdp": Q_PARAMS,
                   "2observe": (*Q_PARAMS, "lam", "K", "L")}

class Option(NamedTuple):
    """A static option: ``allowed``, the strings (other objects, e.g. a user's FeatureMap,
    pass through the API) or a function that returns the option's canonical value or raises
    ValueError; its ``default``; and ``rule``, what it allows in words."""

    allowed: tuple | Callable
    default: str
    rule: str


def _one_of(names: tuple, default: str) -> Option:
    return Option(names, default, "one of " + ", ".join(names))


# Static options per learner, the one home of their defaults and allowed values.
STATIC_OPTIONS = {
    "il": {},
    "js": {},
    "mmdp": {},
    "2observe": {
        "danger": _one_of(DANGER_MODES, "possible"),
        "features": _one_of(("distance", "onehot"), "distance"),
        "fallback": _one_of(FALLBACKS, "swap"),
        "gla_network": Option(_network, "single", "'single' or layer widths such as 4-1 (the "
                                                  "last 1: the decision unit)"),
        "gla_optimizer": Option(gla.check_optimizer, "eq5",
                                f"one of {', '.join(gla.OPTIMIZERS)}, or an optax "
                                f"transformation (API)"),
        "gla_feedback": _one_of(FEEDBACKS, "danger")},
}


def static_defaults(name: str) -> dict:
    """The default of every static option of learner ``name``."""
    return {option: spec.default for option, spec in STATIC_OPTIONS[name].items()}


def make_learner(name: str, tables, dtype="float32", **static) -> Learner:
    """A learner by registry name with its static options (e.g. danger=, features=).

    ``dtype``: the arithmetic of its Q tables and GLA parameters, 'float32' or 'float64'
    (float64 needs 64-bit JAX types: build and run it inside ``jax.enable_x64(True)``, as
    ``api.run_experiment`` does)."""
    import jax
    import jax.numpy as jnp

    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}: use one of {', '.join(LEARNERS)}")
    unknown = set(static) - set(STATIC_OPTIONS[name])
    if unknown:
        raise ValueError(f"learner {name!r} has no option(s) {', '.join(sorted(unknown))}")
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype={dtype}: use float32 or float64")
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype=float64 needs 64-bit JAX types: make and run the learner inside "
                         "`with jax.enable_x64(True):`")
    return LEARNERS[name](tables, dtype=dtype, **{**static_defaults(name), **static})


def sizes(grid_or_tables) -> dict[str, dict[str, int]]:
    """Learned values per learner on a map: {learner: {component: count, ..., "total": n}}.

    Takes a GridMap (or a map name/path) or its EnvTables."""
    from twoobserve_jax.env import EnvTables, build_tables
    from twoobserve_jax.gridmap import load_map

    tables = grid_or_tables if isinstance(grid_or_tables, EnvTables) else build_tables(
        load_map(grid_or_tables))
    out = {}
    for name in LEARNERS:
        learner = make_learner(name, tables)
        out[name] = {**learner.value_counts, "total": learner.n_values}
    return out


__all__ = ["HPARAM_SPECS", "HYPERPARAMETERS", "Decision", "HParams", "Learner", "LEARNERS",
           "Option", "STATIC_OPTIONS", "make_learner", "sizes", "static_defaults"]
