"""The benchmark's gpu part (scripts/benchmark.py --parts gpu; scripts/gpu_check.sh runs it
on a machine with a GPU): il and 2observe on TunnelToGoal at 1e3 to 1e6 lanes, each a run of
short capped episodes in a process of its own: useful steps a second, the compile, and the
device's peak memory; then the paper grid's wall time (benchmark.py's grid part).
"""

from __future__ import annotations

import resource

LANE_COUNTS = (1_000, 10_000, 100_000, 1_000_000)
LEARNERS = ("il", "2observe")
EPISODES, MAX_STEPS = 20, 1_000


def measure_lanes(learner: str, lanes: int, episodes: int = EPISODES,
                  max_steps: int = MAX_STEPS) -> dict:
    """``lanes`` lanes (seeds) of ``learner`` on TunnelToGoal, ``episodes`` episodes of at
    most ``max_steps`` steps each, in this process on the default device."""
    import jax

    from twoobserve_jax.api import run_experiment

    result = run_experiment("tunnel_to_goal", learner, seeds=lanes, episodes=episodes,
                            max_steps=max_steps, evaluation_episodes=0, workers=1)
    run_seconds = result.wall_seconds - result.compile_seconds
    device = jax.devices()[0]
    stats = device.memory_stats() or {}
    return {"learner": learner, "lanes": lanes, "episodes": episodes, "max_steps": max_steps,
            "device": str(device), "wall_seconds": result.wall_seconds,
            "compile_seconds": result.compile_seconds, "useful_steps": result.useful_steps,
            "utilisation": result.utilisation,
            "useful_steps_per_second": result.useful_steps / max(run_seconds, 1e-9),
            "device_peak_bytes": stats.get("peak_bytes_in_use"),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
