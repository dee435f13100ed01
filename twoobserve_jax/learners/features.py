"""Feature maps: what a GLA sees of the other agent.

A feature map is a plain function ``fn(tables, own_cell, other_cell) -> [dim]``
together with its ``dim``; the GLA's parameters are [2, dim].

- ``distance`` (the paper's input, default): x = [d, 1], d the Manhattan
  distance, 1 a bias, so a single GLA can learn a distance threshold.
- ``onehot``: one input per Manhattan distance 0..max on the map, which lets
  one GLA represent any set of distances at which to coordinate.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class FeatureMap(NamedTuple):
    name: str
    fn: Callable
    dim: int


def distance_features(tables, own, other):
    return jnp.stack([tables.distance[own, other].astype(jnp.float32), jnp.float32(1.0)])


def make_feature_map(name_or_map, tables) -> FeatureMap:
    """A FeatureMap by name ('distance', 'onehot') or a FeatureMap given as it is."""
    if isinstance(name_or_map, FeatureMap):
        return name_or_map
    if name_or_map == "distance":
        return FeatureMap("distance", distance_features, 2)
    if name_or_map == "onehot":
        n_distances = int(np.asarray(tables.distance).max()) + 1

        def onehot_features(tables, own, other):
            return jax.nn.one_hot(tables.distance[own, other], n_distances, dtype=jnp.float32)

        return FeatureMap("onehot", onehot_features, n_distances)
    raise ValueError(f"unknown feature map {name_or_map!r}: use 'distance' or 'onehot'")
