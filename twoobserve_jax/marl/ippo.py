"""IPPO: independent PPO, one network shared by the agents, its critic on the agent's own
observation (``marl.ppo``), as JaxMARL's ``ippo_ff`` baselines train it. A pure
``make_train(config)`` in the style of purejaxrl returns ``train(key)``, which jits and vmaps
over seeds:

    train = jax.jit(jax.vmap(make_train({"ENV_NAME": "isr", "TOTAL_TIMESTEPS": 1e6})))
    out = train(jax.random.split(jax.random.PRNGKey(0), 10))
    out["metrics"]["evaluation"]["greedy"]["steps"]  # [seeds, checkpoints, episodes]
"""

from __future__ import annotations

from twoobserve_jax.marl import ppo, training

NAME = "IPPO"
DEFAULTS = ppo.DEFAULTS


def configure(config: dict | None = None) -> dict:
    return ppo.configure(NAME, config)


def make_parts(config: dict | None = None):
    return ppo.make_parts(configure(config), centralised=False)


def make_train(config: dict | None = None):
    config = configure(config)
    return training.make_train(ppo.make_parts(config, centralised=False), config)


def policy(config: dict | None = None):
    return ppo.policy(configure(config), centralised=False)
