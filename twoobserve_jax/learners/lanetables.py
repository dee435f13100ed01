"""Reading and writing one entry (or row) per lane and agent of tables shaped [B, n, ...].

The sparse-interaction learners keep several such tables (Q rows, sample windows, index
maps); each step reads and writes one entry or row of each per agent. For a few lanes
(``writes.sequential``) reads are dynamic slices and writes unrolled dynamic updates, which
XLA:CPU runs in place inside a block's one-kernel loop; for a batch, a gather through flat
indices and one scatter. A write must depend on every read of its table in the step (write
back what was read, changed or not, and read each entry once: a read is materialised, not
fused into its consumers): XLA otherwise copies the whole table to keep the read's operand
intact, a copy that costs more than the step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from twoobserve_jax.primitives import writes


def _lane_agent(shape: tuple[int, int]):
    lanes, agents = shape
    lane = jnp.broadcast_to(jnp.arange(lanes, dtype=jnp.int32)[:, None], shape)
    agent = jnp.broadcast_to(jnp.arange(agents, dtype=jnp.int32)[None, :], shape)
    return lane, agent


def _start(b: int, k: int, index, n_rest: int) -> tuple:
    return (jnp.int32(b), jnp.int32(k), *(i[b, k].astype(jnp.int32) for i in index),
            *(jnp.int32(0),) * n_rest)


def read(table: jnp.ndarray, *index: jnp.ndarray) -> jnp.ndarray:
    """table[b, k, *index[b, k]] for every lane b and agent k: [B, n, *rest] (``index``: one
    [B, n] int array per axis after the first two; rest: the axes not indexed)."""
    lanes, agents = table.shape[:2]
    rest = table.shape[2 + len(index):]
    if writes.sequential(lanes):
        sizes = (1, 1) + (1,) * len(index) + rest
        entries = [jax.lax.dynamic_slice(table, _start(b, k, index, len(rest)), sizes)
                   .reshape(rest) for b in range(lanes) for k in range(agents)]
        # Materialised once: fused into each of its consumers, the slice would be read again
        # by consumers that the table's write does not wait for.
        return jax.lax.optimization_barrier(jnp.stack(entries).reshape(lanes, agents, *rest))
    lane, agent = _lane_agent((lanes, agents))
    flat = lane * agents + agent
    for axis, i in enumerate(index):
        flat = flat * table.shape[2 + axis] + i.astype(jnp.int32)
    return table.reshape(-1, *rest)[flat]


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
    lane, agent = _lane_agent((lanes, agents))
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
