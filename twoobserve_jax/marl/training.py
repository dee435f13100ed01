"""What every deep learner's ``train`` shares: its updates run in checkpointed chunks, with a
greedy evaluation (the tabular protocol, ``marl.evaluation``) before the first and after
each chunk, all in one program.

    runner_state, metrics = train_in_checkpoints(update, evaluate, params_of, runner_state,
                                                 eval_key, config, steps_per_update)

``metrics`` holds ``update``'s own metrics, one row per update, and:
- ``eval_timesteps`` [C + 1]: the environment steps (of all the seed's environments) before
  each evaluation, 0 first;
- ``evaluation``: ``{"greedy": ..., "sampled": ...}``, each leaf with a leading [C + 1].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from twoobserve_jax.marl.config import checkpoints


def train_in_checkpoints(update, evaluate, params_of, runner_state, eval_key, config: dict,
                         steps_per_update: int):
    """Args:
      update: ``(runner_state, None) -> (runner_state, metrics)``, one rollout and its
        learning (a ``lax.scan`` body).
      evaluate: ``(params, key) -> evaluation`` (``marl.evaluation.make_evaluate``).
      params_of: ``runner_state -> params`` that ``evaluate`` takes.
      runner_state: the training carry.
      eval_key: the evaluations' key (an evaluation's sampled episodes fold in its index).
      config: a configured learner config (``NUM_UPDATES``, ``TEST_INTERVAL``).
      steps_per_update: environment steps a rollout takes (``NUM_ENVS x NUM_STEPS``).
    Returns:
      ``(runner_state, metrics)`` after ``C x interval`` updates (``config.checkpoints``)."""
    n_checkpoints, interval = checkpoints(config)

    def chunk(runner_state, index):
        runner_state, metrics = jax.lax.scan(update, runner_state, None, interval)
        evaluation = evaluate(params_of(runner_state), jax.random.fold_in(eval_key, index))
        return runner_state, (metrics, evaluation)

    first = evaluate(params_of(runner_state), jax.random.fold_in(eval_key, 0))
    runner_state, (metrics, evaluations) = jax.lax.scan(
        chunk, runner_state, jnp.arange(1, n_checkpoints + 1))
    metrics = jax.tree.map(lambda v: v.reshape((-1,) + v.shape[2:]), metrics)
    metrics["evaluation"] = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]),
                                         first, evaluations)
    metrics["eval_timesteps"] = jnp.arange(n_checkpoints + 1) * interval * steps_per_update
    return runner_state, metrics


def episode_returns(info) -> jnp.ndarray:
    """The mean return (over agents) of the episodes that ended in a rollout, from
    JaxMARL's ``LogWrapper`` info ([steps, envs, agents] leaves); 0 where none ended."""
    ended = info["returned_episode"][..., 0]
    returns = info["returned_episode_returns"].mean(-1)
    return jnp.sum(returns * ended) / jnp.maximum(ended.sum(), 1)
