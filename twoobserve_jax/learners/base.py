"""The interface every learner shares, and the hyperparameters a sweep may vary.

A learner is three pure functions written for a batch of B lanes (leading
axis B on every leaf; for B > 1 no control flow on traced values, so nothing turns
into a select over tables; a one-lane batch may branch past work its state does not
need, giving the same bits, as ``only_where`` lets it):

- ``init(keys [B, 2], tables, hp) -> state``
- ``act(state, tables, env_state, words, hp) -> (actions [B, n], Decision)``:
  ``words`` are the lanes' random 32-bit words for this step, [B, n_words].
- ``update(state, tables, env_state, actions, decision, next_env_state,
  result, hp, live, ended=None) -> state``: learn from the executed transition; a lane
  with ``live`` False (it has finished all its episodes) keeps its state. ``ended`` [B]:
  the step ends the lane's episode (terminal or truncated at the step cap; None: terminal
  only): the runner then resets the lane to its start state.
- ``sync(state, tables, env_state) -> state``: recompute what the state caches from its
  tables (the Q rows at the current and start states), after its tables were replaced
  (a user's initial Q tables); the identity for a learner without caches.

Array hyperparameters (:class:`HParams`, [B] leaves) may differ per lane;
what changes shapes or code (danger mode, feature map) is static and fixed
when the learner is made.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from twoobserve_jax.options import DEFAULT_DTYPE

# name: (default, description, check, message) -- the defaults of docs/rules.md.
HPARAM_SPECS = {
    "alpha": (0.05, "Q learning rate", lambda v: 0.0 < v <= 1.0, "in (0, 1]"),
    "epsilon": (0.1, "epsilon-greedy exploration rate", lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
    "gamma": (0.9, "discount factor", lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
    "lam": (0.01, "GLA learning rate (eq. 5's lambda)", lambda v: v > 0.0, "> 0"),
    "K": (1.0, "GLA bound-restoring gain (eq. 5's K)", lambda v: v >= 0.0, ">= 0"),
    "L": (5.0, "GLA parameter bound (eq. 6's L)", lambda v: v > 0.0, "> 0"),
    "coordinate_cost": (1.0, "loc's cost of the COORDINATE action", lambda v: v >= 0.0, ">= 0"),
}


class HParams(NamedTuple):
    """Per-lane array hyperparameters (scalars per lane, or [B] batched; float32 or float64,
    the run's dtype)."""

    alpha: jnp.ndarray
    epsilon: jnp.ndarray
    gamma: jnp.ndarray
    lam: jnp.ndarray
    K: jnp.ndarray
    L: jnp.ndarray
    coordinate_cost: jnp.ndarray

    @classmethod
    def make(cls, dtype=DEFAULT_DTYPE, **values) -> "HParams":
        """Defaults for every field not given; values may be scalars or per-lane arrays.
        ``dtype``: float64 (the default) needs 64-bit JAX types (``jax.enable_x64``)."""
        unknown = set(values) - set(HPARAM_SPECS)
        if unknown:
            raise ValueError(f"unknown hyperparameter(s): {', '.join(sorted(unknown))}")
        return cls(**{k: jnp.asarray(values.get(k, spec[0]), dtype)
                      for k, spec in HPARAM_SPECS.items()})

    @classmethod
    def per_lane(cls, lanes: int, dtype=DEFAULT_DTYPE, **values) -> "HParams":
        """``make``'s values, each broadcast to [lanes]: every lane alike."""
        return cls(*[jnp.broadcast_to(x, (lanes,)) for x in cls.make(dtype, **values)])


class Decision(NamedTuple):
    """What ``act`` decided: coordinated (bool, the coordination mechanism was used) and
    whatever learner-specific data ``update`` reads back (``extra``)."""

    coordinated: jnp.ndarray
    extra: Any = ()


@dataclasses.dataclass(frozen=True)
class Learner:
    """A learner: its batched pure functions and its static description.

    name: the registry name; n_words: random words per lane per step;
    static: the static options it was made with; value_counts: learned values
    per lane and component (e.g. {"q": 200, "gla": 8}) on this map.
    """

    name: str
    n_words: int
    init: Callable
    act: Callable
    update: Callable
    # sync(state, tables, env_state) -> state: recompute what the state caches from its tables
    # (Q rows at the current and start states) after the tables were set from outside.
    sync: Callable = lambda state, tables, env_state: state
    static: dict = dataclasses.field(default_factory=dict)
    value_counts: dict = dataclasses.field(default_factory=dict)
    # episode_counts(state) -> [B, k * n] int: the per-agent counts (``k`` names in
    # ``options.EPISODE_METRICS``, agent fastest within a name) that end each episode's
    # metrics row, read from the state after the episode's last update; None: no counts.
    episode_counts: Callable | None = None

    @property
    def n_values(self) -> int:
        return sum(self.value_counts.values())


def only_where(needed, compute, otherwise):
    """``compute()``, whose value matters only in the lanes where ``needed`` [B]: for one lane
    a branch that skips it when not needed and gives ``otherwise`` (a pytree like compute's
    value, or a scalar to fill it with) instead; for a batch, computed everywhere. The caller
    masks the value where not needed, so both give the same bits. (A trapped lane seldom has
    both agents in sight: its steps skip the GLA and the coordination.)"""
    if needed.shape[0] != 1:
        return compute()
    if not isinstance(otherwise, tuple) and jnp.ndim(otherwise) == 0:
        fill = jnp.where(needed[0], otherwise, otherwise)
        otherwise = jax.tree.map(lambda leaf: jnp.broadcast_to(fill.astype(leaf.dtype),
                                                               leaf.shape),
                                 jax.eval_shape(compute))
    return jax.lax.cond(needed[0], compute, lambda: otherwise)
