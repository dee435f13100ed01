"""A bundled map (or any map file) as a JaxMARL environment, over the engine's own step.

    env = GridworldEnv("tunnel_to_goal", observation="sight", max_steps=1000)
    obs, state = env.reset(key)
    obs, state, rewards, dones, infos = env.step(key, state, {"agent_0": 1, "agent_1": 3})

The dynamics are ``world.env.step``, the one the tabular learners train on (docs/rules.md):
wall bumps -1, collisions -10 per colliding pair (cascading to a fixed point with three and
four agents), +20 at the goal. An agent at its goal is absorbed: done, reward 0, and a fixed
observation (zeros) from then on. JaxMARL has no unbounded episodes: an episode ends when
every agent has arrived or after ``max_steps`` steps; ``infos["truncated"]`` says whether the
cap ended it, and ``step`` resets an ended episode (JaxMARL's auto-reset). ``world_state``
gives a global state for centralised critics (every agent's cell one-hot, and its active flag).

Bad input: an unknown observation or ``max_steps`` < 1 when the environment is made; a missing
agent, a non-integer action or one of a shape other than () or (1,) at trace time; an action's
value outside 0..3 where it is concrete (outside a jit). Inside a jit a value cannot be
checked: an out-of-range action is clipped by the table look-up, so check actions where they
are made.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxmarl.environments import spaces
from jaxmarl.environments.multi_agent_env import MultiAgentEnv

from twoobserve_jax.options import ENV_STEP_CAP
from twoobserve_jax.marl.observations import check_observation, observation_size, observe
from twoobserve_jax.world import env as world_env
from twoobserve_jax.world.dynamics import N_ACTIONS
from twoobserve_jax.world.gridmap import GridMap
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.tables import EnvTables, build_tables


@struct.dataclass
class GridworldState:
    """pos, active: [n] the agents' cells and whether each is still on its way; step: the
    episode's steps so far; done: the episode has ended."""

    pos: jnp.ndarray
    active: jnp.ndarray
    step: jnp.ndarray
    done: jnp.ndarray


def check_agents(actions, agents, which: str) -> None:
    """``actions`` is a dict with one entry for each of ``agents``, else a ValueError."""
    if not isinstance(actions, dict) or set(actions) != set(agents):
        given = sorted(actions) if isinstance(actions, dict) else type(actions).__name__
        raise ValueError(f"actions: give one for {which} {', '.join(agents)}; got {given}")


class GridworldEnv(MultiAgentEnv):
    """Args:
      map_or_path: a bundled map's name, a map file's path or a ``GridMap``.
      observation: ``own``, ``sight`` or ``joint`` (``marl.observations``).
      max_steps: the episode's step cap (>= 1)."""

    def __init__(self, map_or_path: str | GridMap = "tunnel_to_goal", observation: str = "own",
                 max_steps: int = ENV_STEP_CAP):
        self.observation = check_observation(observation)
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
                or max_steps < 1:
            raise ValueError(f"max_steps={max_steps!r}: use a whole number of steps >= 1")
        self.max_steps = int(max_steps)
        self.grid = map_or_path if isinstance(map_or_path, GridMap) else load_map(map_or_path)
        tables = build_tables(self.grid, pairs=observation == "sight")
        self.tables = EnvTables(*map(jnp.asarray, tables))
        super().__init__(self.grid.n_agents)
        size = observation_size(observation, self.grid.n_free, self.num_agents)
        self.observation_spaces = {a: spaces.Box(0.0, 1.0, (size,), jnp.float32)
                                   for a in self.agents}
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.agents}

    def observation_space(self, agent: str):
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str):
        return self.action_spaces[self._known(agent)]

    @property
    def state_space(self) -> spaces.Box:
        """The space of :meth:`world_state`'s vector."""
        return spaces.Box(0.0, 1.0, (self.num_agents * (self.grid.n_free + 1),), jnp.float32)

    def _known(self, agent: str) -> str:
        if agent not in self.action_spaces:
            raise KeyError(f"agent {agent!r}: this map's agents are {', '.join(self.agents)}")
        return agent

    @property
    def name(self) -> str:
        return f"twoobserve-{self.grid.name}"

    @property
    def agent_classes(self) -> dict:
        return {"agent": list(self.agents)}

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key):
        start = world_env.reset(self.tables)
        state = GridworldState(pos=start.pos, active=start.active, step=jnp.int32(0),
                               done=jnp.bool_(False))
        return self.get_obs(state), state

    def step(self, key, state, actions, reset_state=None):
        self.check_actions(actions)
        return super().step(key, state, actions, reset_state)

    def check_actions(self, actions) -> None:
        """Every agent's action present, one integer each, of shape () or (1,) (what JaxMARL's
        baselines pass: their ``unbatchify`` keeps a trailing axis); in 0..3 where concrete."""
        check_agents(actions, self.agents, "each of")
        for agent, action in actions.items():
            action = jnp.asarray(action) if not isinstance(action, jax.core.Tracer) else action
            if action.shape not in ((), (1,)) or not jnp.issubdtype(action.dtype, jnp.integer):
                raise ValueError(f"actions[{agent!r}]: one integer action (0..3) of shape () "
                                 f"or (1,), got shape {action.shape} and dtype {action.dtype}")
            if isinstance(action, jax.core.Tracer):
                continue
            value = int(action.reshape(()))
            if not 0 <= value < N_ACTIONS:
                raise ValueError(f"actions[{agent!r}] = {value}: use 0..3 (N, E, S, W)")

    def step_env(self, key, state, actions):
        joint = jnp.stack([jnp.asarray(actions[a], jnp.int32).reshape(()) for a in self.agents])
        moved, result = world_env.step(self.tables,
                                       world_env.EnvState(state.pos, state.active), joint)
        steps = state.step + 1
        arrived = ~moved.active.any()
        truncated = (steps >= self.max_steps) & ~arrived
        ended = arrived | truncated
        new = GridworldState(pos=moved.pos, active=moved.active, step=steps, done=ended)
        rewards = {a: result.reward[k].astype(jnp.float32) for k, a in enumerate(self.agents)}
        dones = {a: ~moved.active[k] | ended for k, a in enumerate(self.agents)}
        dones["__all__"] = ended
        n = self.num_agents
        infos = {"truncated": jnp.full((n,), truncated), "collided": result.collided,
                 "collisions": jnp.full((n,), result.collisions), "bumped": result.bumped,
                 "reached": result.reached}
        return self.get_obs(new), new, rewards, dones, infos

    def get_obs(self, state) -> dict:
        values = observe(self.observation, self.tables, state.pos, state.active)
        return {a: values[k] for k, a in enumerate(self.agents)}

    @partial(jax.jit, static_argnums=(0,))
    def get_avail_actions(self, state) -> dict:
        """Every move is available to every agent (a bump is a legal, costly move)."""
        return {a: jnp.ones(N_ACTIONS, bool) for a in self.agents}

    def world_state(self, state) -> jnp.ndarray:
        """[n (F + 1)] float32: every agent's cell one-hot and its active flag."""
        cells = jax.nn.one_hot(state.pos, self.grid.n_free, dtype=jnp.float32)
        return jnp.concatenate([cells, state.active[:, None].astype(jnp.float32)], -1).ravel()
