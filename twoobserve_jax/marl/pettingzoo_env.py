"""A bundled map (or any map file) as a PettingZoo ``ParallelEnv``: NumPy in and out, over the
same step as :class:`~twoobserve_jax.marl.jaxmarl_env.GridworldEnv` (one jitted call a step).

    env = GridworldParallelEnv("isr", observation="own", max_steps=1000)
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

An agent that reaches its goal is terminated and leaves ``env.agents``; at the step cap every
agent still on its way is truncated. The dynamics have no randomness: ``seed`` seeds the
action spaces' ``sample`` only. Every call's actions are checked: one for each live agent, an
integer in 0..3. ``render_mode``: ``ansi`` (the map's text with the agents' digits where they
are), ``rgb_array`` (an image, :mod:`twoobserve_jax.marl.picture`) or ``human`` (that image in
a matplotlib window).
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from twoobserve_jax.marl import picture
from twoobserve_jax.marl.jaxmarl_env import GridworldEnv, check_agents
from twoobserve_jax.options import ENV_STEP_CAP
from twoobserve_jax.world.dynamics import N_ACTIONS


class GridworldParallelEnv(ParallelEnv):
    metadata = {"name": "twoobserve_gridworld_v0", "render_modes": ["ansi", "rgb_array", "human"],
                "render_fps": 4}

    def __init__(self, map_or_path="tunnel_to_goal", observation: str = "own",
                 max_steps: int = ENV_STEP_CAP, render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: use None, "
                             f"{', '.join(map(repr, self.metadata['render_modes']))}")
        self.env = GridworldEnv(map_or_path, observation, max_steps)
        self.render_mode = render_mode
        self.possible_agents = list(self.env.agents)
        self.agents = []
        self._step = jax.jit(self.env.step_env)
        self._reset = jax.jit(self.env.reset)
        self._state = None
        self._window = None
        self.state_space = spaces.Box(0.0, 1.0, self.env.state_space.shape, np.float32)

    @functools.lru_cache(maxsize=None)  # noqa: B019  one space object per agent, as the API asks
    def observation_space(self, agent):
        size = self.env.observation_space(agent).shape  # an unknown agent is named there
        return spaces.Box(0.0, 1.0, size, np.float32)

    @functools.lru_cache(maxsize=None)  # noqa: B019
    def action_space(self, agent):
        self.env.action_space(agent)
        return spaces.Discrete(N_ACTIONS)

    def reset(self, seed=None, options=None):
        if seed is not None:
            for k, agent in enumerate(self.possible_agents):
                self.action_space(agent).seed(seed + k)
        obs, self._state = self._reset(jax.random.PRNGKey(0))
        self.agents = list(self.possible_agents)
        return {a: np.asarray(obs[a]) for a in self.agents}, {a: {} for a in self.agents}

    def _started(self, call: str) -> None:
        if self._state is None:
            raise RuntimeError(f"call reset() before {call}()")

    def step(self, actions):
        self._started("step")
        self.check_actions(actions)
        joint = {a: np.int32(actions.get(a, 0)) for a in self.possible_agents}
        obs, self._state, rewards, dones, infos = self._step(jax.random.PRNGKey(0), self._state,
                                                             joint)
        live = list(self.agents)
        truncated = bool(infos["truncated"][0])
        arrived = {a: bool(infos["reached"][k]) for k, a in enumerate(self.possible_agents)}
        observations = {a: np.asarray(obs[a]) for a in live}
        reward = {a: float(rewards[a]) for a in live}
        terminations = {a: arrived[a] for a in live}
        truncations = {a: truncated and not arrived[a] for a in live}
        details = {a: {"collided": bool(infos["collided"][k]), "bumped": bool(infos["bumped"][k]),
                       "collisions": int(infos["collisions"][k])}
                   for k, a in enumerate(self.possible_agents) if a in live}
        self.agents = [a for a in live if not terminations[a] and not truncations[a]]
        return observations, reward, terminations, truncations, details

    def check_actions(self, actions) -> None:
        check_agents(actions, self.agents, "each live agent:")
        for agent, action in actions.items():
            if isinstance(action, bool) or not isinstance(action, (int, np.integer)) \
                    and not (isinstance(action, np.ndarray) and action.shape == ()
                             and np.issubdtype(action.dtype, np.integer)):
                raise ValueError(f"actions[{agent!r}] = {action!r}: one integer in 0..3")
            if not 0 <= int(action) < N_ACTIONS:
                raise ValueError(f"actions[{agent!r}] = {int(action)}: use 0..3 (N, E, S, W)")

    def state(self) -> np.ndarray:
        """The global state (``state_space``): every agent's cell one-hot and its active flag."""
        self._started("state")
        return np.asarray(self.env.world_state(self._state))

    def where(self) -> list:
        """Per agent its (row, column) now, or None once it has arrived."""
        cells = self.env.grid.free_cells
        return [cells[int(p)] if alive else None for p, alive in
                zip(np.asarray(self._state.pos), np.asarray(self._state.active))]

    def render(self):
        """``ansi``: the map's text with each live agent's digit where it is, then each live
        agent's (row, column); ``rgb_array``: the picture as an array; ``human``: the picture
        in a window. None before ``reset()`` or without a render mode."""
        if self.render_mode is None or self._state is None:
            return None
        where = self.where()
        if self.render_mode == "ansi":
            lines = [f"{a}: {cell}" for a, cell in zip(self.possible_agents, where) if cell]
            return self.env.grid.render(numbering=False, agents=where) + "\n" + "\n".join(lines)
        image = picture.picture(self.env.grid, where)
        if self.render_mode == "rgb_array":
            return image
        self._show(image)
        return None

    def _show(self, image) -> None:
        import matplotlib.pyplot as plt

        if self._window is None:
            figure, axes = plt.subplots()
            axes.set_axis_off()
            self._window = (figure, axes.imshow(image))
        else:
            self._window[1].set_data(image)
        plt.pause(1 / self.metadata["render_fps"])

    def close(self):
        if self._window is not None:
            import matplotlib.pyplot as plt
            plt.close(self._window[0])
            self._window = None
