"""The deep learners by name, and the tabular protocol's evaluation of any of them.

Each learner module has ``NAME``, ``DEFAULTS``, ``configure(config)``, ``make_train(config)``
(a pure ``train(key) -> {"runner_state", "metrics"}``), ``make_parts(config)`` (its
``marl.training.Parts``, for a host loop) and ``policy(config) -> (act, init)``.

    params = out["runner_state"][0].params  # a vmapped train's, leading axis: seeds
    evaluation = evaluate("vdn", config, params)  # {"greedy": ..., "sampled": ...}
"""

from __future__ import annotations

import jax

from twoobserve_jax.marl import ippo, iql, mappo, qmix, vdn
from twoobserve_jax.marl.evaluation import evaluate_seeds
from twoobserve_jax.options import DEFAULT_EVALUATION_EPISODES, EVAL_STEP_CAP

LEARNERS = {"ippo": ippo, "mappo": mappo, "iql": iql, "vdn": vdn, "qmix": qmix}


def learner(name: str):
    """The module of the deep learner ``name``, else a ValueError naming the known ones."""
    if name not in LEARNERS:
        raise ValueError(f"deep learner {name!r}: use one of {', '.join(LEARNERS)}")
    return LEARNERS[name]


def evaluate(name: str, config: dict | None, params, episodes: int = DEFAULT_EVALUATION_EPISODES,
             cap: int = EVAL_STEP_CAP, key=None) -> dict:
    """The greedy protocol (``marl.evaluation``) for every seed of trained ``params``
    (leading axis: seeds)."""
    module = learner(name)
    config = module.configure(config)
    act, init = module.policy(config)
    one_seed = jax.eval_shape(init, jax.random.PRNGKey(0))
    return evaluate_seeds(config, act, params, one_seed, episodes, cap, key)
