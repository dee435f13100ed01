"""Tabular Q-learning for every learner: acting, the one TD update, and the one way to read
and write a learner's tables.

- Acting: epsilon-greedy with uniform random tie-breaking, read from one 32-bit word: the low
  16 bits decide whether to explore, the high 16 bits pick either the random action (when
  exploring) or one of the tied greedy actions (when not); only one of the two is used in any
  step, so they can share bits.
- Learning: ``alpha_td_error``, alpha * (target - Q(s, a)), the change of every learner's
  values.
- Tables: every table's leading axes are [B lanes, K tables] (one table per agent, or one).
  il, js, mmdp and 2observe keep Q tables [B, K, S, A] with their rows at the current and
  start states cached (``CachedQ``, ``cached_update``); cq and loc read and write one entry
  or row per lane and agent of several tables (``read``, ``write``, ``masked_write``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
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


def alpha_td_error(q_sa: jnp.ndarray, reward: jnp.ndarray, q_next_max: jnp.ndarray,
                   terminal: jnp.ndarray, alpha: jnp.ndarray, gamma: jnp.ndarray, *,
                   round_bootstrap: bool = False) -> jnp.ndarray:
    """alpha * (target - Q(s, a)), target = r at termination, r + gamma max Q(s') otherwise:
    the TD step of every learner's values.

    Truncation is not termination: a capped episode's last step still bootstraps.
    ``round_bootstrap``: gamma max Q(s') is rounded before r is added (cq, loc); otherwise
    XLA:CPU fuses the multiply and the add into one multiply-add, one rounding (il, js, mmdp,
    2observe). The two differ by at most one rounding of the target; the golden hashes fix
    each learner's form."""
    if round_bootstrap:  # the select between the multiply and the add keeps them apart
        target = reward + jnp.where(terminal, 0.0, gamma * q_next_max)
    else:
        target = reward + gamma * jnp.where(terminal, 0.0, q_next_max)
    return alpha * (target - q_sa)


# Reads go through flat indices, which XLA's CPU gather handles faster than batched index
# dimensions; writes through ``writes.add_at`` (an added delta) or ``write`` (a set value).


def _flat_index(table: jnp.ndarray, index: tuple) -> jnp.ndarray:
    """[B, K] numbers of the entries (or rows) table[b, k, *index[b, k]] in the table
    flattened over its first 2 + len(index) axes."""
    lanes, tables = table.shape[:2]
    sizes = table.shape[2:2 + len(index)]
    n_entries = lanes * tables * math.prod(sizes)
    # int64 only past int32's range (a batch of huge joint tables, shaped to be refused by
    # the memory estimate); int32 otherwise, XLA's faster gather.
    dtype = jnp.int64 if n_entries >= 2**31 else jnp.int32
    flat = (jnp.arange(lanes, dtype=dtype)[:, None] * tables
            + jnp.arange(tables, dtype=dtype)[None, :])
    for size, i in zip(sizes, index):
        flat = flat * size + i.astype(dtype)
    return flat


def _gather(table: jnp.ndarray, *index: jnp.ndarray) -> jnp.ndarray:
    rest = table.shape[2 + len(index):]
    return table.reshape(-1, *rest)[_flat_index(table, index)]


def q_rows(q: jnp.ndarray, states: jnp.ndarray) -> jnp.ndarray:
    """[B, K, A]: each table's Q values at its state (q [B, K, S, A], states [B, K])."""
    return _gather(q, states)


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
    delta = alpha_td_error(pick(rows, actions), rewards.astype(q.dtype), row_max(next_rows),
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


# One entry (or row) per lane and table of tables shaped [B, n, ...], as cq and loc keep them
# (Q rows, sample windows, index maps). For a few lanes (``writes.sequential``) reads are
# dynamic slices and writes unrolled dynamic updates, which XLA:CPU runs in place inside a
# block's one-kernel loop; for a batch, a gather through flat indices and one scatter. A write
# must depend on every read of its table in the step (write back what was read, changed or
# not, and read each entry once: a read is materialised, not fused into its consumers): XLA
# otherwise copies the whole table to keep the read's operand intact, a copy that costs more
# than the step.


def _start(b: int, k: int, index, n_rest: int) -> tuple:
    return (jnp.int32(b), jnp.int32(k), *(i[b, k].astype(jnp.int32) for i in index),
            *(jnp.int32(0),) * n_rest)


def read(table: jnp.ndarray, *index: jnp.ndarray) -> jnp.ndarray:
    """table[b, k, *index[b, k]] for every lane b and agent k: [B, n, *rest] (``index``: one
    [B, n] int array per axis after the first two; rest: the axes not indexed)."""
    lanes, agents = table.shape[:2]
    rest = table.shape[2 + len(index):]
    if not writes.sequential(lanes):
        return _gather(table, *index)
    sizes = (1, 1) + (1,) * len(index) + rest
    entries = [jax.lax.dynamic_slice(table, _start(b, k, index, len(rest)), sizes)
               .reshape(rest) for b in range(lanes) for k in range(agents)]
    # Materialised once: fused into each of its consumers, the slice would be read again by
    # consumers that the table's write does not wait for.
    return jax.lax.optimization_barrier(jnp.stack(entries).reshape(lanes, agents, *rest))


def write(table: jnp.ndarray, values: jnp.ndarray, *index: jnp.ndarray) -> jnp.ndarray:
    """``table`` with entry (or row) [b, k, *index[b, k]] set to values[b, k] ([B, n, *rest])
    for every lane b and agent k."""
    lanes, agents = table.shape[:2]
    rest = table.shape[2 + len(index):]
    values = values.astype(table.dtype)
    if writes.sequential(lanes):
        shape = (1, 1) + (1,) * len(index) + rest
        for b in range(lanes):
            for k in range(agents):
                table = jax.lax.dynamic_update_slice(table, values[b, k].reshape(shape),
                                                     _start(b, k, index, len(rest)))
        return table
    lane = jnp.broadcast_to(jnp.arange(lanes, dtype=jnp.int32)[:, None], (lanes, agents))
    agent = jnp.broadcast_to(jnp.arange(agents, dtype=jnp.int32)[None, :], (lanes, agents))
    return table.at[(lane, agent, *(i.astype(jnp.int32) for i in index))].set(
        values, unique_indices=True)


def clip_index(index: jnp.ndarray, size: int) -> jnp.ndarray:
    """``index`` clipped into [0, size): where a masked write goes when the mask is off."""
    return jnp.clip(index, 0, size - 1).astype(jnp.int32)


def masked_write(table, mask, values, *index):
    """``write`` where ``mask`` [B, n], the old entry (or row) elsewhere; ``index`` must be in
    range (``clip_index``)."""
    old = read(table, *index)
    mask = mask.reshape(mask.shape + (1,) * (old.ndim - mask.ndim))
    return write(table, jnp.where(mask, values, old), *index)


def td_learned(table, mask, reward, next_max, terminal, alpha, gamma, *index):
    """``table`` with entry [b, k, *index[b, k]] moved by its ``alpha_td_error`` (the bootstrap
    rounded) where ``mask`` [B, n] (reward, next_max, terminal: [B, n]; alpha, gamma: [B, 1]
    or [B, n]); the TD update of cq's and loc's tables."""
    old = read(table, *index)  # read once: the write's old entry too
    delta = alpha_td_error(old, reward, next_max, terminal, alpha, gamma, round_bootstrap=True)
    return write(table, jnp.where(mask, old + delta, old), *index)
