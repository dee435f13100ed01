"""The learners behind one interface (:class:`~twoobserve_jax.learners.base.Learner`).

``make_learner(name, tables, **static)`` builds one; ``sizes(map)`` reports how
many values each learns on a map (the paper's Section 4 table).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

from twoobserve_jax.learners import gla, glanet
from twoobserve_jax.learners.base import HPARAM_SPECS, Decision, HParams, Learner
from twoobserve_jax.learners.cq import LEARN_PRIOR, INDEX_LIMIT, make_cq
from twoobserve_jax.learners.loc import make_loc
from twoobserve_jax.learners.tabular import make_il, make_js, make_mmdp
from twoobserve_jax.learners.twoobserve import (DANGER_MODES, FALLBACKS, FEEDBACKS,
                                                make_twoobserve)
from twoobserve_jax.options import DEFAULT_DTYPE, LEARNER_NAMES


def _network(value):
    """'single' or canonical layer widths ('4-1'); raises ValueError with the rule."""
    if isinstance(value, glanet.GlaModel) or value == "single":
        return value
    return "-".join(str(w) for w in glanet.parse_widths(value))


LEARNERS = {"il": make_il, "js": make_js, "mmdp": make_mmdp, "2observe": make_twoobserve,
            "cq": make_cq, "loc": make_loc}
assert tuple(LEARNERS) == LEARNER_NAMES

# The array hyperparameters (HPARAM_SPECS) each learner reads; another is refused.
Q_PARAMS = ("alpha", "epsilon", "gamma")
HYPERPARAMETERS = {"il": Q_PARAMS, "js": Q_PARAMS, "mmdp": Q_PARAMS,
                   "2observe": (*Q_PARAMS, "lam", "K", "L"), "cq": Q_PARAMS,
                   "loc": (*Q_PARAMS, "coordinate_cost")}
# Hyperparameters that a learner's static tables are built from: each value of one is its own
# program (cq's single-agent prior is value iteration with the run's gamma).
TABLE_HYPERPARAMETERS = {"cq": ("gamma",)}

class Option(NamedTuple):
    """A static option: ``allowed``, the strings (other objects, e.g. a user's FeatureMap,
    pass through the API) or a function that returns the option's canonical value or raises
    ValueError; its ``default``; and ``rule``, what it allows in words."""

    allowed: tuple | Callable
    default: Any
    rule: str


def _one_of(names: tuple, default: str) -> Option:
    return Option(names, default, "one of " + ", ".join(names))


def _integer(default: int, low: int, high: int, what: str) -> Option:
    def check(value):
        try:
            number = int(str(value))
        except ValueError:
            raise ValueError(f"{what} must be an integer in [{low}, {high}]") from None
        if not low <= number <= high:
            raise ValueError(f"{what} must be an integer in [{low}, {high}]")
        return number
    return Option(check, default, f"an integer in [{low}, {high}]: {what}")


def _number(default: float, low: float, high: float, what: str, open_low: bool = False) -> Option:
    left = "(" if open_low else "["

    def check(value):
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{what} must be a number in {left}{low}, {high}]") from None
        if not (low < number if open_low else low <= number) or not number <= high:
            raise ValueError(f"{what} must be a number in {left}{low}, {high}]")
        return number
    return Option(check, default, f"a number in {left}{low}, {high}]: {what}")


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
    "cq": {
        "window": _integer(20, 2, 1000, "the detection windows' length N"),
        "min_samples": _integer(10, 2, 1000, "the samples a window needs before it is tested"),
        "significance": _number(0.01, 0.0, 0.5, "the t-test's level", open_low=True),
        "reward_noise": _number(0.0, 0.0, 1e6, "the deviation of Gaussian noise on the "
                                               "rewards cq observes"),
        "learn_prior": _one_of(LEARN_PRIOR, "off"),
        "flag_capacity": _integer(256, 1, INDEX_LIMIT, "flagged (cell, action) pairs per "
                                                        "agent"),
        "context_capacity": _integer(4096, 1, INDEX_LIMIT, "stage-two sample windows per "
                                                            "agent"),
        "augment_capacity": _integer(256, 1, INDEX_LIMIT, "augmented states per agent")},
    "loc": {},
}


def static_defaults(name: str) -> dict:
    """The default of every static option of learner ``name``."""
    return {option: spec.default for option, spec in STATIC_OPTIONS[name].items()}


def make_learner(name: str, tables, dtype=DEFAULT_DTYPE, **static) -> Learner:
    """A learner by registry name with its static options (e.g. danger=, features=).

    ``dtype``: the arithmetic of its Q tables and GLA parameters, 'float64' (the default) or
    'float32' (float64 needs 64-bit JAX types: build and run it inside
    ``jax.enable_x64(True)``, as ``api.run_experiment`` does)."""
    import jax
    import jax.numpy as jnp

    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}: use one of {', '.join(LEARNERS)}")
    unknown = set(static) - set(STATIC_OPTIONS[name]) - set(TABLE_HYPERPARAMETERS.get(name, ()))
    if unknown:
        raise ValueError(f"learner {name!r} has no option(s) {', '.join(sorted(unknown))}")
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype={dtype}: use float32 or float64")
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype=float64 needs 64-bit JAX types: make and run the learner inside "
                         "`with jax.enable_x64(True):`")
    table_params = {p: HPARAM_SPECS[p][0] for p in TABLE_HYPERPARAMETERS.get(name, ())}
    return LEARNERS[name](tables, dtype=dtype,
                          **{**table_params, **static_defaults(name), **static})


def sizes(grid_or_tables) -> dict[str, dict[str, int]]:
    """Learned values per learner on a map: {learner: {component: count, ..., "total": n}}.

    Takes a GridMap (or a map name/path) or its EnvTables."""
    from twoobserve_jax.world.mapfile import load_map
    from twoobserve_jax.world.tables import EnvTables, build_tables

    tables = grid_or_tables if isinstance(grid_or_tables, EnvTables) else build_tables(
        load_map(grid_or_tables))
    out = {}
    for name in LEARNERS:
        learner = make_learner(name, tables, dtype="float32")  # counts: any dtype
        out[name] = {**learner.value_counts, "total": learner.n_values}
    return out


__all__ = ["HPARAM_SPECS", "HYPERPARAMETERS", "Decision", "HParams", "Learner", "LEARNERS",
           "Option", "STATIC_OPTIONS", "TABLE_HYPERPARAMETERS", "make_learner", "sizes",
           "static_defaults"]
