"""What JaxMARL's baselines wrap their environments in, for :class:`GridworldEnv`.

- :class:`WorldStateWrapper`: MAPPO's centralised critic reads ``obs["world_state"]``, one row
  per agent ([n, size]), and sizes its input by ``world_state_size()``, as JaxMARL's MAPPO
  scripts' own world-state wrappers give them. Here each row is the environment's global state
  (:meth:`GridworldEnv.world_state`: every agent's cell one-hot and its active flag), the same
  for every agent. Wrap it before the log wrapper, as those scripts do:

      env = MPELogWrapper(WorldStateWrapper(GridworldEnv("tunnel_to_goal", "sight")))
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxmarl.wrappers.baselines import JaxMARLWrapper


class WorldStateWrapper(JaxMARLWrapper):
    """Adds ``obs["world_state"]`` [n, size] to every reset and step."""

    @partial(jax.jit, static_argnums=0)
    def reset(self, key):
        obs, state = self._env.reset(key)
        return self._with_world_state(obs, state), state

    @partial(jax.jit, static_argnums=0)
    def step(self, key, state, action):
        obs, state, reward, done, info = self._env.step(key, state, action)
        return self._with_world_state(obs, state), state, reward, done, info

    def _with_world_state(self, obs, state):
        row = self._env.world_state(state)
        return {**obs, "world_state": jnp.broadcast_to(row, (self._env.num_agents, row.size))}

    def world_state_size(self) -> int:
        return self._env.state_space.shape[0]
