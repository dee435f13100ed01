"""Q tables over own or joint states: the ``il``, ``js`` and ``mmdp`` learners.

Tables are [B, K, S, A] (see ``qlearning``):

- ``il``: each agent a table over its own cell: K = n, S = F, A = 4.
- ``js``: each agent a table over the joint state (all agents' cells): K = n, S = F**n,
  A = 4; an absorbed agent's cell stays at its goal in the state.
- ``mmdp``: one table over the joint state and all 4**n joint actions: K = 1, S = F**n,
  A = 4**n, learning from the summed reward; an absorbed agent's action component is
  ignored by the environment, and the transition is terminal when every agent is done.
"""

from __future__ import annotations

import jax.numpy as jnp

from twoobserve_jax.learners.base import Decision, Learner
from twoobserve_jax.learners.qlearning import CachedQ, cache_rows, cached_update, epsilon_greedy
from twoobserve_jax.world.dynamics import N_ACTIONS

QState = CachedQ
"""Q tables [B, K, S, A] and their rows at the current and start states (``CachedQ``)."""


def joint_index(pos: jnp.ndarray, n_cells: int) -> jnp.ndarray:
    """[...] joint-state numbers of cells pos [..., n]: pos[0] * F**(n-1) + ... + pos[n-1]."""
    n = pos.shape[-1]
    index = pos[..., 0]
    for i in range(1, n):
        index = index * n_cells + pos[..., i]
    return index


def no_coordination(batch: int) -> Decision:
    return Decision(coordinated=jnp.zeros((batch,), bool))


def independent_update(cached, states, actions, next_states, start_states, env_state, result,
                       hp, live, ended):
    """Every active agent's Q-learning step on its own table (states [B, n]); ``ended`` [B]
    (None: terminal only) resets the row caches to the start states."""
    ended = result.done if ended is None else ended
    return cached_update(cached, states, actions, result.reward, next_states, start_states,
                         result.reached, env_state.active & live[:, None], hp.alpha, hp.gamma,
                         jnp.broadcast_to(ended[:, None], states.shape))


def _make_per_agent(name: str, tables, joint: bool, dtype) -> Learner:
    n, n_cells = tables.n_agents, tables.n_cells
    n_states = n_cells ** n if joint else n_cells

    def states_of(pos):
        if not joint:
            return pos
        return jnp.broadcast_to(joint_index(pos, n_cells)[:, None], pos.shape)

    def start_states(tables, batch):
        return states_of(jnp.broadcast_to(tables.start, (batch, n)))

    def init(keys, tables, hp):
        q = jnp.zeros((keys.shape[0], n, n_states, N_ACTIONS), dtype)
        return cache_rows(q, start_states(tables, keys.shape[0]),
                          start_states(tables, keys.shape[0]))

    def sync(state, tables, env_state):
        batch = env_state.pos.shape[0]
        return cache_rows(state.q, states_of(env_state.pos), start_states(tables, batch))

    def act(state, tables, env_state, words, hp):
        actions = epsilon_greedy(state.rows, hp.epsilon[:, None], words)
        return actions, no_coordination(words.shape[0])

    def update(state, tables, env_state, actions, decision, next_env_state, result, hp, live,
               ended=None):
        return independent_update(state, states_of(env_state.pos), actions,
                                  states_of(next_env_state.pos),
                                  start_states(tables, actions.shape[0]), env_state, result, hp,
                                  live, ended)

    return Learner(name=name, n_words=n, init=init, act=act, update=update, sync=sync,
                   value_counts={"q": n * n_states * N_ACTIONS})


def make_il(tables, *, dtype) -> Learner:
    """Independent Q-learners: state = own cell, 4 actions each."""
    return _make_per_agent("il", tables, joint=False, dtype=dtype)


def make_js(tables, *, dtype) -> Learner:
    """Joint-state learners: state = all agents' cells, 4 own actions each."""
    return _make_per_agent("js", tables, joint=True, dtype=dtype)


def make_mmdp(tables, *, dtype) -> Learner:
    """One joint-action learner over joint states, reward = the sum of the agents' rewards."""
    n, n_cells = tables.n_agents, tables.n_cells
    n_states, n_joint = n_cells ** n, N_ACTIONS ** n

    def start_state(tables, batch):
        return jnp.broadcast_to(joint_index(tables.start, n_cells), (batch, 1))

    def init(keys, tables, hp):
        q = jnp.zeros((keys.shape[0], 1, n_states, n_joint), dtype)
        start = start_state(tables, keys.shape[0])
        return cache_rows(q, start, start)

    def sync(state, tables, env_state):
        batch = env_state.pos.shape[0]
        return cache_rows(state.q, joint_index(env_state.pos, n_cells)[:, None],
                          start_state(tables, batch))

    def act(state, tables, env_state, words, hp):
        joint_action = epsilon_greedy(state.rows, hp.epsilon[:, None], words)[:, 0]
        actions = jnp.stack([(joint_action // N_ACTIONS ** (n - 1 - i)) % N_ACTIONS
                             for i in range(n)], -1)
        return actions.astype(jnp.int32), no_coordination(words.shape[0])

    def update(state, tables, env_state, actions, decision, next_env_state, result, hp, live,
               ended=None):
        s = joint_index(env_state.pos, n_cells)[:, None]
        a = joint_index(actions, N_ACTIONS)[:, None]
        reward = sum(result.reward[:, i] for i in range(n))[:, None]
        ended = result.done if ended is None else ended
        return cached_update(state, s, a, reward, joint_index(next_env_state.pos, n_cells)[:, None],
                             start_state(tables, s.shape[0]), result.done[:, None],
                             live[:, None], hp.alpha, hp.gamma, ended[:, None])

    return Learner(name="mmdp", n_words=1, init=init, act=act, update=update, sync=sync,
                   value_counts={"q": n_states * n_joint})
