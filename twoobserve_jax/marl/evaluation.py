"""The tabular learners' greedy evaluation, for any deep policy.

A policy is ``act(params, obs, key, greedy) -> actions``: ``obs`` [n, size] (every agent's
observation, agent order), ``actions`` [n] ints; ``greedy`` (a Python bool) takes each agent's
best move, else the trained behaviour (a PPO policy sampled, a Q-learner epsilon-greedy at
its final epsilon). Each episode starts from the map's start and runs at most ``cap`` steps
(the protocol's 1,000), nothing learning; per episode it gives the steps (the slowest
agent's: ``cap`` where some agent never arrives), each agent's own steps, the collisions and
whether every agent arrived, as ``engine.evaluation`` counts them for the tabular learners,
and the return (the agents' mean summed reward).
The map and a greedy policy hold no randomness, so a seed's greedy episodes repeat: one is
run and repeated ``episodes`` times.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from twoobserve_jax.marl.jaxmarl_env import GridworldEnv
from twoobserve_jax.options import DEFAULT_EVALUATION_EPISODES, EVAL_STEP_CAP

Act = Callable  # (params, obs [n, size], key, greedy: bool) -> actions [n]


def make_evaluate(config: dict, act: Act, episodes: int = DEFAULT_EVALUATION_EPISODES,
                  cap: int = EVAL_STEP_CAP):
    """``evaluate(params, key) -> {"greedy": ..., "sampled": ...}`` for one seed's params,
    pure (it runs inside a training program, or vmapped over seeds); each part holds
    ``steps`` [episodes], ``own_steps`` [episodes, n], ``collisions``, ``arrived`` and
    ``return`` [episodes]."""
    env = GridworldEnv(config["ENV_NAME"], config["ENV_KWARGS"]["observation"], cap)

    def episode(params, key, greedy: bool):
        obs, state = env.reset(jax.random.PRNGKey(0))

        def one(carry, t):
            obs, state, own, collisions, reward, running = carry
            x = jnp.stack([obs[a] for a in env.agents])
            action = act(params, x, jax.random.fold_in(key, t), greedy)
            obs, new, rewards, _, info = env.step_env(jax.random.PRNGKey(0), state,
                                                      dict(zip(env.agents, action)))
            own = jnp.where(running & info["reached"], t + 1, own)
            collisions = collisions + jnp.where(running, info["collisions"][0], 0)
            step_reward = jnp.stack([rewards[a] for a in env.agents]).mean()
            reward = reward + jnp.where(running, step_reward, 0.0)
            return (obs, new, own, collisions, reward, running & ~new.done), None

        start = (obs, state, jnp.full((env.num_agents,), cap), jnp.int32(0), jnp.float32(0),
                 jnp.bool_(True))
        (_, state, own, collisions, reward, _), _ = jax.lax.scan(one, start, jnp.arange(cap))
        return {"steps": own.max(), "own_steps": own, "collisions": collisions,
                "arrived": ~state.active.any(), "return": reward}

    def evaluate(params, key):
        greedy = episode(params, key, True)
        sampled = jax.lax.map(lambda k: episode(params, k, False),
                              jax.random.split(key, episodes))
        return {"greedy": jax.tree.map(lambda v: jnp.broadcast_to(v, (episodes,) + v.shape),
                                       greedy),
                "sampled": sampled}

    return evaluate


def check_seed_axis(name: str, params, one_seed) -> int:
    """The number of seeds of ``params`` when every leaf is ``one_seed``'s with a leading
    seeds axis, else a ValueError saying how to add it."""
    leaves, expected = jax.tree.leaves(params), jax.tree.leaves(one_seed)
    if len(leaves) != len(expected) or any(
            leaf.ndim != want.ndim + 1 or leaf.shape[1:] != want.shape
            for leaf, want in zip(leaves, expected)) or len({leaf.shape[0] for leaf in leaves}) > 1:
        raise ValueError(f"{name}: params need a leading seeds axis (the output of a vmapped "
                         "train; for one seed, jax.tree.map(lambda leaf: leaf[None], params)) "
                         "and this config's network; got leaves of shapes "
                         f"{[tuple(leaf.shape) for leaf in leaves][:3]}...")
    return leaves[0].shape[0]


def evaluate_seeds(config: dict, act: Act, params, one_seed,
                   episodes: int = DEFAULT_EVALUATION_EPISODES, cap: int = EVAL_STEP_CAP,
                   key=None) -> dict:
    """:func:`make_evaluate` over every seed of ``params`` (leading axis: seeds), in one
    program; ``one_seed``: one seed's params, to check the shapes against."""
    seeds = check_seed_axis("evaluate", params, one_seed)  # one_seed: arrays or their shapes
    key = jax.random.PRNGKey(0) if key is None else key
    evaluate = make_evaluate(config, act, episodes, cap)
    return jax.jit(jax.vmap(evaluate))(params, jax.random.split(key, seeds))
