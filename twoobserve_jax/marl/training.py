"""What every deep learner's training shares: its updates run in chunks, with a greedy
evaluation (the tabular protocol, ``marl.evaluation``) before the first and after each.

A learner gives its :class:`Parts`; ``make_train(parts, config)`` is then its pure
``train(key) -> {"runner_state", "metrics"}``, one program, and ``make_chunk`` the piece a
host loop calls once per checkpoint (``twoobserve deep``: progress, and Ctrl-C between
chunks). ``metrics`` holds the updates' own metrics, one row per update, and:
- ``eval_timesteps`` [C + 1]: a seed's environment steps before each evaluation, 0 first;
- ``evaluation``: ``{"greedy": ..., "sampled": ...}``, each leaf with a leading [C + 1].
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from twoobserve_jax.marl.config import checkpoints


class Parts(NamedTuple):
    """start: ``key -> (runner_state, eval_key)``; update: ``(runner_state, None) ->
    (runner_state, metrics)``, one rollout and its learning (a ``lax.scan`` body);
    evaluate: ``(params, key) -> evaluation``; params_of: ``runner_state -> params``;
    steps_per_update: a rollout's environment steps (``NUM_ENVS x NUM_STEPS``)."""
    start: Callable
    update: Callable
    evaluate: Callable
    params_of: Callable
    steps_per_update: int


def make_chunk(parts: Parts, config: dict):
    """``chunk(runner_state, eval_key, index) -> (runner_state, metrics, evaluation)``: the
    updates between two checkpoints (``config.checkpoints``), then checkpoint ``index``'s
    evaluation (its sampled episodes fold ``index`` into ``eval_key``)."""
    _, interval = checkpoints(config)

    def chunk(runner_state, eval_key, index):
        runner_state, metrics = jax.lax.scan(parts.update, runner_state, None, interval)
        evaluation = parts.evaluate(parts.params_of(runner_state),
                                    jax.random.fold_in(eval_key, index))
        return runner_state, metrics, evaluation
    return chunk


def first_evaluation(parts: Parts, runner_state, eval_key):
    """Checkpoint 0: the untrained policy's evaluation."""
    return parts.evaluate(parts.params_of(runner_state), jax.random.fold_in(eval_key, 0))


def curve_metrics(first, metrics, evaluations, config: dict, steps_per_update: int) -> dict:
    """The metrics dict from checkpoint 0's evaluation, the chunks' update metrics
    [C, interval, ...] and their evaluations [C, ...] (one seed's; jnp or NumPy)."""
    n_checkpoints, interval = checkpoints(config)
    out = jax.tree.map(lambda v: v.reshape((-1,) + v.shape[2:]), metrics)
    out["evaluation"] = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first,
                                     evaluations)
    out["eval_timesteps"] = jnp.arange(n_checkpoints + 1) * interval * steps_per_update
    return out


def make_train(parts: Parts, config: dict):
    """The pure ``train(key) -> {"runner_state", "metrics"}`` of a learner's parts, all its
    checkpoints in one program (jit it, vmap it over seeds)."""
    n_checkpoints, _ = checkpoints(config)
    chunk = make_chunk(parts, config)

    def train(key):
        runner_state, eval_key = parts.start(key)
        first = first_evaluation(parts, runner_state, eval_key)

        def body(runner_state, index):
            runner_state, metrics, evaluation = chunk(runner_state, eval_key, index)
            return runner_state, (metrics, evaluation)
        runner_state, (metrics, evaluations) = jax.lax.scan(
            body, runner_state, jnp.arange(1, n_checkpoints + 1))
        return {"runner_state": runner_state,
                "metrics": curve_metrics(first, metrics, evaluations, config,
                                         parts.steps_per_update)}
    return train


def learner_functions(configure, parts, policy):
    """A learner module's ``(configure, make_parts, make_train, policy)``, each taking a raw
    config (or None: the defaults) and configuring it first, from the learner's own
    ``configure(config)``, ``parts(configured)`` and ``policy(configured)``."""
    def configure_config(config: dict | None = None) -> dict:
        return configure(config)

    def make_parts(config: dict | None = None) -> Parts:
        return parts(configure(config))

    def make_learner_train(config: dict | None = None):
        config = configure(config)
        return make_train(parts(config), config)

    def make_policy(config: dict | None = None):
        return policy(configure(config))
    return configure_config, make_parts, make_learner_train, make_policy


def episode_returns(info) -> jnp.ndarray:
    """The mean return (over agents) of the episodes that ended in a rollout, from
    JaxMARL's ``LogWrapper`` info ([steps, envs, agents] leaves); 0 where none ended."""
    ended = info["returned_episode"][..., 0]
    returns = info["returned_episode_returns"].mean(-1)
    return jnp.sum(returns * ended) / jnp.maximum(ended.sum(), 1)
