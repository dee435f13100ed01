"""What an experiment is, validated before anything compiles: the map, the learner, the seeds,
the grid points and the protocol. Everything downstream (one process, its workers, a
checkpoint, a result directory) reads the same ``Experiment``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import pickle
from typing import Any, Mapping, Sequence

import jax
import numpy as np

from twoobserve_jax.engine import BLOCK_STEPS, n_metrics
from twoobserve_jax import shards
from twoobserve_jax.options import (DEFAULT_DTYPE, DEFAULT_EPISODES, DEFAULT_EVALUATION_EPISODES,
                                    DEFAULT_SEEDS, ConfigError, describe)
from twoobserve_jax.run import config as cfg
from twoobserve_jax.world.gridmap import GridMap
from twoobserve_jax.world.mapfile import load_map


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A validated experiment: ``points`` are the grid points' full hyperparameters in
    row-major order of ``grid`` (name -> values as given); lane (g, s) is point g, seed s."""

    map: GridMap
    learner: str
    seeds: tuple[int, ...]
    episodes: int
    points: tuple[dict, ...]
    grid: dict
    max_steps: int | None = None
    dtype: str = DEFAULT_DTYPE
    save_tables: bool = False
    init_state: Mapping[str, Any] | None = None
    evaluation_episodes: int = DEFAULT_EVALUATION_EPISODES

    @property
    def n_lanes(self) -> int:
        return len(self.points) * len(self.seeds)

    @property
    def metrics_shape(self) -> tuple[int, int, int]:
        """The flat metrics array: [G * S, E, M] int64."""
        return (self.n_lanes, self.episodes, n_metrics(self.learner, self.map.n_agents))

    @functools.cached_property
    def fewest_steps(self) -> int:
        """A lower bound on the steps the run must take: lanes x episodes x the joint optimum
        (or the cap, if shorter), searched once; where the map is too large for that search,
        the longest single-agent shortest path. Real runs take several times it
        (exploration, the first episodes' search), trapped lanes far more."""
        from twoobserve_jax.world.facts import map_facts

        facts = map_facts(self.map)
        optimum = facts.joint_optimum
        if optimum is None:
            optimum = facts.fewest_steps
        shortest = max(1, optimum)
        if self.max_steps is not None:
            shortest = min(shortest, self.max_steps)
        return self.n_lanes * self.episodes * shortest

    def picklable(self) -> bool:
        """Whether it can be sent to a worker process (a user's FeatureMap or optax rule
        built from a lambda or closure cannot)."""
        try:
            pickle.dumps(self)
        except Exception:  # noqa: BLE001  (any pickling failure means: not sendable)
            return False
        return True

    def identity(self, shard: tuple[int, int] | None, workers: int) -> dict:
        """What a run is, as a checkpoint records it: a resume must match it exactly."""
        from twoobserve_jax import __version__

        initial = None
        if self.init_state is not None:
            digest = hashlib.sha256()
            for name in sorted(self.init_state):
                for leaf in jax.tree.leaves(self.init_state[name]):
                    digest.update(name.encode() + np.ascontiguousarray(leaf).tobytes())
            initial = digest.hexdigest()
        return {"learner": self.learner, "map": self.map.text, "seeds": list(self.seeds),
                "episodes": self.episodes, "max_steps": self.max_steps, "dtype": self.dtype,
                "points": [{k: describe(v) for k, v in p.items()} for p in self.points],
                "save_tables": bool(self.save_tables), "init_state": initial,
                "shard": None if shard is None else list(shard), "workers": workers,
                "block_steps": BLOCK_STEPS, "version": __version__,
                **({"shard_rule": shards.SHARD_RULE} if shard is not None or workers > 1
                   else {})}


def seed_range(seeds: int | Sequence[int]) -> Sequence[int]:
    """A count (seeds 0..S-1, as a range: nothing in proportion to it is built) or the seeds
    themselves, a sequence of integers (their range is checked by ``config.check_counts``)."""
    if cfg.is_integer(seeds):
        cfg.check_seed_count(int(seeds))
        return range(int(seeds))
    if isinstance(seeds, range):
        return seeds
    if isinstance(seeds, np.ndarray):
        integers = seeds.ndim == 1 and seeds.dtype.kind in "iu"
    else:
        integers = (isinstance(seeds, Sequence) and not isinstance(seeds, (str, bytes))
                    and all(cfg.is_integer(s) for s in seeds))
    if not integers:
        raise ConfigError(f"seeds={seeds!r}: give a count (an integer >= 1) or the seeds "
                              f"themselves (a sequence of integers)")
    return seeds


def prepare(map_or_path, learner: str, seeds: int | Sequence[int] = DEFAULT_SEEDS,
            episodes: int = DEFAULT_EPISODES,
            params: Mapping[str, Any] | None = None,
            grid: Mapping[str, Sequence[Any]] | None = None,
            max_steps: int | None = None, dtype: str = DEFAULT_DTYPE,
            save_tables: bool = False,
            init_state: Mapping[str, Any] | None = None,
            evaluation_episodes: int = DEFAULT_EVALUATION_EPISODES) -> Experiment:
    """Validate everything and resolve the grid, before any compile; sizes are checked from
    the counts first, so a huge request is refused before anything in proportion to it is
    built."""
    cfg.check_learner(learner)
    cfg.check_dtype(dtype)
    cfg.check_mappings(params, grid)
    seed_list = seed_range(seeds)
    n_points = cfg.count_points(learner, grid)
    cfg.check_counts(seed_list, episodes, max_steps)
    evaluation_episodes = cfg.check_evaluation(evaluation_episodes)
    grid_map = load_map(map_or_path)
    from twoobserve_jax.run import memory
    memory.check_map_tables(grid_map.n_free, learner)
    columns = n_metrics(learner, grid_map.n_agents)
    memory.check_metrics(n_points * len(seed_list) * int(episodes) * columns * 8,
                         what=f" ({n_points} grid point(s) x seeds={len(seed_list):,} x "
                              f"episodes={int(episodes):,}, 8 bytes for each of "
                              f"{columns} metrics)")
    points = cfg.resolve_points(learner, params, grid)
    cfg.check_episodes_end(points, max_steps)
    axes = {name: list(dict.fromkeys(p[name] for p in points)) for name in (grid or {})}
    return Experiment(map=grid_map, learner=learner, seeds=tuple(int(s) for s in seed_list),
                      episodes=int(episodes), points=tuple(points), grid=axes,
                      max_steps=max_steps, dtype=dtype, save_tables=bool(save_tables),
                      init_state=init_state, evaluation_episodes=evaluation_episodes)
