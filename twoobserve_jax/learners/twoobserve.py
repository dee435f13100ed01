"""2observe: independent Q-learners plus a GLA per agent that decides when to coordinate.

Per step (SPEC, "Learners", 4):

1. each agent picks its preferred action epsilon-greedily from its ``il`` table;
2. only while both agents are active and in line of sight, each agent's GLA
   samples {0: don't coordinate, 1: coordinate} from x = features(own, other)
   and is updated by eq. (5) with feedback +1 if its choice matches the
   danger, -1 otherwise. Danger ``possible``: some joint action from the
   current cells collides (a static table); ``imminent``: the preferred
   actions collide;
3. if either GLA says coordinate the step is a coordination, and if the
   preferred actions would collide, one agent chosen uniformly keeps its
   action while the other takes its highest-Q action among those that do not
   collide with it (ties random). If none is safe, SPEC has it keep its own,
   which collides in ISR's dead-end alcoves; the default ``fallback="swap"``
   lets the other agent keep and the first take its best safe action instead
   (``fallback="keep"`` is SPEC's literal rule);
4. the Q tables learn from the executed actions.

Random words per agent per step: word 0 for epsilon-greedy; word 1 low 16
bits for the GLA's draw, high 16 bits for the keeper (agent 0's) and the
tie among safe actions (agent 1's).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from twoobserve_jax import gla, rng
from twoobserve_jax.env import N_ACTIONS, pair_collides, would_collide
from twoobserve_jax.features import make_feature_map
from twoobserve_jax.learners.base import Decision, Learner
from twoobserve_jax.learners.qlearning import argmax_random_ties, epsilon_greedy, q_rows
from twoobserve_jax.learners.tabular import independent_update

DANGER_MODES = ("possible", "imminent")


class TwoObserveState(NamedTuple):
    """q: [B, n, F, 4] own-cell Q tables; u: [B, n, 2, dim] GLA parameters."""

    q: jnp.ndarray
    u: jnp.ndarray


class GlaStep(NamedTuple):
    """consulted: [B] bool, the GLAs were asked this step; choice: [B, n] int32 their
    samples; beta: [B, n] float32 their feedback; x: [B, n, dim] their inputs."""

    consulted: jnp.ndarray
    choice: jnp.ndarray
    beta: jnp.ndarray
    x: jnp.ndarray


FALLBACKS = ("swap", "keep")


def best_safe_action(mover, q_rows, tables, env_state, preferred, tie_field):
    """For agent ``mover`` [B] (the other agent keeps its preferred action), its highest-Q
    action among those that do not collide, ties broken by tie_field. Returns (action [B],
    whether any action is safe [B]). Both agents are active (coordination happens only
    then), so the pair rule is applied to the mover's 4 candidate cells directly."""
    pos = env_state.pos
    mover_is_0 = mover == 0
    mover_pos = jnp.where(mover_is_0, pos[:, 0], pos[:, 1])
    keeper_pos = jnp.where(mover_is_0, pos[:, 1], pos[:, 0])
    keeper_action = jnp.where(mover_is_0, preferred[:, 1], preferred[:, 0])
    keeper_cell = tables.next_cell[keeper_pos, keeper_action][:, None]
    candidates = tables.next_cell[mover_pos]  # [B, 4]: the mover's cell for each action
    collides = pair_collides(tables.is_goal, mover_pos[:, None], keeper_pos[:, None],
                             candidates, keeper_cell, True, True)
    safe = ~collides
    mover_rows = jnp.where(mover_is_0[:, None], q_rows[:, 0], q_rows[:, 1])
    best = argmax_random_ties(mover_rows, tie_field, allowed=safe)
    return best, safe[:, 0] | safe[:, 1] | safe[:, 2] | safe[:, 3]


def coordinate(q_rows, tables, env_state, preferred, keeper_field, tie_field,
               fallback: str = "swap"):
    """The coordination mechanism for two agents, per lane. Returns the actions [B, 2].

    One agent, chosen uniformly by keeper_field [B] (its lowest bit is the keeper), keeps
    its preferred action; the other takes its highest-Q action (q_rows [B, 2, 4]) among
    those that do not collide with it, ties broken by tie_field [B]. If none is safe
    (the keeper walks into a dead end the other stands in), ``fallback`` decides:
    ``swap`` (default) lets the other keep its action and the first agent take its best
    safe action instead, so a coordinated step never collides; ``keep`` is SPEC's literal
    rule, the other keeps its own action."""
    keeper = (keeper_field & 1).astype(jnp.int32)
    other = 1 - keeper
    lanes = jnp.arange(2)[None, :]
    first, first_safe = best_safe_action(other, q_rows, tables, env_state, preferred, tie_field)
    actions = jnp.where((lanes == other[:, None]) & first_safe[:, None], first[:, None], preferred)
    if fallback == "swap":
        second, second_safe = best_safe_action(keeper, q_rows, tables, env_state, preferred,
                                               tie_field)
        use_second = ~first_safe & second_safe
        actions = jnp.where((lanes == keeper[:, None]) & use_second[:, None], second[:, None],
                            actions)
    return actions


