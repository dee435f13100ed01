"""VDN: value decomposition networks: Q_tot, the sum of the live agents' values, trained on
the team reward (``marl.qlearning``), with a flashbax replay buffer, as JaxMARL's
Q-learning baselines train it, feed-forward.

    out = jax.jit(jax.vmap(make_train({"ENV_NAME": "isr", "TOTAL_TIMESTEPS": 1e6})))(keys)
"""

from __future__ import annotations

from twoobserve_jax.marl import qlearning
from twoobserve_jax.marl.training import learner_functions

NAME, MIXER = "VDN", "vdn"
DEFAULTS = qlearning.defaults(MIXER)
configure, make_parts, make_train, policy = learner_functions(
    lambda config: qlearning.configure(NAME, config, MIXER),
    lambda config: qlearning.make_parts(config, MIXER),
    lambda config: qlearning.policy(config, MIXER))
