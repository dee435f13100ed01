"""IPPO: independent PPO, one network shared by the agents, its critic on the agent's own
observation (``marl.ppo``), as JaxMARL's ``ippo_ff`` baselines train it. A pure
``make_train(config)`` in the style of purejaxrl returns ``train(key)``, which jits and vmaps
over seeds:

    train = jax.jit(jax.vmap(make_train({"ENV_NAME": "isr", "TOTAL_TIMESTEPS": 1e6})))
    out = train(jax.random.split(jax.random.PRNGKey(0), 10))
    out["metrics"]["evaluation"]["greedy"]["steps"]  # [seeds, checkpoints, episodes]
"""

from __future__ import annotations

from twoobserve_jax.marl import ppo
from twoobserve_jax.marl.training import learner_functions

NAME = "IPPO"
DEFAULTS = ppo.DEFAULTS
configure, make_parts, make_train, policy = learner_functions(
    lambda config: ppo.configure(NAME, config),
    lambda config: ppo.make_parts(config, centralised=False),
    lambda config: ppo.policy(config, centralised=False))
