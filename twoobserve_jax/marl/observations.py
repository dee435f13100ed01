"""What an agent observes in the standard environments, as a flat float32 vector.

- ``own``: its own cell, one-hot over the F free cells (what an ``il`` table is indexed by);
- ``sight``: its own cell, then for each other agent (agent (k + 1) % n, (k + 2) % n, ...)
  that is active and in line of sight: that agent's cell one-hot, its Manhattan distance
  divided by the map's largest, and 1 (a seen flag); zeros for an agent out of sight or
  absorbed (what 2observe's GLA sees, beside its own table's cell);
- ``joint``: every agent's cell one-hot, its own first, then the others in the same order
  (zeros for an absorbed agent; what a ``js`` table is indexed by).

An absorbed agent observes zeros. Shapes: ``own`` F, ``sight`` F + (n - 1)(F + 2), ``joint`` nF.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from twoobserve_jax.world.dynamics import others_by_offset

OBSERVATIONS = ("own", "sight", "joint")


def check_observation(observation: str) -> str:
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation={observation!r}: use one of {', '.join(OBSERVATIONS)}")
    return observation


def observation_size(observation: str, n_cells: int, n_agents: int) -> int:
    return {"own": n_cells, "sight": n_cells + (n_agents - 1) * (n_cells + 2),
            "joint": n_agents * n_cells}[check_observation(observation)]


def observe(observation: str, tables, pos, active) -> jnp.ndarray:
    """[n, size] float32: every agent's observation of cells ``pos`` [n], ``active`` [n]."""
    n, n_cells = pos.shape[0], tables.n_cells
    own = jax.nn.one_hot(pos, n_cells, dtype=jnp.float32)  # [n, F]
    others = others_by_offset(n)
    if observation == "own":
        parts = own
    elif observation == "joint":
        seen = own[others] * active[others][..., None]  # [n, n - 1, F]
        parts = jnp.concatenate([own, seen.reshape(n, -1)], -1)
    else:
        in_sight = (active[others] & tables.sight[pos[:, None], pos[others]])[..., None]
        largest = jnp.maximum(tables.distance.max(), 1).astype(jnp.float32)
        distance = tables.distance[pos[:, None], pos[others]][..., None] / largest
        seen = jnp.concatenate([own[others], distance, jnp.ones_like(distance)], -1)
        parts = jnp.concatenate([own, (seen * in_sight).reshape(n, -1)], -1)
    return parts * active[:, None]
