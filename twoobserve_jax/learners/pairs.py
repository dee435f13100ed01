"""Pairs of agents for the coordination learners: agent k's others, pairwise collisions on
proposed actions, and 2observe's coordination mechanism for n agents (docs/rules.md,
"n agents").

Agent k's others are taken by offset (``world.dynamics.others_by_offset``): pair p of agent k
is agent (k + p + 1) % n, for p = 0 .. n - 2 (two agents: each one's only pair is the other
agent).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from twoobserve_jax.learners.base import only_where
from twoobserve_jax.learners.qlearning import argmax_random_ties
from twoobserve_jax.world.dynamics import pair_collides
from twoobserve_jax.world.env import would_collide


def pair_matrix(per_pair: jnp.ndarray, others: np.ndarray) -> jnp.ndarray:
    """[B, n, n] bool from [B, n, n - 1] bool: entry (k, j) is agent k's pair with agent j
    (False on the diagonal)."""
    n = others.shape[0]
    onehot = jnp.asarray(others[:, :, None] == np.arange(n)[None, None, :])  # [n, n-1, n]
    return (per_pair[..., None] & onehot).any(-2)


def clashing_pairs(tables, env_state, actions) -> jnp.ndarray:
    """[B, n, n] bool, symmetric: active agents k and j would collide by the pair rule if they
    took ``actions`` [B, n] (the cascade's first round)."""
    pos, active = env_state.pos, env_state.active
    if pos.shape[1] == 2:  # one pair: the step's own first-round test
        return would_collide(tables, env_state, actions)[:, None, None] & ~jnp.eye(2, dtype=bool)
    cells = tables.next_cell[pos, actions]
    return pair_collides(tables.is_goal, pos[:, :, None], pos[:, None, :], cells[:, :, None],
                         cells[:, None, :], active[:, :, None], active[:, None, :]) \
        & ~jnp.eye(pos.shape[1], dtype=bool)


def of_agent(values, agent):
    """values [B, n, ...] at each lane's ``agent`` [B]: a chain of selects over the n agents
    (elementwise, so that XLA fuses it with its neighbours, where a gather would not)."""
    shape = (-1,) + (1,) * (values.ndim - 2)
    out = values[:, 0]
    for k in range(1, values.shape[1]):
        out = jnp.where((agent == k).reshape(shape), values[:, k], out)
    return out


def pair_clash(tables, pos, actions, i, j) -> jnp.ndarray:
    """[B] bool: active agents ``i`` and ``j`` ([B] each) collide by the pair rule taking
    ``actions`` [B, n]."""
    pos_i, pos_j = of_agent(pos, i), of_agent(pos, j)
    return pair_collides(tables.is_goal, pos_i, pos_j,
                         tables.next_cell[pos_i, of_agent(actions, i)],
                         tables.next_cell[pos_j, of_agent(actions, j)], True, True)


def best_safe_action(tables, pos, actions, agent, partners, q_rows, tie_fields):
    """Agent ``agent`` [B]'s highest-Q action among those that collide with none of
    ``partners`` [B, n] (bool) taking ``actions`` [B, n]; ties broken by its field of
    ``tie_fields`` [B, n]. Returns (that action [B], whether its current action is safe [B],
    whether any action is safe [B]). Coordinating agents are active, so the pair rule is
    applied to the agent's four candidate cells directly."""
    own = of_agent(pos, agent)
    candidates = tables.next_cell[own]  # [B, 4]
    cells = tables.next_cell[pos, actions]  # [B, n]
    safe = jnp.ones(candidates.shape, bool)
    for j in range(pos.shape[1]):
        collides = pair_collides(tables.is_goal, own[:, None], pos[:, j, None], candidates,
                                 cells[:, j, None], True, True)
        safe = safe & ~(collides & partners[:, j, None])
    best = argmax_random_ties(of_agent(q_rows, agent), of_agent(tie_fields, agent), allowed=safe)
    current = of_agent(actions, agent)
    current_safe = safe[:, 0] & (current == 0)
    for a in range(1, 4):
        current_safe = current_safe | (safe[:, a] & (current == a))
    return best, current_safe, safe[:, 0] | safe[:, 1] | safe[:, 2] | safe[:, 3]


def coordinate(tables, env_state, preferred, q_rows, coordinating, order, tie_fields,
               fallback: str = "swap"):
    """The coordination mechanism (see :func:`visiting_in_order`): for two agents in its
    two-agent form, :func:`keeper_and_mover`, the same actions in fewer operations (the
    paper's hot path; ``tests/test_twoobserve_n_agents.py`` checks that both agree)."""
    if preferred.shape[1] == 2:
        return keeper_and_mover(tables, env_state, preferred, q_rows, order[:, 0],
                                tie_fields[:, 1], fallback)
    return visiting_in_order(tables, env_state, preferred, q_rows, coordinating, order,
                             tie_fields, fallback)


def mover_best_safe(tables, pos, preferred, mover, q_rows, tie_field):
    """Two agents: ``mover`` [B]'s highest-Q action among those that do not collide with the
    other's preferred action, ties broken by tie_field [B]. Returns (action [B], whether any
    action is safe [B])."""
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


def keeper_and_mover(tables, env_state, preferred, q_rows, keeper, tie_field,
                     fallback: str = "swap"):
    """The two-agent rule, per lane, where both agents coordinate: ``keeper`` [B] keeps its
    preferred action; the other takes its highest-Q action (q_rows [B, 2, 4]) among those that
    do not collide with it, ties broken by tie_field [B]. If none is safe (the keeper walks into
    a dead end the other stands in), ``swap`` lets the other keep its action and the keeper
    take its best safe action instead; ``keep`` (the literal rule) keeps both. Returns the
    actions [B, 2]."""
    pos = env_state.pos
    other = 1 - keeper
    agents = jnp.arange(2)[None, :]
    first, first_safe = mover_best_safe(tables, pos, preferred, other, q_rows, tie_field)
    actions = jnp.where((agents == other[:, None]) & first_safe[:, None], first[:, None],
                        preferred)
    if fallback == "swap":
        second, second_safe = mover_best_safe(tables, pos, preferred, keeper, q_rows, tie_field)
        use_second = ~first_safe & second_safe
        actions = jnp.where((agents == keeper[:, None]) & use_second[:, None], second[:, None],
                            actions)
    return actions


def visiting_in_order(tables, env_state, preferred, q_rows, coordinating, order, tie_fields,
                      fallback: str = "swap"):
    """The coordination mechanism for n agents, per lane. Returns the actions [B, n].

    Args:
      preferred: [B, n] the agents' preferred actions; q_rows: [B, n, 4] their Q values here.
      coordinating: [B, n, n] bool, symmetric: the pairs that coordinate this step.
      order: [B, n] a uniformly random permutation of the agents (the visit order).
      tie_fields: [B, n] 16-bit fields for each agent's tie among safe actions.
      fallback: ``keep`` or ``swap``, what an agent with no safe action does.

    The agents that coordinate with anyone are visited in ``order``. The first keeps its
    preferred action; each later one keeps its action if it collides with none of the actions
    fixed for its coordinating partners visited before it, else takes its highest-Q action
    among those that collide with none of them. If none is safe, ``keep`` keeps its action;
    ``swap`` keeps it too, and then each fixed partner it collides with, in visit order, takes
    its own highest-Q action that collides with none of its fixed partners (none safe: it
    keeps its own). With two agents this is the two-agent rule: the first visited keeps, the
    other moves aside, and under ``swap`` the first moves aside where the other cannot."""
    pos = env_state.pos
    n = pos.shape[1]
    engaged = coordinating.any(-1)  # [B, n]
    agents = jnp.arange(n)[None, :]
    # The first visited keeps its action: nothing is fixed before it.
    fixed = engaged & (agents == order[:, :1])
    actions = preferred
    for t in range(1, n):
        agent = order[:, t]
        is_agent = agents == agent[:, None]
        partners = of_agent(coordinating, agent)  # [B, n]
        visiting = (engaged & is_agent).any(-1)
        best, keeps, any_safe = best_safe_action(tables, pos, actions, agent, partners & fixed,
                                                 q_rows, tie_fields)
        moves = visiting & ~keeps & any_safe
        actions = jnp.where(is_agent & moves[:, None], best[:, None], actions)
        fixed = fixed | (is_agent & visiting[:, None])
        if fallback == "swap":
            stuck = visiting & ~keeps & ~any_safe
            # Rare (no safe action at all): one lane skips it where no agent is stuck.
            actions = only_where(stuck, lambda actions=actions, t=t, agent=agent,
                                 partners=partners, fixed=fixed, stuck=stuck: swapped(
                                     tables, pos, actions, q_rows, coordinating, order,
                                     tie_fields, t, agent, partners, fixed, stuck), actions)
    return actions


def swapped(tables, pos, actions, q_rows, coordinating, order, tie_fields, t, agent,
            partners, fixed, stuck):
    """``swap``'s fallback for the agent visited t-th, ``stuck`` [B] with no safe action: each
    fixed partner it collides with, in visit order, takes its own highest-Q action that
    collides with none of its fixed partners (none safe: it keeps its own)."""
    agents = jnp.arange(pos.shape[1])[None, :]
    for s in range(t):
        partner = order[:, s]
        is_partner = agents == partner[:, None]
        theirs = of_agent(coordinating, partner)
        best, keeps, any_safe = best_safe_action(tables, pos, actions, partner,
                                                 theirs & fixed, q_rows, tie_fields)
        clash = pair_clash(tables, pos, actions, agent, partner)
        moves = stuck & (partners & is_partner).any(-1) & clash & any_safe
        actions = jnp.where(is_partner & moves[:, None], best[:, None], actions)
    return actions
