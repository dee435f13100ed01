"""Learning of coordination (Melo & Veloso, 2009), as reconstructed in docs/rules.md ("loc"):
coordinating is an action whose value each agent learns.

Each agent k has Q_k over its own cell and five actions (N, E, S, W, COORDINATE) and Q^C_k
over (own cell, other agent's cell) and the four moves, both 0 at the start. Per step:

1. u = epsilon-greedy over Q_k(s)'s five actions. COORDINATE costs ``coordinate_cost``
   (its reward, whether or not it perceives) and perceives k's partner if that one is active
   and in line of sight (2observe's rule). The partner is the other agent; with more than two,
   the nearest active agent in line of sight (Manhattan distance, ties uniformly at random).
   Perceived: the move is epsilon-greedy on Q^C_k(s, c), c the partner's cell (a
   coordination). Not perceived: the best of Q_k(s)'s four moves.
2. Learning, with r the step's reward plus the cost: y = r at the goal, else r + gamma max
   of Q_k(s')'s five actions. Q_k(s, u) moves to y by alpha (for COORDINATE only that entry,
   not the executed move's), and, if perceived, so does Q^C_k(s, c, move).

Random words per agent per step: word 0 for u, word 1 for the move (its epsilon-greedy draw,
or the tie among the best moves); with more than two agents, word 2 for the partner's tie.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from twoobserve_jax.learners import qlearning as ql
from twoobserve_jax.learners.base import Decision, Learner
from twoobserve_jax.learners.qlearning import argmax_random_ties, epsilon_greedy, row_max
from twoobserve_jax.primitives import rng
from twoobserve_jax.world.dynamics import N_ACTIONS

COORDINATE = N_ACTIONS  # the fifth action


class LocState(NamedTuple):
    """q: [B, n, F, 5] Q_k; coordinated_q: [B, n, F, F, 4] Q^C_k."""

    q: jnp.ndarray
    coordinated_q: jnp.ndarray


class LocChoice(NamedTuple):
    """What ``act`` chose per agent ([B, n]): the action u (0..4), whether it perceived, and
    its partner's cell (None for two agents: the other's)."""

    choice: jnp.ndarray
    perceived: jnp.ndarray
    other: jnp.ndarray


def partners(tables, env_state, words):
    """Each agent's partner ([B, n] agent index) and whether it is active and in line of sight
    ([B, n] bool): for two agents the other one; for more, the nearest active agent in line of
    sight (Manhattan distance), ties broken by the 16-bit ``words`` [B, n]."""
    pos, active = env_state.pos, env_state.active
    n = pos.shape[1]
    if n == 2:
        return (jnp.broadcast_to(jnp.asarray([1, 0]), pos.shape),
                tables.sight[pos[:, 0], pos[:, 1]][:, None] & active[:, ::-1])
    own, their = pos[:, :, None], pos[:, None, :]
    candidate = tables.sight[own, their] & active[:, None, :] & ~jnp.asarray(np.eye(n, dtype=bool))
    distance = jnp.where(candidate, tables.distance[own, their], jnp.iinfo(jnp.int32).max)
    tied = candidate & (distance == distance.min(-1, keepdims=True))
    rank = rng.choose(words, jnp.maximum(tied.sum(-1), 1))
    chosen = tied & (jnp.cumsum(tied, -1) - 1 == rank[..., None])
    return jnp.argmax(chosen, -1).astype(jnp.int32), candidate.any(-1)


def make_loc(tables, *, dtype) -> Learner:
    """Learning of coordination for n agents (see the module docstring)."""
    n, n_cells = tables.n_agents, tables.n_cells
    words_per_agent = 2 if n == 2 else 3

    def init(keys, tables, hp):
        batch = keys.shape[0]
        return LocState(q=jnp.zeros((batch, n, n_cells, N_ACTIONS + 1), dtype),
                        coordinated_q=jnp.zeros((batch, n, n_cells, n_cells, N_ACTIONS), dtype))

    def act(state, tables, env_state, words, hp):
        words = words.reshape(words.shape[0], n, words_per_agent)
        pos, active = env_state.pos, env_state.active
        partner, in_sight = partners(tables, env_state, rng.high16(words[..., -1]))
        other = jnp.take_along_axis(pos, partner, 1)
        rows = ql.read(state.q, pos)
        choice = epsilon_greedy(rows, hp.epsilon[:, None], words[..., 0])
        perceived = (choice == COORDINATE) & active & in_sight
        coordinated_move = epsilon_greedy(ql.read(state.coordinated_q, pos, other),
                                          hp.epsilon[:, None], words[..., 1])
        best_move = argmax_random_ties(rows[..., :N_ACTIONS], rng.high16(words[..., 1]))
        move = jnp.where(choice == COORDINATE, jnp.where(perceived, coordinated_move, best_move),
                         choice)
        return move, Decision(coordinated=perceived.any(-1),
                              # two agents: the partner's cell is the other's, not kept
                              extra=LocChoice(choice=choice, perceived=perceived,
                                              other=None if n == 2 else other))

    def update(state, tables, env_state, actions, decision, next_env_state, result, hp, live,
               ended=None):
        choice, perceived, other = decision.extra
        pos = env_state.pos
        other = pos[:, ::-1] if n == 2 else other
        acting = env_state.active & live[:, None]
        reward = result.reward.astype(dtype) - jnp.where(choice == COORDINATE,
                                                         hp.coordinate_cost[:, None], 0.0)
        td = (reward, row_max(ql.read(state.q, next_env_state.pos)), result.reached,
              hp.alpha[:, None], hp.gamma[:, None])
        q = ql.td_learned(state.q, acting, *td, pos, choice)
        coordinated_q = ql.td_learned(state.coordinated_q, acting & perceived, *td, pos, other,
                                      actions)
        return LocState(q=q, coordinated_q=coordinated_q)

    return Learner(name="loc", n_words=words_per_agent * n, init=init, act=act, update=update,
                   value_counts={"q": n * n_cells * (N_ACTIONS + 1),
                                 "coordinated_q": n * n_cells * n_cells * N_ACTIONS})
