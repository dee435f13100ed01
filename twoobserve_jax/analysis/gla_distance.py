"""What 2observe's GLAs learned, read by distance: p(coordinate) at each Manhattan distance
for learned parameters, and how often a collision is possible at each distance on a map
(the data of the paper's GLA figure, ``plots.gla_distance``).

The probabilities come from the GLA layer itself (``learners.gla``), imported when they are
asked for, so that importing this module loads no JAX.
"""

from __future__ import annotations

import numpy as np


def coordination_by_distance(u: np.ndarray, tables, features: str) -> np.ndarray:
    """[S, n, D] p(coordinate) at each Manhattan distance 1..D_max for parameters u
    [S, n, 2, dim] (the agents' own cells do not matter for these feature maps)."""
    import jax.numpy as jnp

    from twoobserve_jax.learners import gla
    from twoobserve_jax.learners.features import make_feature_map

    feature_map = make_feature_map(features, tables)
    max_d = int(np.asarray(tables.distance).max())
    if features == "distance":
        xs = np.stack([np.arange(1, max_d + 1), np.ones(max_d)], -1).astype(np.float32)
    else:
        xs = np.eye(feature_map.dim, dtype=np.float32)[1:max_d + 1]
    p = np.zeros((*u.shape[:2], max_d))
    for s in range(u.shape[0]):
        for agent in range(u.shape[1]):
            for k, x in enumerate(xs):
                p[s, agent, k] = float(gla.probabilities(jnp.asarray(u[s, agent]),
                                                         jnp.asarray(x))[gla.COORDINATE])
    return p


def danger_by_distance(tables) -> dict:
    """Per distance 1..D_max: the fraction of in-sight cell pairs from which some joint action
    collides (the rules' `possible` danger)."""
    distance, sight = np.asarray(tables.distance), np.asarray(tables.sight)
    possible = np.asarray(tables.collision_possible)
    d = np.arange(1, distance.max() + 1)
    frac = []
    for k in d:
        pairs = sight & (distance == k)
        frac.append(possible[pairs].mean() if pairs.any() else 0.0)
    return {"distances": d, "danger": np.asarray(frac)}
