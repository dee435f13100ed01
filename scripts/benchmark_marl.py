"""The ``marl`` part of scripts/benchmark.py: the JaxMARL environment's throughput and IPPO's.

- environment: random actions, 4,096 environments vmapped, a jitted ``lax.scan`` of 1,000
  steps (auto-reset included), the best of 3 after one untimed call; environment steps (one
  joint step of one environment) per second, per observation on tunnel_to_goal and per map
  with ``own``;
- IPPO: ``make_train`` at its defaults (16 environments x 128 steps a rollout), 2 seeds vmapped,
  500,000 environment steps each on tunnel_to_goal, timed on its second call (the first
  compiles): environment steps per second, the updates included.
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


def measure_ippo() -> dict:
    import jax

    from twoobserve_jax.marl.ippo import configure, make_train

    config = configure({"MAP": "tunnel_to_goal", "TOTAL_TIMESTEPS": 500_000})
    train = jax.jit(jax.vmap(make_train(config)))
    begin = time.perf_counter()
    jax.block_until_ready(train(jax.random.split(jax.random.PRNGKey(0), 2)))
    first = time.perf_counter() - begin
    begin = time.perf_counter()
    jax.block_until_ready(train(jax.random.split(jax.random.PRNGKey(1), 2)))
    wall = time.perf_counter() - begin
    steps = 2 * config["NUM_UPDATES"] * config["NUM_STEPS"] * config["NUM_ENVS"]
    return {"seeds": 2, "env_steps": steps, "first_call_seconds": first, "wall_seconds": wall,
            "env_steps_per_second": steps / wall}


def measure() -> dict:
    envs = [measure_env("tunnel_to_goal", o) for o in ("own", "sight", "joint")]
    envs += [measure_env(name, "own") for name in ("isr", "cmu", "tunnel_to_goal_4")]
    return {"env": envs, "ippo": measure_ippo()}


def print_marl(report: dict) -> None:
    if "marl" not in report:
        return
    print(f"\nJaxMARL environment, {ENVS:,} environments vmapped, random actions:")
    for row in report["marl"]["env"]:
        print(f"  {row['map']:16} {row['observation']:6} {row['agents']} agents "
              f"{row['env_steps_per_second'] / 1e6:6.2f}M environment steps/s")
    ippo = report["marl"]["ippo"]
    print(f"IPPO (tunnel_to_goal, own, {ippo['seeds']} seeds vmapped): "
          f"{ippo['env_steps_per_second'] / 1e3:.0f}k environment steps/s "
          f"({ippo['env_steps']:,} steps in {ippo['wall_seconds']:.1f}s; first call, with the "
          f"compile, {ippo['first_call_seconds']:.1f}s)")
