"""A map's facts, searched once per map and process: its move tables (``dynamics.motion``),
each agent's shortest path, the fewest steps of an episode and the joint optimum.

``map_facts(grid)`` keeps them in the GridMap's own instance dictionary, so that every part of
a run (the loader's reachability check, the static tables, the engine's rows per block, the
run's size estimate, ``twoobserve maps``) reads one search, and a GridMap sent to a worker
process carries its facts with it. The joint optimum, the one costly search, is made when it
is first asked for.
"""

from __future__ import annotations

import functools

from twoobserve_jax.world.dynamics import Motion, motion
from twoobserve_jax.world.gridmap import GridMap
from twoobserve_jax.world.search import joint_optimum_of, shortest_paths

# The key of a GridMap's facts in its instance dictionary (beside its cached properties).
_KEY = "_facts"


class MapFacts:
    """The searches of one map."""

    def __init__(self, grid: GridMap):
        self.grid = grid
        self.motion: Motion = motion(grid)
        self.shortest_paths: tuple[int, ...] = tuple(shortest_paths(self.motion))

    @property
    def fewest_steps(self) -> int:
        """A lower bound on any episode's length: the longest of the agents' shortest paths
        (-1 if some agent cannot reach its goal)."""
        return -1 if min(self.shortest_paths) < 0 else max(self.shortest_paths)

    @functools.cached_property
    def joint_optimum(self) -> int | None:
        """Fewest joint steps until every agent is at its goal (``search.joint_optimum_of``:
        None where the bounded search gives up)."""
        return joint_optimum_of(self.grid, self.motion)


def map_facts(grid: GridMap) -> MapFacts:
    """``grid``'s facts, searched on the first call for this GridMap."""
    facts = grid.__dict__.get(_KEY)
    if facts is None:
        facts = MapFacts(grid)
        grid.__dict__[_KEY] = facts  # as functools.cached_property keeps a value
    return facts
