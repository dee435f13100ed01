"""Tabular Q-learning pieces shared by every learner.

epsilon-greedy with uniform random tie-breaking, read from one 32-bit word:
the low 16 bits decide whether to explore, the high 16 bits pick either the
random action (when exploring) or one of the tied greedy actions (when not);
only one of the two is used in any step, so they can share bits.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from twoobserve_jax.primitives import rng, writes


def row_max(values: jnp.ndarray) -> jnp.ndarray:
    """max over the last (tiny) axis, unrolled so it fuses with its neighbours."""
    out = values[..., 0]
    for a in range(1, values.shape[-1]):
        out = jnp.maximum(out, values[..., a])
    return out


def argmax_random_ties(values: jnp.ndarray, field16: jnp.ndarray,
                       allowed: jnp.ndarray | None = None) -> jnp.ndarray:
    """Index of a maximal entry of values [..., A], uniform among ties (restricted to
    ``allowed``; if nothing is allowed, index 0). Unrolled over A: elementwise only."""
    if allowed is not None:
        values = jnp.where(allowed, values, -jnp.inf)
    best = row_max(values)
    ties = [values[..., a] == best for a in range(values.shape[-1])]
    count = sum((t.astype(jnp.int32) for t in ties), jnp.zeros(best.shape, jnp.int32))
    pick = rng.choose(field16, count)
    seen = jnp.zeros(best.shape, jnp.int32)
    action = jnp.zeros(best.shape, jnp.int32)
    for a, tie in enumerate(ties):
        action = jnp.where(tie & (seen == pick), a, action)
        seen = seen + tie
    return action


def epsilon_greedy(q_row: jnp.ndarray, epsilon: jnp.ndarray, word: jnp.ndarray) -> jnp.ndarray:
    """An action for Q values q_row [..., A]: uniform over all A with probability epsilon,
    else greedy with uniform tie-breaking."""
    n_actions = q_row.shape[-1]
    explore = rng.below(rng.low16(word), epsilon)
    random_action = rng.choose(rng.high16(word), jnp.int32(n_actions))
    greedy = argmax_random_ties(q_row, rng.high16(word))
    return jnp.where(explore, random_action, greedy)


def td_delta(q_sa: jnp.ndarray, reward: jnp.ndarray, q_next_max: jnp.ndarray,
             terminal: jnp.ndarray, alpha: jnp.ndarray, gamma: jnp.ndarray) -> jnp.ndarray:
    """alpha * (target - Q(s, a)), target = r at termination, r + gamma max Q(s') otherwise.

    Truncation is not termination: a capped episode's last step still bootstraps."""
    target = reward + gamma * jnp.where(terminal, 0.0, q_next_max)
    return alpha * (target - q_sa)


# Q tables are [B, K, S, A]: B lanes, K tables per lane (one per agent, or one), S states,
# A actions. Reads go through flat indices, which XLA's CPU gather handles faster than
# batched index dimensions; writes through ``writes.add_at``.


def _flat_rows(q: jnp.ndarray, states: jnp.ndarray) -> jnp.ndarray:
    """[B, K] row numbers of q.reshape(-1, A) for each lane's and table's state."""
    lanes, tables, n_states, _ = q.shape
    # int64 only past int32's range (a batch of huge joint tables, shaped to be refused by
    # the memory estimate); int32 otherwise, XLA's faster gather.
    index = jnp.int64 if lanes * tables * n_states >= 2**31 else jnp.int32
    base = (jnp.arange(lanes, dtype=index)[:, None] * tables
            + jnp.arange(tables, dtype=index)[None, :]) * n_states
    return base + states


def q_rows(q: jnp.ndarray, states: jnp.ndarray) -> jnp.ndarray:
    """[B, K, A]: each table's Q values at its state (states [B, K])."""
    return q.reshape(-1, q.shape[-1])[_flat_rows(q, states)]


def q_add(q: jnp.ndarray, states: jnp.ndarray, actions: jnp.ndarray,
          delta: jnp.ndarray) -> jnp.ndarray:
    """q with delta [B, K] added at each table's (state, action)."""
    lanes, tables = states.shape
    lane = jnp.broadcast_to(jnp.arange(lanes, dtype=jnp.int32)[:, None], states.shape)
    table = jnp.broadcast_to(jnp.arange(tables, dtype=jnp.int32)[None, :], states.shape)
    coords = (lane, table, states.astype(jnp.int32), actions.astype(jnp.int32))
    return writes.add_at(q, tuple(c.reshape(-1) for c in coords), delta.reshape(-1))


class CachedQ(NamedTuple):
    """Q tables with their rows at the lanes' current and start states cached.

    q: [B, K, S, A]; rows: [B, K, A], each table's row at the current state; start_rows:
    [B, K, A], at the start state. The caches hold exactly the tables' values, so a step reads
    the table once (at the next state) instead of three times, and an episode's reset needs no
    read at all. ``cached_update`` keeps them exact."""

    q: jnp.ndarray
    rows: jnp.ndarray = ()
    start_rows: jnp.ndarray = ()


# Fields that are derived from the tables (not saved, recomputed by ``sync``).
CACHE_FIELDS = ("rows", "start_rows")


def cache_rows(q: jnp.ndarray, states: jnp.ndarray, start_states: jnp.ndarray) -> CachedQ:
    """CachedQ of tables q at states and start_states ([B, K] each)."""
    return CachedQ(q=q, rows=q_rows(q, states), start_rows=q_rows(q, start_states))


def pick(values: jnp.ndarray, index: jnp.ndarray) -> jnp.ndarray:
    """values[..., index] for a tiny last axis, unrolled into selects."""
    out = values[..., 0]
    for a in range(1, values.shape[-1]):
        out = jnp.where(index == a, values[..., a], out)
    return out


def cached_update(cached: CachedQ, states, actions, rewards, next_states, start_states,
                  terminal, mask, alpha, gamma, reset) -> CachedQ:
    """One Q-learning step on every table that keeps the row caches exact (tables with mask
    False keep their values; truncation is not termination): states, actions, rewards,
    next_states, start_states, terminal, mask, reset: [B, K]; alpha, gamma: [B]. ``reset``:
    the lane's episode ends, so the next state is the start state."""
    q, rows, start_rows = cached
    next_rows = q_rows(q, next_states)  # before the update, as the target needs
    delta = td_delta(pick(rows, actions), rewards.astype(q.dtype), row_max(next_rows),
                     terminal, alpha[:, None], gamma[:, None])
    delta = jnp.where(mask, delta, 0.0)
    q = q_add(q, states, actions, delta)
    # The one changed entry, patched into any cached row of the same state.
    hit = jnp.arange(q.shape[-1])[None, None, :] == actions[..., None]
    patched = lambda row, same: jnp.where(hit & same[..., None], row + delta[..., None], row)  # noqa: E731
    next_rows = patched(next_rows, next_states == states)
    start_rows = patched(start_rows, start_states == states)
    rows = jnp.where(reset[..., None], start_rows, next_rows)
    return CachedQ(q=q, rows=rows, start_rows=start_rows)
