"""Writing one entry per lane (and table) into a table inside a block's loop.

Two ways to the same values, chosen by the batch's size, which is static: a scatter (one
kernel; the fastest for a big batch), or, for at most ``SEQUENTIAL_MAX_LANES`` lanes, one
``dynamic_update_slice`` per entry in a loop. XLA:CPU compiles a loop without scatter into one
function (:mod:`twoobserve_jax.primitives.backend`), so a small chunk's whole block runs as one
kernel instead of launching a kernel per operation each step. Bit for bit the same: every entry is
written once, and an added entry is the same float addition either way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Up to here a step in one kernel beats the thunk runtime (docs/speed.md has the figures).
SEQUENTIAL_MAX_LANES = 16


def sequential(lanes: int) -> bool:
    """Whether a batch of ``lanes`` lanes writes its entries one by one (no scatter)."""
    return lanes <= SEQUENTIAL_MAX_LANES


def _index(i):
    return jnp.asarray(i).astype(jnp.int32)


def add_at(table: jnp.ndarray, coords: tuple, delta: jnp.ndarray) -> jnp.ndarray:
    """``table`` (leading axis: B lanes) with ``delta`` [k] added at the entries whose
    coordinates are ``coords`` (one [k] int32 array per axis; distinct entries). The scatter
    goes through flat indices, which XLA's CPU scatter handles faster than batched index
    dimensions; the loop writes the table in its own shape (through a reshape, XLA:CPU copied
    the whole table every step)."""
    if not sequential(table.shape[0]):
        strides = [int(np.prod(table.shape[d + 1:])) for d in range(table.ndim)]
        index = sum(coord * stride for coord, stride in zip(coords, strides))
        return table.reshape(-1).at[index].add(delta, unique_indices=True).reshape(table.shape)
    ones = (1,) * table.ndim
    # Computed apart from the add, as the scatter has it: fused into one function, XLA:CPU
    # may contract alpha * (target - q) + q into a fused multiply-add, one ulp off the
    # scatter's sum (seen on mmdp's one-lane chunk).
    delta = jax.lax.optimization_barrier(delta)

    def add_one(i, table):
        at = tuple(_index(coord[i]) for coord in coords)
        value = jax.lax.dynamic_slice(table, at, ones) + delta[i]
        return jax.lax.dynamic_update_slice(table, value, at)

    return jax.lax.fori_loop(0, delta.shape[0], add_one, table)


def set_rows(rows: jnp.ndarray, slot: jnp.ndarray, row: jnp.ndarray) -> jnp.ndarray:
    """``rows`` [B, K, M] with lane b's row ``slot[b]`` (in [0, K)) set to ``row[b]`` [M]."""
    lanes = rows.shape[0]
    if not sequential(lanes):
        return rows.at[jnp.arange(lanes), slot].set(row, unique_indices=True)

    def set_one(b, rows):
        return jax.lax.dynamic_update_slice(rows, row[b][None, None],
                                            (_index(b), _index(slot[b]), jnp.int32(0)))

    return jax.lax.fori_loop(0, lanes, set_one, rows)

