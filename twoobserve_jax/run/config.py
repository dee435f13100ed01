"""Experiment configuration: resolving and validating hyperparameters, grids and counts.

Everything here runs before anything compiles, so bad input fails fast with a
:class:`ConfigError` (a ``ValueError``) that names the flag or parameter, the value given and
what is allowed.

A grid is the Cartesian product of the values given per name, in row-major order of the names
as given (the last name varies fastest). Array hyperparameters (``HPARAM_SPECS``, those a
learner reads: ``HYPERPARAMETERS``) become per-lane leaves of one program; static options (a
learner's ``STATIC_OPTIONS``, which hold their defaults) select the program.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Mapping, Sequence

import numpy as np

from twoobserve_jax.learners import (HPARAM_SPECS, HYPERPARAMETERS, LEARNERS, STATIC_OPTIONS,
                                     TABLE_HYPERPARAMETERS, static_defaults)

from twoobserve_jax.shards import check_shard
from twoobserve_jax.options import (DEFAULT_DTYPE, DEFAULT_EVALUATION_EPISODES,  # noqa: F401
                                    DTYPES, MAX_EVALUATION_EPISODES, SEED_LIMIT, ConfigError,
                                    describe)


def check_learner(learner: str) -> None:
    if learner not in LEARNERS:
        raise ConfigError(f"learner={learner!r}: use one of {', '.join(LEARNERS)}")


def known_names(learner: str) -> list[str]:
    """The parameters learner ``learner`` takes: its hyperparameters, then its static options."""
    return [*HYPERPARAMETERS[learner], *STATIC_OPTIONS[learner]]


def describe_allowed(learner: str, name: str) -> str:
    """What parameter ``name`` of ``learner`` allows, in words."""
    if name in HPARAM_SPECS:
        return HPARAM_SPECS[name][3]
    return STATIC_OPTIONS[learner][name].rule


def coerce(learner: str, name: str, value: Any) -> Any:
    """A parameter value converted and range-checked (strings from the CLI accepted)."""
    if name in HYPERPARAMETERS[learner]:
        _, description, check, rule = HPARAM_SPECS[name]
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name}={value}: {description} must be a number, {rule}") \
                from None
        if not math.isfinite(number) or not check(number):
            raise ConfigError(f"{name}={value} is out of range: {description} must be {rule}")
        return number
    if name in STATIC_OPTIONS[learner]:
        allowed = STATIC_OPTIONS[learner][name].allowed
        if callable(allowed):
            try:
                return allowed(value)
            except ValueError as err:
                raise ConfigError(f"{name}={value}: {err}") from None
        if isinstance(value, str) and value not in allowed:
            raise ConfigError(f"{name}={value}: use one of {', '.join(allowed)}")
        return value
    others = sorted({lr for lr in LEARNERS if lr != learner
                     and name in (*HYPERPARAMETERS[lr], *STATIC_OPTIONS[lr])})
    hint = f" (a parameter of {', '.join(others)})" if others else ""
    raise ConfigError(f"{name}: learner {learner} has no parameter {name!r}{hint}; its "
                      f"parameters are {', '.join(known_names(learner))} "
                      f"(`twoobserve params {learner}`)")


def is_integer(value) -> bool:
    """An int or a NumPy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_mappings(params, grid) -> None:
    """``params`` a mapping of name -> value, ``grid`` of name -> a sequence of values."""
    for option, value in (("params", params), ("grid", grid)):
        if value is not None and not isinstance(value, Mapping):
            raise ConfigError(f"{option}={value!r}: a dict of parameter name -> "
                              f"{'value' if option == 'params' else 'list of values'}")
    for name, values in (grid or {}).items():
        if isinstance(values, (str, bytes)) or not isinstance(values, (Sequence, np.ndarray)):
            raise ConfigError(f"grid={{{name!r}: {values!r}}}: an axis is a list of values, "
                              f"e.g. {{{name!r}: [{values!r}]}}")


def _grid_values(name: str, values) -> list:
    values = [values] if isinstance(values, str) else list(values)
    if not values:
        raise ConfigError(f"grid={name}: the grid is empty")
    return values


def count_points(learner: str, grid: Mapping[str, Sequence[Any]] | None) -> int:
    """How many grid points ``grid`` makes (nothing is built)."""
    check_learner(learner)
    count = 1
    for name, values in (grid or {}).items():
        count *= len(_grid_values(name, values))
    return count


def resolve_points(learner: str, fixed: Mapping[str, Any] | None = None,
                   grid: Mapping[str, Sequence[Any]] | None = None) -> list[dict[str, Any]]:
    """Every grid point's full parameters (defaults, then ``fixed``, then the grid's values),
    in row-major order of ``grid``'s keys."""
    check_learner(learner)
    fixed, grid = dict(fixed or {}), dict(grid or {})
    base = {name: HPARAM_SPECS[name][0] for name in HYPERPARAMETERS[learner]}
    base.update(static_defaults(learner))
    for name, value in fixed.items():
        base[name] = coerce(learner, name, value)
    for name, values in grid.items():
        if name in fixed:
            raise ConfigError(f"{name} is given both by --set and by --grid")
        grid[name] = [coerce(learner, name, v) for v in _grid_values(name, values)]
        seen = set()
        for value in grid[name]:
            key = describe(value)
            if key in seen:
                raise ConfigError(f"grid={name}: the value {key} is given twice; each grid "
                                  f"value must be distinct")
            seen.add(key)
    names = list(grid)
    points = [{**base, **dict(zip(names, combo))} for combo in itertools.product(*grid.values())]
    for point in points:
        feedback = point.get("gla_feedback")
        if feedback in ("return", "return_baseline") and point["gamma"] >= 1.0:
            raise ConfigError(f"gla_feedback={feedback} needs gamma < 1: the return is scaled "
                              f"by (1 - gamma) / 20 into [-1, 1]; got gamma={point['gamma']}")
    return points


