"""The ``agents`` part of scripts/benchmark.py: il and 2observe on the tunnel family with two,
three and four agents (tunnel_to_goal, tunnel_to_goal_3, tunnel_to_goal_4), float64.

- one lane: 1 seed x 2,000 episodes, cap 10,000, (wall - compile) / useful steps, in a process
  pinned to one core, after an untimed one-episode run; per step and per agent-step;
- sweep: 1,000 lanes (seeds) x 100 episodes, cap 2,000, on both cores (two worker processes),
  a new compilation cache: useful steps per second past the compile.

The ratios to the two-agent step are the figures that matter: the aim is a three-agent il step
within 1.6x of the two-agent one, and 2observe's within 2x.
"""

from __future__ import annotations

import tempfile

AGENT_MAPS = {2: "tunnel_to_goal", 3: "tunnel_to_goal_3", 4: "tunnel_to_goal_4"}
AGENT_LEARNERS = ("il", "2observe")


def measure_one_lane() -> dict:
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.processes import cores
    from twoobserve_jax.run.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    cores.pin()
    out = {}
    for learner in AGENT_LEARNERS:
        for n, name in AGENT_MAPS.items():
            run_experiment(name, learner, seeds=1, episodes=1, max_steps=10_000)
            result = run_experiment(name, learner, seeds=1, episodes=2_000, max_steps=10_000)
            us = 1e6 * (result.wall_seconds - result.compile_seconds) / result.useful_steps
            out[f"{learner} {n}"] = {"map": name, "agents": n, "us_per_step": us,
                                     "us_per_agent_step": us / n,
                                     "useful_steps": result.useful_steps}
    return out


def measure_sweep(learner: str, n: int) -> dict:
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.run.compile_cache import enable_compilation_cache

    with tempfile.TemporaryDirectory(prefix="twoobserve-benchmark-cache-") as cache:
        enable_compilation_cache(cache)
        result = run_experiment(AGENT_MAPS[n], learner, seeds=1_000, episodes=100,
                                max_steps=2_000, workers=2)
    compile_wait = max(p.compile_seconds for p in result.programs)
    run_seconds = max(result.wall_seconds - compile_wait, 1e-9)
    return {"learner": learner, "agents": n, "map": AGENT_MAPS[n], "lanes": 1_000,
            "episodes": 100, "workers": len(result.programs),
            "wall_seconds": result.wall_seconds, "compile_seconds": compile_wait,
            "useful_steps": result.useful_steps,
            "useful_steps_per_second": result.useful_steps / run_seconds,
            "agent_steps_per_second": n * result.useful_steps / run_seconds}


def print_agents(report: dict) -> None:
    lane = report.get("agents_one_lane", {})
    if lane:
        print("\nagents: one lane's step (1 seed x 2,000 episodes, cap 10,000, pinned, float64):")
        for key, row in lane.items():
            learner = key.split()[0]
            ratio = row["us_per_step"] / lane[f"{learner} 2"]["us_per_step"]
            print(f"  {learner:9} {row['agents']} agents ({row['map']:16}) "
                  f"{row['us_per_step']:6.3f} us a step, {row['us_per_agent_step']:6.3f} us an "
                  f"agent-step, {ratio:4.2f}x two agents")
    sweeps = report.get("agents_sweep", [])
    if sweeps:
        print("\nagents: 1,000-lane sweep (100 episodes, cap 2,000, every core, cold cache):")
        two = {r["learner"]: r["useful_steps_per_second"] for r in sweeps if r["agents"] == 2}
        for row in sweeps:
            print(f"  {row['learner']:9} {row['agents']} agents "
                  f"{row['useful_steps_per_second'] / 1e6:6.2f}M steps/s "
                  f"({row['agent_steps_per_second'] / 1e6:6.2f}M agent-steps/s), "
                  f"{two[row['learner']] / row['useful_steps_per_second']:4.2f}x the two-agent "
                  f"step's time, {row['workers']} workers, compile {row['compile_seconds']:.1f}s")
