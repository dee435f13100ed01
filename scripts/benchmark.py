#!/usr/bin/env python
"""Speed figures for twoobserve-jax: prints a table, optionally writes JSON.

    python scripts/benchmark.py [--json OUT] [--parts grid,sweep] [--episodes N] ...

1. kernels: per learner (TunnelToGoal), the kernels one step of a 16-lane chunk launches on the
   thunk runtime (its scatters kept), and whether the 16- and 1-lane chunks' blocks and the
   CPU's default serial chunk of 32 compiled into one kernel (as they run), read from the
   compiled program: deterministic, and at small batches the step's cost.
2. latency: one lane's step per learner, dtype float32 and float64: 1 seed x 3,000 episodes on
   TunnelToGoal, cap 10,000, (wall - compile) / useful steps, in a process pinned to one core,
   after an untimed one-episode run of the same learner (a process's first run imports).
3. grid: the paper grid (3 maps x 4 learners x S seeds x E episodes, unbounded episodes by
   default), run twice in fresh processes sharing a new persistent compilation cache: cold
   (compiles) and warm (cache hits). Per program: compile seconds, useful steps, the longest
   lane's steps, utilisation.
4. sweep: a 1000-lane sweep on tunnel_to_goal (10 alphas x 10 epsilons x 10 seeds) for il and
   2observe: useful steps per second, utilisation, peak memory.
5. listing: `twoobserve maps` in a fresh process (it must stay under 2 s: no JAX, no compile).
6. maps: per bundled map and learner, the lane state's bytes, the kernels of a 16-lane step on
   the thunk runtime, whether a 16-lane block is one kernel, and the steady-state step time at
   1, 16 and 256 lanes (a chunk of each size) and per lane in a serial chunk of 32.
7. sparse: per bundled map, il against the sparse-interaction learners cq and loc: the lane
   state's bytes per lane and one lane's steady-state step (a one-lane chunk after 40 calls of
   warm-up, the best of 8 further calls, unbounded episodes, pinned, float64); and a 1000-lane
   cq sweep on CMU (10 alphas x 10 epsilons x 10 seeds, 20 episodes, every core): its memory
   estimate, peak memory and step rate.
8. agents (not in the default parts): il and 2observe with two, three and four agents on the
   tunnel family, one lane and a 1000-lane sweep (scripts/benchmark_agents.py).
9. marl (not in the default parts): the JaxMARL environment's throughput and IPPO's
   (scripts/benchmark_marl.py).
10. profile (not in the default parts): per learner, the kernels that take a 256-lane step's
   time, from the JAX profiler's trace of one block.
12. gpu (not in the default parts; scripts/gpu_check.sh): il and 2observe at 1e3 to 1e6
   lanes (short capped episodes on TunnelToGoal): useful steps a second, compile, the device's
   peak memory; then the paper grid cold (scripts/benchmark_gpu.py).
11. loops: il and 2observe as the plain numba loops a user would write, validated against the
   engine over many seeds, and the engine's one-lane step against theirs, alternating rounds
   (scripts/benchmark_loops.py; numba is in the `benchmark` extra); then the 1000-lane sweep
   of part 4, so that one file holds every ratio to a loop.

Each measurement runs in its own process so that peak memory (ru_maxrss) is its own.
Speed belongs here, never in a timed test: these machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import benchmark_agents
import benchmark_gpu
import benchmark_loops
import benchmark_marl

MAPS = ("tunnel_to_goal", "two_robot", "isr")
LEARNERS = ("il", "js", "mmdp", "2observe")


def default_program(learner: str, tables, lanes: int, episodes: int, chunk: int | None = None):
    """``engine.default_program`` with one chunk size besides the serial one (default: the
    runner's). Call inside ``jax.enable_x64(True)``."""
    from twoobserve_jax.engine import default_program as program

    chunks = None if chunk is None else tuple(sorted({chunk, 1}, reverse=True))
    return program(learner, tables, lanes, episodes, chunks=chunks)


def thunk_step_kernels(learner: str, tables, lanes: int = 16) -> dict:
    """The kernels a step of a ``lanes``-lane chunk launches with its scatters kept (the thunk
    runtime; a chunk of at most 16 lanes otherwise runs as one kernel)."""
    from kernels import step_kernels
    from twoobserve_jax.primitives import writes

    kept, writes.SEQUENTIAL_MAX_LANES = writes.SEQUENTIAL_MAX_LANES, 0
    try:
        return step_kernels(default_program(learner, tables, lanes, 10, chunk=lanes), lanes)
    finally:
        writes.SEQUENTIAL_MAX_LANES = kept


def chunk_of(state, lanes: int):
    """The first ``lanes`` lanes of a lane state: the chunk a block of that size takes."""
    import jax
    return jax.tree.map(lambda leaf: leaf[:lanes], state)


def measure_kernels() -> dict:
    import jax

    from kernels import block_in_one_kernel
    from twoobserve_jax.world import tables as world_tables
    from twoobserve_jax.world.mapfile import load_map

    out = {}
    with jax.enable_x64(True):
        tables = world_tables.build_tables(load_map("tunnel_to_goal"))
        for learner in LEARNERS:
            out[learner] = {"step_kernels_16": thunk_step_kernels(learner, tables),
                            **{f"one_kernel_{lanes}": block_in_one_kernel(
                                default_program(learner, tables, lanes, 10, chunk=lanes), lanes)
                                for lanes in (16, 1)},
                            # the CPU's default chunk: 32 lanes one after another
                            "one_kernel_serial_32": block_in_one_kernel(
                                default_program(learner, tables, 32, 10), 32)}
    return out


def measure_latency() -> dict:
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.run.compile_cache import enable_compilation_cache
    from twoobserve_jax.processes import cores

    enable_compilation_cache()
    cores.pin()
    out = {}
    for learner in LEARNERS:
        for dtype in ("float32", "float64"):
            # Untimed first: a process's first run of a learner also imports what it needs
            # (optax for 2observe, about 0.3 s), which is not the step.
            run_experiment("tunnel_to_goal", learner, seeds=1, episodes=1, max_steps=10_000,
                           dtype=dtype)
            result = run_experiment("tunnel_to_goal", learner, seeds=1, episodes=3_000,
                                    max_steps=10_000, dtype=dtype)
            run = result.wall_seconds - result.compile_seconds
            out[f"{learner} {dtype}"] = {"us_per_step": 1e6 * run / result.useful_steps,
                                         "useful_steps": result.useful_steps,
                                         "compile_seconds": result.compile_seconds}
    return out


def measure_grid(seeds: int, episodes: int, max_steps: int | None) -> dict:
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.run.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    start = time.perf_counter()
    programs = []
    for map_name in MAPS:
        for learner in LEARNERS:
            result = run_experiment(map_name, learner, seeds=seeds, episodes=episodes,
                                    max_steps=max_steps)
            programs.append({"map": map_name, "learner": learner,
                             "wall_seconds": result.wall_seconds,
                             "compile_seconds": result.compile_seconds,
                             "useful_steps": result.useful_steps,
                             "executed_lane_steps": result.executed_lane_steps,
                             "utilisation": result.utilisation,
                             "longest_lane_steps": int(result.metrics["steps"][0].sum(1).max())})
    return {"wall_seconds": time.perf_counter() - start, "programs": programs,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def measure_sweep(learner: str, episodes: int, max_steps: int) -> dict:
    """The 1000-lane sweep as a user runs it the first time: every core (``workers="auto"``: one
    pinned worker process per core, one shard each; they share their compiled executables), a
    new (cold) persistent compilation cache."""
    import numpy as np

    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.run.compile_cache import enable_compilation_cache

    alphas = [round(float(a), 4) for a in np.linspace(0.02, 0.5, 10)]
    epsilons = [round(float(e), 4) for e in np.linspace(0.02, 0.2, 10)]
    with tempfile.TemporaryDirectory(prefix="twoobserve-benchmark-cache-") as cache:
        enable_compilation_cache(cache)
        result = run_experiment("tunnel_to_goal", learner, seeds=10, episodes=episodes,
                                grid={"alpha": alphas, "epsilon": epsilons},
                                max_steps=max_steps, workers="auto")
    # Workers compile side by side: the wait is the slowest worker's, not their sum.
    compile_wait = max(p.compile_seconds for p in result.programs)
    run_seconds = result.wall_seconds - compile_wait
    return {"learner": learner, "lanes": 1000, "episodes": episodes,
            "workers": len(result.programs), "wall_seconds": result.wall_seconds,
            "compile_seconds": compile_wait,
            "compile_seconds_per_worker": [p.compile_seconds for p in result.programs],
            "first_compile_seconds": max(p.first_compile_seconds for p in result.programs),
            "useful_steps": result.useful_steps, "utilisation": result.utilisation,
            "useful_steps_per_second": result.useful_steps / max(run_seconds, 1e-9),
            "useful_steps_per_second_with_compile": result.useful_steps / result.wall_seconds,
            "peak_rss_mb": max(resource.getrusage(who).ru_maxrss for who in
                               (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024}


def measure_listing(repeats: int = 3) -> dict:
    """`twoobserve maps` as a new user runs it: a fresh process each time, the best of
    ``repeats`` wall times (it imports no JAX and compiles nothing)."""
    times = []
    for _ in range(repeats):
        begin = time.perf_counter()
        subprocess.run([sys.executable, "-m", "twoobserve_jax", "maps"], check=True,
                       capture_output=True)
        times.append(time.perf_counter() - begin)
    return {"maps_seconds": min(times), "all_seconds": times}


def block_us_per_step(program, warmup: int, blocks: int) -> float:
    """One step's time in microseconds in the program's first chunk, called as a run calls
    it: the best of ``blocks`` calls after ``warmup`` calls."""
    import jax
    import jax.numpy as jnp

    from twoobserve_jax.engine import BLOCK_STEPS

    block = program.executable(program.sizes[0])
    state = chunk_of(program.init(), program.sizes[0])
    per_call = program.blocks_per_call(program.sizes[0])
    timings = []
    for b in range(warmup + blocks):
        begin = time.perf_counter()
        state, result = block(state, jnp.int32(b * per_call), program.limits,
                              jnp.int32(per_call))
        jax.block_until_ready(result.live)
        timings.append(time.perf_counter() - begin)
    return 1e6 * min(timings[warmup:]) / BLOCK_STEPS / per_call


def measure_maps(blocks: int = 8) -> dict:
    """Per bundled map and learner: the lane state's bytes per lane, the kernels of a 16-lane
    step (thunk runtime), whether a 16-lane block is one kernel, and the steady-state time of
    one step at 1, 16 and 256 lanes and of one lane's step in a serial chunk of 32 (the CPU's
    default; ``blocks`` calls after two of warm-up, unbounded episodes, pinned), float64."""
    import jax

    from kernels import block_in_one_kernel
    from twoobserve_jax.processes import cores
    from twoobserve_jax.run import memory
    from twoobserve_jax.world import tables as world_tables
    from twoobserve_jax.world.gridmap import TWO_AGENT_MAPS
    from twoobserve_jax.world.mapfile import load_map

    cores.pin()
    out = {}
    with jax.enable_x64(True):
        for name in TWO_AGENT_MAPS:
            tables = world_tables.build_tables(load_map(name))
            for learner in LEARNERS:
                row = {}
                for lanes in (1, 16, 256, "serial_32"):
                    # "serial_32": the CPU's default chunk, 32 lanes one after another
                    program = (default_program(learner, tables, 32, 10**6)
                               if lanes == "serial_32" else
                               default_program(learner, tables, lanes, 10**6, chunk=lanes))
                    state_bytes = memory.program_device_bytes(program) // memory.STATE_COPIES
                    row[f"us_per_step_{lanes}"] = block_us_per_step(program, 2, blocks)
                    if lanes == "serial_32":  # per lane: the chunk's lanes run in turn
                        row["us_per_step_serial_32"] /= 32
                    if lanes == 16:
                        row["one_kernel_16"] = block_in_one_kernel(program, 16)
                        row["state_bytes_per_lane"] = state_bytes // lanes
                    if lanes == 16:
                        row["kernels_16_thunk"] = sum(thunk_step_kernels(learner, tables).values())
                out[f"{name} {learner}"] = row
    return out


SPARSE_LEARNERS = ("il", "cq", "loc")


def measure_sparse(warmup: int = 40, blocks: int = 8) -> dict:
    """Per bundled map and learner of SPARSE_LEARNERS: the lane state's bytes and one lane's
    steady-state step in microseconds (see the module docstring, part 7)."""
    import jax

    from twoobserve_jax.processes import cores
    from twoobserve_jax.world import tables as world_tables
    from twoobserve_jax.world.gridmap import TWO_AGENT_MAPS
    from twoobserve_jax.world.mapfile import load_map

    cores.pin()
    out = {}
    with jax.enable_x64(True):
        for name in TWO_AGENT_MAPS:
            tables = world_tables.build_tables(load_map(name))
            for learner in SPARSE_LEARNERS:
                program = default_program(learner, tables, 1, 10**6)
                out[f"{name} {learner}"] = {
                    "state_bytes_per_lane": int(sum(
                        leaf.size * leaf.dtype.itemsize
                        for leaf in jax.tree.leaves(program.state_shape()))),
                    "us_per_step": block_us_per_step(program, warmup, blocks)}
    return out


def measure_cq_sweep(episodes: int = 20) -> dict:
    """A 1000-lane cq sweep on CMU on every core: memory estimate, peak memory, step rate."""
    import numpy as np

    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.run.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    alphas = [round(float(a), 4) for a in np.linspace(0.02, 0.5, 10)]
    epsilons = [round(float(e), 4) for e in np.linspace(0.02, 0.2, 10)]
    result = run_experiment("cmu", "cq", seeds=10, episodes=episodes,
                            grid={"alpha": alphas, "epsilon": epsilons}, workers="auto")
    compile_wait = max(p.compile_seconds for p in result.programs)
    return {"lanes": 1000, "episodes": episodes, "workers": len(result.programs),
            "wall_seconds": result.wall_seconds, "compile_seconds": compile_wait,
            "useful_steps": result.useful_steps,
            "useful_steps_per_second":
                result.useful_steps / max(result.wall_seconds - compile_wait, 1e-9),
            "estimated_device_bytes": result.memory.device_bytes,
            "estimated_host_bytes": result.memory.host_bytes,
            "peak_rss_mb": max(resource.getrusage(who).ru_maxrss for who in
                               (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024}


def measure_profile(lanes: int = 256, top: int = 8) -> dict:
    """Where a step's time goes: one steady-state block per learner at ``lanes`` lanes on
    TunnelToGoal under the JAX profiler (XLA:CPU's per-kernel trace events, enabled by
    ``--xla_cpu_enable_xprof_traceme``), the ``top`` kernels by time per step, each with the
    source operation XLA names it after. The kernel that recomputes a value its neighbours
    also compute shows up here, not in the kernel count."""
    import collections
    import glob
    import re

    import jax
    import jax.numpy as jnp

    from twoobserve_jax.engine import BLOCK_STEPS
    from twoobserve_jax.processes import cores
    from twoobserve_jax.world import tables as world_tables
    from twoobserve_jax.world.mapfile import load_map

    cores.pin()
    out = {}
    with jax.enable_x64(True), tempfile.TemporaryDirectory() as trace_dir:
        tables = world_tables.build_tables(load_map("tunnel_to_goal"))
        for learner in LEARNERS:
            program = default_program(learner, tables, lanes, 10**6, chunk=lanes)
            block = program.executable(program.sizes[0])
            state = chunk_of(program.init(), program.sizes[0])
            text = block.as_text()
            origin = dict(re.findall(r"%([\w.\-]+) = \S+ fusion\(.*?op_name=\"([^\"]+)\"", text))
            for b in range(3):
                state, result = block(state, jnp.int32(b), program.limits, jnp.int32(1))
            jax.block_until_ready(result.live)
            where = os.path.join(trace_dir, learner)
            jax.profiler.start_trace(where)
            begin = time.perf_counter()
            state, result = block(state, jnp.int32(3), program.limits, jnp.int32(1))
            jax.block_until_ready(result.live)
            wall = time.perf_counter() - begin
            jax.profiler.stop_trace()
            path = glob.glob(os.path.join(where, "**", "*.xplane.pb"), recursive=True)[0]
            per_kernel = collections.Counter()
            for plane in jax.profiler.ProfileData.from_file(path).planes:
                for line in plane.lines:
                    for event in line.events:
                        if event.name in origin or event.name.startswith(("copy", "wrapped")):
                            per_kernel[event.name] += event.duration_ns
            out[learner] = {
                "us_per_step_traced": 1e6 * wall / BLOCK_STEPS,
                "kernels": [{"kernel": name, "us_per_step": ns / 1e3 / BLOCK_STEPS,
                             "op": origin.get(name, "").split("/")[-1]}
                            for name, ns in per_kernel.most_common(top)]}
    return out


def in_subprocess(args: list[str], env: dict) -> dict:
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                          env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark part {args} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# What a part measures in a process of its own: --_part NAME runs PARTS_HERE[NAME](args).
PARTS_HERE = {
    "kernels": lambda args: measure_kernels(),
    "latency": lambda args: measure_latency(),
    "grid": lambda args: measure_grid(args.seeds, args.episodes, args.max_steps),
    "maps": lambda args: measure_maps(),
    "sparse": lambda args: measure_sparse(),
    "cq_sweep": lambda args: measure_cq_sweep(),
    "profile": lambda args: measure_profile(),
    "sweep": lambda args: measure_sweep(args._learner, args.sweep_episodes,
                                        args.sweep_max_steps),
    "marl": lambda args: benchmark_marl.measure(),
    "lanes": lambda args: benchmark_gpu.measure_lanes(args._learner.split(":")[0],
                                                      int(args._learner.split(":")[1])),
    "agents_one_lane": lambda args: benchmark_agents.measure_one_lane(),
    "agents_sweep": lambda args: benchmark_agents.measure_sweep(
        args._learner.split(":")[0], int(args._learner.split(":")[1])),
}
# What each --parts name adds to the report: {key: its figures}, from ``run(part, learner,
# env=None)``, which runs PARTS_HERE[part] in a fresh process.
PARTS = {
    "kernels": lambda run, args: {"kernels": run("kernels")},
    "latency": lambda run, args: {"latency": run("latency")},
    "grid": lambda run, args: {"grid_cold": run("grid"), "grid_warm": run("grid")},
    "sweep": lambda run, args: {"sweep": [run("sweep", learner)
                                          for learner in ("il", "2observe")]},
    "listing": lambda run, args: {"listing": measure_listing()},
    "maps": lambda run, args: {"maps": run("maps")},
    "sparse": lambda run, args: {"sparse": run("sparse"), "cq_sweep": run("cq_sweep")},
    # the loops, and the 1000-lane sweep beside them: one file holds every ratio to a loop
    "loops": lambda run, args: {"loops": benchmark_loops.measure(
        args.loop_rounds, args.loop_seeds, args.loop_episodes,
        tail=min(100, args.loop_episodes), speed_episodes=args.loop_speed_episodes),
        "loops_sweep": [run("sweep", learner) for learner in ("il", "2observe")]},
    "agents": lambda run, args: {
        "agents_one_lane": run("agents_one_lane"),
        "agents_sweep": [run("agents_sweep", f"{learner}:{n}")
                         for learner in benchmark_agents.AGENT_LEARNERS
                         for n in benchmark_agents.AGENT_MAPS]},
    "marl": lambda run, args: {"marl": run("marl")},
    "gpu": lambda run, args: {
        "gpu_lanes": [run("lanes", f"{learner}:{lanes}") for learner in benchmark_gpu.LEARNERS
                      for lanes in args.gpu_lanes],
        "grid_cold": run("grid")},
    "profile": lambda run, args: {"profile": run("profile", env={
        "XLA_FLAGS": "--xla_cpu_enable_xprof_traceme=true"})},
}
DEFAULT_PARTS = "kernels,latency,grid,sweep,maps,listing,sparse,loops"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument("--parts", default=DEFAULT_PARTS,
                        help=f"comma-separated, of {', '.join(PARTS)}")
    parser.add_argument("--seeds", type=int, default=10, help="paper grid seeds")
    parser.add_argument("--episodes", type=int, default=10_000, help="paper grid episodes")
    parser.add_argument("--sweep-episodes", type=int, default=300)
    parser.add_argument("--max-steps", type=int, default=None,
                        help="paper grid step cap (default: none, the paper's protocol)")
    parser.add_argument("--sweep-max-steps", type=int, default=10_000)
    parser.add_argument("--loop-rounds", type=int, default=3,
                        help="loops: alternating rounds of engine and loop")
    parser.add_argument("--loop-seeds", type=int, default=200, help="loops: validation seeds")
    parser.add_argument("--loop-episodes", type=int, default=500,
                        help="loops: validation episodes a seed")
    parser.add_argument("--loop-speed-episodes", type=int, default=benchmark_loops.EPISODES,
                        help="loops: one lane's episodes a timed round")
    parser.add_argument("--gpu-lanes", type=lambda text: [int(n) for n in text.split(",")],
                        default=list(benchmark_gpu.LANE_COUNTS),
                        help="gpu: the lane counts, comma-separated")
    parser.add_argument("--_part", help=argparse.SUPPRESS)
    parser.add_argument("--_learner", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._part is not None:
        print(json.dumps(PARTS_HERE[args._part](args)))
        return 0
    parts = args.parts.split(",")
    unknown = [part for part in parts if part not in PARTS]
    if unknown:
        parser.error(f"--parts: unknown {', '.join(unknown)}; use some of {', '.join(PARTS)}")

    import jax
    report = {"machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "cpus": os.cpu_count(), "backend": jax.default_backend(),
                          "devices": [str(d) for d in jax.devices()], "jax": jax.__version__},
              "settings": vars(args)}
    common = ["--seeds", str(args.seeds), "--episodes", str(args.episodes),
              "--sweep-episodes", str(args.sweep_episodes), "--sweep-max-steps",
              str(args.sweep_max_steps)]
    if args.max_steps is not None:
        common += ["--max-steps", str(args.max_steps)]
    with tempfile.TemporaryDirectory() as cache:
        base = {**os.environ, "TWOOBSERVE_CACHE": cache}

        def run(part, learner=None, env=None):
            return in_subprocess(["--_part", part, *common,
                                  *(["--_learner", learner] if learner else [])],
                                 {**base, **(env or {})})

        for part in parts:
            report.update(PARTS[part](run, args))
    print_report(report)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=2)
    return 0


def print_report(report: dict) -> None:
    if "listing" in report:
        print(f"twoobserve maps: {report['listing']['maps_seconds']:.2f} s (best of "
              f"{len(report['listing']['all_seconds'])} fresh processes)")
    m = report["machine"]
    print(f"machine: {m['platform']}, {m['cpus']} CPUs, backend {m['backend']}, jax {m['jax']}")
    if "loops" in report:
        print("\nagainst numba loops of the same rules (one lane, tunnel_to_goal, cap 10,000):")
        benchmark_loops.print_loops(report["loops"])
    for learner, row in report.get("profile", {}).items():
        print(f"\nprofile {learner}, 256 lanes ({row['us_per_step_traced']:.0f} us a step "
              f"traced): " + ", ".join(f"{k['kernel']} ({k['op']}) {k['us_per_step']:.1f} us"
                                        for k in row["kernels"]))
    if "kernels" in report:
        print("\nkernels per step (16 lanes, thunk runtime, tunnel_to_goal): " + ", ".join(
            f"{k} {sum(v['step_kernels_16'].values())} ({v['step_kernels_16'].get('fusion', 0)} "
            f"fusions, {v['step_kernels_16'].get('copy', 0)} copies)"
            for k, v in report["kernels"].items()))
        print("block in one kernel (16 lanes / 1 lane / serial 32, the CPU's default): "
              + ", ".join(f"{k} {v['one_kernel_16']} / {v['one_kernel_1']} / "
                          f"{v.get('one_kernel_serial_32')}" for k, v in report["kernels"].items()))
    if "latency" in report:
        print("\none lane's step (1 seed x 3,000 episodes, tunnel_to_goal, cap 10,000, pinned):")
        for k, v in report["latency"].items():
            print(f"  {k:18} {v['us_per_step']:6.2f} us  ({v['useful_steps']:,} steps, "
                  f"compile {v['compile_seconds']:.1f}s)")
    for row in report.get("gpu_lanes", []):
        peak = row["device_peak_bytes"]
        print(f"  {row['learner']:9} {row['lanes']:>9,} lanes on {row['device']}: "
              f"{row['useful_steps_per_second'] / 1e6:8.1f}M useful steps/s, compile "
              f"{row['compile_seconds']:.1f}s, peak "
              f"{'?' if peak is None else format(peak / 1e9, '.2f')} GB on the device")
    if "grid_cold" in report:
        cold, warm = report["grid_cold"], report.get("grid_warm", report["grid_cold"])
        s = report["settings"]
        cap = "unbounded" if s["max_steps"] is None else f"cap {s['max_steps']:,}"
        print(f"\npaper grid ({s['seeds']} seeds x {s['episodes']:,} episodes, "
              f"{cap}): cold {cold['wall_seconds']:.1f}s, warm "
              f"{warm['wall_seconds']:.1f}s, peak RSS {cold['peak_rss_mb']:.0f} MB")
        print(f"{'map':15} {'learner':9} {'compile s':>9} {'warm cmp':>8} {'run s':>7} "
              f"{'useful steps':>13} {'longest lane':>12} {'util':>5}")
        for c, w in zip(cold["programs"], warm["programs"]):
            print(f"{c['map']:15} {c['learner']:9} {c['compile_seconds']:9.2f} "
                  f"{w['compile_seconds']:8.2f} {w['wall_seconds'] - w['compile_seconds']:7.1f} "
                  f"{c['useful_steps']:13,} {c['longest_lane_steps']:12,} {c['utilisation']:5.2f}")
    if "maps" in report:
        print("\nper map and learner (float64, unbounded, pinned; state per lane, kernels of a "
              "16-lane step on the thunk runtime, 16-lane block in one kernel, steady-state us per "
              "step at 1, 16 and 256 lanes, and per lane's step in a serial chunk of 32):")
        print(f"  {'map':15} {'learner':9} {'state/lane':>11} {'kernels':>7} {'1 kernel':>8} "
              f"{'1 lane':>7} {'16 lanes':>8} {'256 lanes':>9} {'serial 32':>9}")
        for key, row in report["maps"].items():
            name, learner = key.split()
            print(f"  {name:15} {learner:9} {row['state_bytes_per_lane'] / 1e3:9.1f}KB "
                  f"{row['kernels_16_thunk']:7d} {str(row['one_kernel_16']):>8} "
                  f"{row['us_per_step_1']:7.2f} {row['us_per_step_16']:8.2f} "
                  f"{row['us_per_step_256']:9.2f} {row.get('us_per_step_serial_32', 0):9.3f}")
    if "sparse" in report:
        print("\nil, cq and loc per map (float64, one lane, steady state after 40 calls, pinned):")
        print(f"  {'map':15} " + " ".join(f"{lr + ' state':>11} {lr + ' us':>8}"
                                          for lr in SPARSE_LEARNERS) + "  cq / il")
        names = dict.fromkeys(key.split()[0] for key in report["sparse"])
        for name in names:
            rows = {lr: report["sparse"][f"{name} {lr}"] for lr in SPARSE_LEARNERS}
            print(f"  {name:15} " + " ".join(
                f"{rows[lr]['state_bytes_per_lane'] / 1e3:9.1f}KB {rows[lr]['us_per_step']:8.3f}"
                for lr in SPARSE_LEARNERS)
                + f"  {rows['cq']['us_per_step'] / rows['il']['us_per_step']:6.2f}x")
    if "cq_sweep" in report:
        c = report["cq_sweep"]
        print(f"\ncq sweep on cmu, {c['lanes']} lanes x {c['episodes']} episodes, {c['workers']} "
              f"worker(s): {c['wall_seconds']:.1f}s (compile {c['compile_seconds']:.1f}s), "
              f"{c['useful_steps_per_second'] / 1e6:.2f}M steps/s, estimated device "
              f"{c['estimated_device_bytes'] / 1e9:.2f} GB, peak RSS {c['peak_rss_mb']:.0f} MB")
    benchmark_agents.print_agents(report)
    benchmark_marl.print_marl(report)
    for row in report.get("sweep", []):
        print(f"\nsweep {row['learner']}: {row['lanes']} lanes x {row['episodes']:,} episodes, "
              f"{row.get('workers', 1)} workers: "
              f"{row['useful_steps_per_second'] / 1e6:.2f}M useful steps/s past compile "
              f"({row.get('useful_steps_per_second_with_compile', 0) / 1e6:.2f}M with it), "
              f"utilisation "
              f"{row['utilisation']:.2f}, compile {row['compile_seconds']:.1f}s (first "
              f"chunk {row.get('first_compile_seconds', 0):.1f}s), wall "
              f"{row['wall_seconds']:.1f}s, peak RSS {row['peak_rss_mb']:.0f} MB")


if __name__ == "__main__":
    sys.exit(main())
