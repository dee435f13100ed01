"""QMIX: Q_tot, a monotonic mixing of the live agents' values by hypernetworks of the world
state, trained on the team reward (``marl.qlearning``), with a flashbax replay buffer, as JaxMARL's
Q-learning baselines train it, feed-forward.

    out = jax.jit(jax.vmap(make_train({"ENV_NAME": "isr", "TOTAL_TIMESTEPS": 1e6})))(keys)
"""

from __future__ import annotations

from twoobserve_jax.marl import qlearning
from twoobserve_jax.marl.training import learner_functions

NAME, MIXER = "QMIX", "qmix"
DEFAULTS = qlearning.defaults(MIXER)
configure, make_parts, make_train, policy = learner_functions(
    lambda config: qlearning.configure(NAME, config, MIXER),
    lambda config: qlearning.make_parts(config, MIXER),
    lambda config: qlearning.policy(config, MIXER))