def make_twoobserve(tables, danger: str = "possible", features="distance",
                    fallback: str = "swap") -> Learner:
    """2observe for two agents; ``danger`` in DANGER_MODES, ``features`` a feature-map name or a
    :class:`~twoobserve_jax.features.FeatureMap`, ``fallback`` in FALLBACKS (see
    :func:`coordinate`)."""
    if tables.n_agents != 2:
        raise ValueError(f"2observe is defined for two agents; this map has {tables.n_agents}")
    if danger not in DANGER_MODES:
        raise ValueError(f"unknown danger mode {danger!r}: use one of {', '.join(DANGER_MODES)}")
    if fallback not in FALLBACKS:
        raise ValueError(f"unknown fallback {fallback!r}: use one of {', '.join(FALLBACKS)}")
    feature_map = make_feature_map(features, tables)
    n, n_cells = 2, tables.n_cells
    per_agent = lambda f, *axes: jax.vmap(jax.vmap(f, *axes), *axes)  # noqa: E731  [B, n, ...]

    def init(keys, tables, hp):
        def lane(key):
            return jax.vmap(lambda k: gla.init(k, 2, feature_map.dim))(jax.random.split(key, n))
        u = jax.vmap(lane)(keys)
        return TwoObserveState(q=jnp.zeros((keys.shape[0], n, n_cells, N_ACTIONS), jnp.float32),
                               u=u)

    def act(state, tables, env_state, words, hp):
        pos = env_state.pos
        words = words.reshape(pos.shape[0], n, 2)
        rows = q_rows(state.q, pos)
        preferred = epsilon_greedy(rows, hp.epsilon[:, None], words[..., 0])
        consulted = env_state.active[:, 0] & env_state.active[:, 1] & tables.sight[pos[:, 0],
                                                                                    pos[:, 1]]
        x = per_agent(feature_map.fn, (None, 0, 0))(tables, pos, pos[:, ::-1])
        p_coordinate = per_agent(gla.probabilities)(state.u, x)[..., gla.COORDINATE]
        choice = rng.below(rng.low16(words[..., 1]), p_coordinate) & consulted[:, None]
        clash = would_collide(tables, env_state, preferred)
        if danger == "possible":
            in_danger = tables.collision_possible[pos[:, 0], pos[:, 1]]
        else:
            in_danger = clash
        beta = jnp.where(choice == in_danger[:, None], 1.0, -1.0).astype(jnp.float32)
        coordinated = choice[:, 0] | choice[:, 1]
        resolved = coordinate(rows, tables, env_state, preferred, rng.high16(words[:, 0, 1]),
                              rng.high16(words[:, 1, 1]), fallback)
        actions = jnp.where((coordinated & clash)[:, None], resolved, preferred)
        step = GlaStep(consulted=consulted, choice=choice.astype(jnp.int32), beta=beta, x=x)
        return actions, Decision(coordinated=coordinated, extra=step)

    def update(state, tables, env_state, actions, decision, next_env_state, result, hp, live):
        q = independent_update(state.q, env_state.pos, actions, next_env_state.pos, env_state,
                               result, hp, live)
        step = decision.extra
        lane_update = jax.vmap(gla.update, (0, 0, 0, 0, None, None, None))
        learned = jax.vmap(lane_update)(state.u, step.x, step.choice, step.beta, hp.lam, hp.K,
                                        hp.L)
        u = jnp.where((step.consulted & live)[:, None, None, None], learned, state.u)
        return TwoObserveState(q=q, u=u)

    return Learner(name="2observe", n_words=2 * n, init=init, act=act, update=update,
                   static={"danger": danger, "features": feature_map.name, "fallback": fallback},
                   value_counts={"q": n * n_cells * N_ACTIONS, "gla": n * 2 * feature_map.dim})
