"""Shared test fixtures: tables and batched inputs for one lane; the scripts' diagnostics."""

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from twoobserve_jax import load_map
from twoobserve_jax.learners import HParams
from twoobserve_jax.world.env import EnvState, step
from twoobserve_jax.world.tables import EnvTables, build_tables

ALPHA, GAMMA = 0.05, 0.9
# scripts/ holds the engine's diagnostics (kernels.py), which the tests read too.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


def tables_of(name):
    grid = load_map(name)
    return grid, EnvTables(*map(jnp.asarray, build_tables(grid)))


def hparams(batch=1, dtype="float32", **values):
    """Per-lane hyperparameters; float32, as the learners these tests make without x64."""
    return HParams.per_lane(batch, dtype, **values)


def one_lane_state(grid, cells, active=(True, True)):
    """EnvState for one lane with agents on the given (row, column) cells."""
    pos = jnp.asarray([[grid.cell_number(c) for c in cells]], jnp.int32)
    return EnvState(pos=pos, active=jnp.asarray([active]))


def transition(tables, state, actions):
    actions = jnp.asarray([actions], jnp.int32)
    nxt, result = step(tables, state, actions)
    return actions, nxt, result


def td(q, r, q_next_max, terminal):
    """The expected update in float32, in the order the learner computes it."""
    q, r, m = np.float32(q), np.float32(r), np.float32(q_next_max)
    target = r + np.float32(GAMMA) * (np.float32(0) if terminal else m)
    return q + np.float32(ALPHA) * (target - q)


def small_program(name, map_name, lanes, episodes=10, chunks=None):
    """A float64 program of ``lanes`` lanes (seeds 0..lanes-1) on the rules' defaults, in chunks
    of ``chunks`` (default: the runner's). Call it inside ``jax.enable_x64(True)``."""
    from twoobserve_jax.engine import default_program

    return default_program(name, build_tables(load_map(map_name)), lanes, episodes,
                           chunks=chunks)
