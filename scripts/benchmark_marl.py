"""The ``marl`` part of scripts/benchmark.py: the JaxMARL environment's throughput and the deep
learners'.

- environment: random actions, 4,096 environments vmapped, a jitted ``lax.scan`` of 1,000
  steps (auto-reset included), the best of 3 after one untimed call; environment steps (one
  joint step of one environment) per second, per observation on tunnel_to_goal and per map
  with ``own``;
- each deep learner (IPPO, MAPPO, IQL, VDN, QMIX): ``make_train`` at its defaults, 2 seeds
  vmapped, 500,000 environment steps each on tunnel_to_goal with ``own``, one greedy
  evaluation at the end, timed on its second call: environment steps per second, the updates
  and the evaluation included; the first call's extra time is its compile.
"""

from __future__ import annotations

import time

ENVS, STEPS = 4096, 1000


def measure_env(name: str, observation: str) -> dict:
    import jax

    from twoobserve_jax.marl.jaxmarl_env import GridworldEnv

    env = GridworldEnv(name, observation, max_steps=200)

    def run(key):
        obs, state = jax.vmap(env.reset)(jax.random.split(key, ENVS))

        def one(carry, t):
            state, key = carry
            key, act_key, step_key = jax.random.split(key, 3)
            actions = {a: jax.random.randint(jax.random.fold_in(act_key, k), (ENVS,), 0, 4)
                       for k, a in enumerate(env.agents)}
            _, state, rewards, _, _ = jax.vmap(env.step)(jax.random.split(step_key, ENVS),
                                                         state, actions)
            return (state, key), rewards[env.agents[0]].sum()
        return jax.lax.scan(one, (state, key), None, STEPS)[1].sum()

    compiled = jax.jit(run)
    compiled(jax.random.PRNGKey(0)).block_until_ready()
    best = float("inf")
    for k in range(3):
        begin = time.perf_counter()
        compiled(jax.random.PRNGKey(k + 1)).block_until_ready()
        best = min(best, time.perf_counter() - begin)
    return {"map": name, "observation": observation, "agents": env.num_agents,
            "env_steps_per_second": ENVS * STEPS / best}


def measure_learner(name: str) -> dict:
    import jax

    from twoobserve_jax.marl.learners import learner

    config = learner(name).configure({"ENV_NAME": "tunnel_to_goal", "TOTAL_TIMESTEPS": 500_000,
                                      "TEST_INTERVAL": 0})
    train = jax.jit(jax.vmap(learner(name).make_train(config)))
    begin = time.perf_counter()
    jax.block_until_ready(train(jax.random.split(jax.random.PRNGKey(0), 2)))
    first = time.perf_counter() - begin
    begin = time.perf_counter()
    jax.block_until_ready(train(jax.random.split(jax.random.PRNGKey(1), 2)))
    wall = time.perf_counter() - begin
    steps = 2 * config["NUM_UPDATES"] * config["NUM_STEPS"] * config["NUM_ENVS"]
    return {"learner": name, "seeds": 2, "env_steps": steps, "first_call_seconds": first,
            "wall_seconds": wall, "compile_seconds": first - wall,
            "env_steps_per_second": steps / wall}


def measure() -> dict:
    envs = [measure_env("tunnel_to_goal", o) for o in ("own", "sight", "joint")]
    envs += [measure_env(name, "own") for name in ("isr", "cmu", "tunnel_to_goal_4")]
    from twoobserve_jax.marl.learners import LEARNERS

    return {"env": envs, "learners": [measure_learner(name) for name in LEARNERS]}


def print_marl(report: dict) -> None:
    if "marl" not in report:
        return
    print(f"\nJaxMARL environment, {ENVS:,} environments vmapped, random actions:")
    for row in report["marl"]["env"]:
        print(f"  {row['map']:16} {row['observation']:6} {row['agents']} agents "
              f"{row['env_steps_per_second'] / 1e6:6.2f}M environment steps/s")
    print("Deep learners (tunnel_to_goal, own, 2 seeds vmapped, 500,000 steps each):")
    for row in report["marl"]["learners"]:
        print(f"  {row['learner']:6} {row['env_steps_per_second'] / 1e3:6.0f}k environment "
              f"steps/s, compile {row['compile_seconds']:.1f}s")
