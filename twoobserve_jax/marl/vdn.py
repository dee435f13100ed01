"""VDN: value decomposition networks: Q_tot, the sum of the live agents' values, trained on the team reward
(``marl.qlearning``), with a flashbax replay buffer, as JaxMARL's Q-learning baselines train
it, feed-forward.

    out = jax.jit(jax.vmap(make_train({"ENV_NAME": "isr", "TOTAL_TIMESTEPS": 1e6})))(keys)
"""

from __future__ import annotations

from twoobserve_jax.marl import qlearning, training

NAME = "VDN"
MIXER = "vdn"
DEFAULTS = {**qlearning.DEFAULTS, **(qlearning.MIXER_DEFAULTS if MIXER == "qmix" else {})}


def configure(config: dict | None = None) -> dict:
    return qlearning.configure(NAME, config, MIXER)


def make_parts(config: dict | None = None):
    return qlearning.make_parts(configure(config), MIXER)


def make_train(config: dict | None = None):
    config = configure(config)
    return training.make_train(qlearning.make_parts(config, MIXER), config)


def policy(config: dict | None = None):
    return qlearning.policy(configure(config), MIXER)
