"""MAPPO: PPO with one actor shared by the agents on their own observations and a
centralised critic on the world state (every agent's cell one-hot and its active flag) with
the agent's one-hot id (``marl.ppo``), as JaxMARL's MAPPO baselines train it, feed-forward.

    out = jax.jit(jax.vmap(make_train({"ENV_NAME": "two_robot"})))(keys)
"""

from __future__ import annotations

from twoobserve_jax.marl import ppo, training

NAME = "MAPPO"
DEFAULTS = ppo.DEFAULTS


def configure(config: dict | None = None) -> dict:
    return ppo.configure(NAME, config)


def make_parts(config: dict | None = None):
    return ppo.make_parts(configure(config), centralised=True)


def make_train(config: dict | None = None):
    config = configure(config)
    return training.make_train(ppo.make_parts(config, centralised=True), config)


def policy(config: dict | None = None):
    return ppo.policy(configure(config), centralised=True)
