"""Experiment configuration: resolving and validating hyperparameters and grids.

Everything here runs before anything compiles, so bad input fails fast with
a :class:`ConfigError` (a ``ValueError``) that names what was wrong.

A grid is the Cartesian product of the values given per name, in row-major
order of the names as given (the last name varies fastest). Array
hyperparameters (``HPARAM_SPECS``) become per-lane leaves of one program;
static options (a learner's ``STATIC_OPTIONS``) select the program.
"""

from __future__ import annotations

import itertools
from typing import Any, Mapping, Sequence

from twoobserve_jax.learners import HPARAM_SPECS, LEARNERS, STATIC_OPTIONS

DEFAULT_STATIC = {"danger": "possible", "features": "distance", "fallback": "swap",
                  "gla_network": "single", "gla_optimizer": "eq5", "gla_feedback": "danger"}


# The arithmetic of Q tables, GLA parameters and hyperparameters. float64 is the default: SPEC's
# arithmetic is real arithmetic, and XLA:CPU flushes float32 subnormals to zero, which can make
# il's traps much longer (results/traps.md).
DTYPES = ("float64", "float32")
DEFAULT_DTYPE = "float64"


class ConfigError(ValueError):
    """Bad experiment input, found before any compute starts."""


def check_learner(learner: str) -> None:
    if learner not in LEARNERS:
        raise ConfigError(f"unknown learner {learner!r}: use one of {', '.join(LEARNERS)}")


def known_names(learner: str) -> list[str]:
    return [*HPARAM_SPECS, *STATIC_OPTIONS[learner]]


def coerce(learner: str, name: str, value: Any) -> Any:
    """A hyperparameter value converted and range-checked (strings from the CLI accepted)."""
    if name in HPARAM_SPECS:
        _, description, check, rule = HPARAM_SPECS[name]
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name}={value!r}: {description} must be a number") from None
        if not check(number):
            raise ConfigError(f"{name}={value!r} is out of range: {description} must be {rule}")
        return number
    if name in STATIC_OPTIONS[learner]:
        allowed = STATIC_OPTIONS[learner][name]
        if callable(allowed):
            try:
                return allowed(value)
            except ValueError as err:
                raise ConfigError(str(err)) from None
        if isinstance(value, str) and value not in allowed:
            raise ConfigError(f"{name}={value!r}: use one of {', '.join(allowed)}")
        return value
    others = [n for lr, opts in STATIC_OPTIONS.items() if lr != learner for n in opts]
    hint = " (an option of another learner)" if name in others else ""
    raise ConfigError(f"unknown hyperparameter {name!r} for learner {learner!r}{hint}: "
                      f"known are {', '.join(known_names(learner))}")


def resolve_points(learner: str, fixed: Mapping[str, Any] | None = None,
                   grid: Mapping[str, Sequence[Any]] | None = None) -> list[dict[str, Any]]:
    """Every grid point's full hyperparameters (defaults, then ``fixed``, then the grid's values),
    in row-major order of ``grid``'s keys."""
    check_learner(learner)
    fixed, grid = dict(fixed or {}), dict(grid or {})
    base = {name: spec[0] for name, spec in HPARAM_SPECS.items()}
    base.update({k: v for k, v in DEFAULT_STATIC.items() if k in STATIC_OPTIONS[learner]})
    for name, value in fixed.items():
        base[name] = coerce(learner, name, value)
    for name, values in grid.items():
        if name in fixed:
            raise ConfigError(f"{name} is given both as a fixed value and as a grid")
        values = list(values) if not isinstance(values, str) else [values]
        if not values:
            raise ConfigError(f"the grid over {name} is empty")
        grid[name] = [coerce(learner, name, v) for v in values]
    names = list(grid)
    points = [{**base, **dict(zip(names, combo))} for combo in itertools.product(*grid.values())]
    for point in points:
        feedback = point.get("gla_feedback")
        if feedback in ("return", "return_baseline") and point["gamma"] >= 1.0:
            raise ConfigError(f"gla_feedback={feedback} needs gamma < 1: the return is scaled "
                              f"by (1 - gamma) / 20 into [-1, 1]; got gamma={point['gamma']}")
    return points


def static_key(learner: str, point: Mapping[str, Any]) -> tuple:
    """The static options of a grid point, as a hashable key (points with one key share a program)."""
    return tuple((name, point[name]) for name in STATIC_OPTIONS[learner])


def check_dtype(dtype) -> None:
    if str(dtype) not in DTYPES:
        raise ConfigError(f"dtype={dtype!r}: use one of {', '.join(DTYPES)}")


def check_episodes_end(points: Sequence[Mapping[str, Any]], max_steps: int | None) -> None:
    """Without a step cap every lane must be able to reach its goal: a greedy policy
    (epsilon = 0) can cycle forever, so that is refused."""
    if max_steps is not None:
        return
    greedy = sorted({p["epsilon"] for p in points if p["epsilon"] <= 0.0})
    if greedy:
        raise ConfigError("epsilon=0 with unbounded episodes (no --max-steps) can loop forever: "
                          "a greedy policy may never reach the goal; set a step cap "
                          "(--max-steps N / max_steps=N) or epsilon > 0")


def check_counts(seeds: Sequence[int], episodes: int, max_steps: int | None) -> None:
    if len(seeds) < 1:
        raise ConfigError("seeds must be >= 1")
    if any(int(s) < 0 or int(s) >= 2**32 for s in seeds):
        raise ConfigError("seeds must be integers in [0, 2**32)")
    if len(set(int(s) for s in seeds)) != len(seeds):
        raise ConfigError("seeds must be distinct")
    if int(episodes) < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    if max_steps is not None and int(max_steps) < 1:
        raise ConfigError(f"max_steps must be >= 1 (or absent: unbounded episodes), got "
                          f"{max_steps}")


def describe(value):
    """An option as JSON: numbers and strings as they are, an object (a user's FeatureMap) by
    its name, an optax transformation by its update function, else its repr."""
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    if callable(getattr(value, "init", None)) and callable(getattr(value, "update", None)):
        from twoobserve_jax.gla import describe_optimizer
        return describe_optimizer(value)
    return getattr(value, "name", None) or repr(value)
