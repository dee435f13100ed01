"""MAPPO: PPO with one actor shared by the agents on their own observations and a
centralised critic on the world state (every agent's cell one-hot and its active flag) with
the agent's one-hot id (``marl.ppo``), as JaxMARL's MAPPO baselines train it, feed-forward.

    out = jax.jit(jax.vmap(make_train({"ENV_NAME": "two_robot"})))(keys)
"""

from __future__ import annotations

from twoobserve_jax.marl import ppo
from twoobserve_jax.marl.training import learner_functions

NAME = "MAPPO"
DEFAULTS = ppo.DEFAULTS
configure, make_parts, make_train, policy = learner_functions(
    lambda config: ppo.configure(NAME, config),
    lambda config: ppo.make_parts(config, centralised=True),
    lambda config: ppo.policy(config, centralised=True))