def static_key(learner: str, point: Mapping[str, Any]) -> tuple:
    """The static options of a grid point and the hyperparameters its learner's static tables
    are built from, as a hashable key (points with one key share a program)."""
    return tuple((name, point[name]) for name in (*STATIC_OPTIONS[learner],
                                                  *TABLE_HYPERPARAMETERS.get(learner, ())))


def check_dtype(dtype) -> None:
    if str(dtype) not in DTYPES:
        raise ConfigError(f"dtype={dtype!r}: use one of {', '.join(DTYPES)}")


def check_episodes_end(points: Sequence[Mapping[str, Any]], max_steps: int | None) -> None:
    """Without a step cap every lane must be able to reach its goal: a greedy policy
    (epsilon = 0) can cycle forever, so that is refused."""
    if max_steps is not None:
        return
    if any(p.get("epsilon", 1.0) <= 0.0 for p in points):
        raise ConfigError("epsilon=0 with unbounded episodes can loop forever: a greedy "
                          "policy may never reach the goal; set a step cap (--max-steps N, "
                          "max_steps=N in the API) or epsilon > 0")


def check_seed_count(count: int) -> None:
    """The one check of a number of seeds."""
    if count < 1:
        raise ConfigError(f"seeds={count}: the number of seeds must be >= 1")


def seed_range(first_seed: int, seeds: int) -> range:
    """Seeds ``first_seed`` .. ``first_seed + seeds - 1``, checked by their ends."""
    check_seed_count(seeds)
    if first_seed < 0 or first_seed + seeds > SEED_LIMIT:
        raise ConfigError(f"first_seed={first_seed} seeds={seeds}: seeds {first_seed}.."
                          f"{first_seed + seeds - 1} must lie in [0, 2**32)")
    return range(first_seed, first_seed + seeds)


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``--shard I/N`` as (I, N), checked (None for no shard)."""
    if text is None:
        return None
    index, sep, count = text.partition("/")
    try:
        if not sep:
            raise ConfigError
        return check_shard((index, count))
    except ConfigError:
        raise ConfigError(f"--shard {text}: expected I/N with integers N >= 1 and "
                          f"0 <= I < N, e.g. 0/4") from None


def check_counts(seeds: Sequence[int], episodes: int, max_steps: int | None) -> None:
    """The counts and the seeds: a ``range`` of seeds is checked by its ends (nothing in
    proportion to it), seeds given one by one each (integers in [0, 2**32), distinct)."""
    check_seed_count(len(seeds))
    if not is_integer(episodes):
        raise ConfigError(f"episodes={episodes!r}: the episodes per seed are an integer >= 1")
    if max_steps is not None and not is_integer(max_steps):
        raise ConfigError(f"max_steps={max_steps!r}: the step cap is an integer >= 1, or None "
                          f"for unbounded episodes")
    if isinstance(seeds, range):
        if seeds.start < 0 or seeds[-1] >= SEED_LIMIT:
            raise ConfigError(f"seeds=range({seeds.start}, {seeds.stop}): seeds "
                              f"{seeds.start}..{seeds[-1]} must lie in [0, 2**32)")
    else:
        bad = [s for s in seeds if not 0 <= int(s) < SEED_LIMIT]
        if bad:
            raise ConfigError(f"seeds: {bad[0]} is not an integer in [0, 2**32)")
        if len(set(int(s) for s in seeds)) != len(seeds):
            raise ConfigError("seeds: each seed must be given once")
    if int(episodes) < 1:
        raise ConfigError(f"episodes={episodes}: must be >= 1")
    if max_steps is not None and int(max_steps) < 1:
        raise ConfigError(f"max_steps={max_steps}: must be >= 1 (or None: unbounded "
                          f"episodes)")


def check_time_budget(seconds) -> float | None:
    """A run's time budget: None (no limit) or a number of seconds > 0; infinity is None."""
    if seconds is None:
        return None
    try:
        value = float(seconds)
    except (TypeError, ValueError):
        value = math.nan
    if not value > 0:
        raise ConfigError(f"time_budget={seconds!r}: the seconds each program may run must be "
                          f"a number > 0 (None or inf: no limit)")
    return None if math.isinf(value) else value


def check_evaluation(episodes) -> int:
    """The greedy evaluation's episodes per lane: an integer in [0, MAX_EVALUATION_EPISODES]."""
    try:
        count = int(episodes)
    except (TypeError, ValueError):
        count = -1
    if count != episodes or not 0 <= count <= MAX_EVALUATION_EPISODES:
        raise ConfigError(f"evaluation_episodes={episodes!r}: the greedy evaluation's episodes "
                          f"per seed must be an integer in [0, {MAX_EVALUATION_EPISODES:,}] "
                          f"(0: no evaluation)")
    return count
