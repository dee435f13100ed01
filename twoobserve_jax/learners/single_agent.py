"""What ``cq`` knows before it meets the other agent: each agent's single-agent Q and reward
tables on the map, and the critical values of its detection test. NumPy, built once per map
and parameter set, before anything compiles; JAX-free.

- ``prior_q(tables, gamma)``: value iteration on each agent's own MDP, the other agent absent,
  with the map's rewards (-1 a wall bump, +20 its goal, which ends the episode; 0 otherwise):
  Q_k(s, a) = r(s, a) + gamma max_a' Q_k(s', a'), with no bootstrap at the goal.
- ``prior_reward(tables)``: r(s, a) itself, the mean a detection test holds rewards against.
- ``critical_values(window, significance)``: Student's t quantiles of a one-sided test at
  ``significance``, per window fill.
"""

from __future__ import annotations

import numpy as np

from twoobserve_jax.world.dynamics import N_ACTIONS, REWARD_GOAL, REWARD_WALL


def prior_reward(tables) -> np.ndarray:
    """[n, F, 4] float64: each agent's single-agent reward for action a at cell s."""
    next_cell, bump = np.asarray(tables.next_cell), np.asarray(tables.bump)
    goals = np.asarray(tables.goal)
    reward = np.where(bump, REWARD_WALL, 0.0)[None].repeat(len(goals), 0)
    for k, goal in enumerate(goals):
        reward[k] += np.where((next_cell == goal) & (np.arange(len(next_cell))[:, None] != goal),
                              REWARD_GOAL, 0.0)
    return reward


def prior_q(tables, gamma: float, tolerance: float = 0.0, max_sweeps: int | None = None
            ) -> np.ndarray:
    """[n, F, 4] float64: each agent's optimal single-agent Q by value iteration (synchronous
    sweeps until no value changes by more than ``tolerance``; the map is deterministic, so
    after at most F sweeps none changes at all). Q at an agent's own goal is 0: the episode
    has ended there."""
    next_cell = np.asarray(tables.next_cell)
    n_cells = next_cell.shape[0]
    reward = prior_reward(tables)
    goals = np.asarray(tables.goal)
    q = np.zeros((len(goals), n_cells, N_ACTIONS))
    terminal = np.zeros_like(q, bool)
    for k, goal in enumerate(goals):
        terminal[k] = next_cell == goal
        terminal[k, goal] = True  # nothing is done at the goal itself
    max_sweeps = max_sweeps or n_cells + 2
    for _ in range(max_sweeps):
        value = q.max(-1)  # [n, F]
        bootstrap = np.take_along_axis(value[:, None, :].repeat(n_cells, 1),
                                       next_cell[None].repeat(len(goals), 0), axis=-1)
        new = np.where(terminal, reward, reward + gamma * bootstrap)
        for k, goal in enumerate(goals):
            new[k, goal] = 0.0
        change = np.abs(new - q).max()
        q = new
        if change <= tolerance:
            return q
    raise RuntimeError(f"value iteration did not converge in {max_sweeps} sweeps")


def critical_values(window: int, significance: float) -> np.ndarray:
    """[window + 1] float64: entry m is the t quantile t_{1 - significance, m - 1}, so that a
    window of m samples with mean x, sample deviation sd rejects "mean >= mu" when
    (x - mu) sqrt(m) / sd < -entry; inf where m < 2 (no test)."""
    from scipy import stats

    out = np.full(window + 1, np.inf)
    fills = np.arange(2, window + 1)
    out[2:] = stats.t.ppf(1.0 - significance, fills - 1)
    return out
