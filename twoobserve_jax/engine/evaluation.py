"""Greedy evaluation of trained lanes: episodes with epsilon 0 and nothing learning.

``make_evaluation(learner, tables, episodes)`` returns a pure ``evaluate(learner_state, hp,
seeds) -> [B, episodes, K]`` for a batch of B trained lanes. Each lane runs ``episodes``
episodes from the start with epsilon = 0; no Q table, GLA or detection state changes (``act``
alone runs, never ``update``; a GLA still samples its choice). The random words come from a
stream of their own, derived from the lane's seed apart from its training stream, so an
evaluation never shifts training's draws. A greedy policy can loop, so every episode stops
after ``EVAL_STEP_CAP`` steps.

Columns (``EVALUATION_NAMES``, then each agent's own steps): the slowest agent's steps, the
agent-agent collisions, the coordinations, whether every agent arrived (0/1), and each
agent's own steps to its goal (the cap for one that never arrives).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from twoobserve_jax.engine.lanes import COUNTER_DTYPE
from twoobserve_jax.options import EVAL_STEP_CAP
from twoobserve_jax.primitives import rng
from twoobserve_jax.world import env as environment

EVALUATION_NAMES = ("steps", "collisions", "coordinations", "arrived")
# Folded into a lane's raw key to give its evaluation stream (training uses the key's split).
EVALUATION_STREAM = 0x6576616C


def evaluation_keys(seeds) -> jax.Array:
    """[S, 2] uint32: each seed's evaluation stream, apart from its training streams."""
    return rng.fold_in(rng.lane_keys(seeds), jnp.uint32(EVALUATION_STREAM))


def make_evaluation(learner, tables, episodes: int, cap: int = EVAL_STEP_CAP):
    """The pure greedy evaluation of ``learner`` on ``tables`` (see the module docstring)."""
    n_agents = tables.n_agents

    def one_episode(learner_state, hp, keys, episode):
        batch = keys.shape[0]
        words = rng.block_words(keys, episode, cap, learner.n_words)  # [cap, B, W]
        zeros = jnp.zeros((batch,), COUNTER_DTYPE)

        def running(carry):
            t, env_state = carry[0], carry[1]
            return (t < cap) & env_state.active.any()

        def step(carry):
            t, env_state, steps, own, collisions, coordinations = carry
            state = learner.sync(learner_state, tables, env_state)
            actions, decision = learner.act(state, tables, env_state, words[t], hp)
            next_state, result = environment.step(tables, env_state, actions)
            live = env_state.active.any(-1)
            return (t + 1, next_state, steps + live, own + env_state.active,
                    collisions + jnp.where(live, result.collisions, 0),
                    coordinations + (live & decision.coordinated))

        start = environment.reset(tables, (batch,))
        _, end, steps, own, collisions, coordinations = jax.lax.while_loop(
            running, step, (jnp.int32(0), start, zeros,
                            jnp.zeros((batch, n_agents), COUNTER_DTYPE), zeros, zeros))
        arrived = ~end.active.any(-1)
        return jnp.concatenate([jnp.stack([steps, collisions, coordinations,
                                           arrived.astype(COUNTER_DTYPE)], -1), own], -1)

    def evaluate(learner_state, hp, seeds):
        keys = evaluation_keys(seeds)
        greedy = hp._replace(epsilon=jnp.zeros_like(hp.epsilon))

        def body(e, out):
            row = one_episode(learner_state, greedy, keys, e.astype(jnp.uint32))
            return jax.lax.dynamic_update_slice_in_dim(out, row[:, None], e, 1)

        out = jnp.zeros((keys.shape[0], episodes, len(EVALUATION_NAMES) + n_agents),
                        COUNTER_DTYPE)
        return jax.lax.fori_loop(0, episodes, body, out)

    return evaluate
