#!/usr/bin/env python
"""The peer a user would write: il and 2observe as plain numba loops, and the engine's speed
against them (benchmark.py's `loops` part).

    python scripts/benchmark_loops.py [--rounds 3] [--json OUT]

The loops follow docs/rules.md for two agents: float64, one lane after another on one core,
numba's own random generator, the map's static tables from ``world.tables.build_tables`` (a
user would compute them once too). Episodes run until both agents are home, or a cap.

- validation: per seed, the mean steps of the last episodes, from the loop and from the
  engine over many seeds, compared as distributions (the random streams differ, so no bits
  are compared): their means and a Mann-Whitney test;
- speed: alternating rounds, each in processes pinned to one core: the engine's one-lane step
  (1 seed x 3,000 episodes, cap 10,000, past its compile) and the loop's step over the same
  episodes (past numba's compile). The best round of each gives the ratio.

numba is in the ``benchmark`` extra, not a runtime dependency.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

MAP = "tunnel_to_goal"
ALPHA, EPSILON, GAMMA = 0.05, 0.1, 0.9
LAM, K, L = 0.01, 1.0, 5.0
EPISODES, CAP = 3_000, 10_000


def static_tables(map_name: str = MAP) -> dict:
    """The map's tables as NumPy arrays: the loops' input."""
    from twoobserve_jax.world.mapfile import load_map
    from twoobserve_jax.world.tables import build_tables

    tables = build_tables(load_map(map_name))
    return {name: np.ascontiguousarray(np.asarray(getattr(tables, name)))
            for name in ("next_cell", "bump", "distance", "sight", "collision_possible",
                         "is_goal", "start", "goal")}


def compiled_loops():
    """(il, twoobserve): numba-compiled loops over episodes of one lane."""
    import numba

    @numba.njit(cache=False)
    def argmax_among(q, k, cell, allowed):
        """Agent k's highest-Q allowed action (ties uniformly at random); -1 where none is.
        (Tables are indexed by agent, not sliced: a slice's reference count costs.)"""
        best, ties, choice = -np.inf, 0, -1
        for a in range(4):
            if not allowed[a]:
                continue
            v = q[k, cell, a]
            if v > best:
                best, ties, choice = v, 1, a
            elif v == best:
                ties += 1
                if np.random.random() * ties < 1.0:
                    choice = a
        return choice

    @numba.njit(cache=False)
    def greedy(q, k, cell):
        return argmax_among(q, k, cell, (True, True, True, True))

    @numba.njit(cache=False)
    def epsilon_greedy(q, k, cell):
        if np.random.random() < EPSILON:
            return np.random.randint(4)
        return greedy(q, k, cell)

    @numba.njit(cache=False)
    def collide(c0, c1, p0, p1, is_goal):
        """Whether two active agents on c0, c1 proposing p0, p1 collide."""
        if p0 == p1 and not is_goal[p0]:
            return True
        return p0 == c1 and p1 == c0 and not is_goal[c0] and not is_goal[c1]

    @numba.njit(cache=False)
    def learn(q, k, before, action, reward, after, arrived):
        if arrived:
            target = reward
        else:
            target = reward + GAMMA * max(max(q[k, after, 0], q[k, after, 1]),
                                          max(q[k, after, 2], q[k, after, 3]))
        q[k, before, action] += ALPHA * (target - q[k, before, action])

    @numba.njit(cache=False)
    def moved(cell, action, on, next_cell):
        return next_cell[cell, action] if on else cell

    @numba.njit(cache=False)
    def il(seed, episodes, cap, next_cell, bump, is_goal, start, goal, n_cells):
        np.random.seed(seed)
        q = np.zeros((2, n_cells, 4))
        steps_of = np.zeros(episodes, np.int64)
        for episode in range(episodes):
            c0, c1, on0, on1 = start[0], start[1], True, True
            steps = 0
            while (on0 or on1) and steps < cap:
                a0 = epsilon_greedy(q, 0, c0) if on0 else 0
                a1 = epsilon_greedy(q, 1, c1) if on1 else 0
                p0, p1 = moved(c0, a0, on0, next_cell), moved(c1, a1, on1, next_cell)
                r0 = -1.0 if on0 and bump[c0, a0] else 0.0
                r1 = -1.0 if on1 and bump[c1, a1] else 0.0
                if on0 and on1 and collide(c0, c1, p0, p1, is_goal):
                    r0, r1, p0, p1 = r0 - 10.0, r1 - 10.0, c0, c1
                if on0:
                    home = p0 == goal[0]
                    learn(q, 0, c0, a0, r0 + 20.0 * home, p0, home)
                    on0 = not home
                if on1:
                    home = p1 == goal[1]
                    learn(q, 1, c1, a1, r1 + 20.0 * home, p1, home)
                    on1 = not home
                c0, c1 = p0, p1
                steps += 1
            steps_of[episode] = steps
        return steps_of

    @numba.njit(cache=False)
    def gla_probability(u, k, x0, x1):
        """p(coordinate) of agent k's GLA, parameters u[k] [2, 2], at x = [x0, x1]."""
        e0 = np.exp(-(x0 * u[k, 0, 0] + x1 * u[k, 0, 1]))
        e1 = np.exp(-(x0 * u[k, 1, 0] + x1 * u[k, 1, 1]))
        return e1 / (e0 + e1)

    @numba.njit(cache=False)
    def gla_learn(u, k, x0, x1, choice, beta):
        """Eq. (5): u += lam beta d ln g(x, choice, h(u)) / du + lam K (h(u) - u), h the clip
        to [-L, L] (nothing allocated)."""
        h00, h01 = min(max(u[k, 0, 0], -L), L), min(max(u[k, 0, 1], -L), L)
        h10, h11 = min(max(u[k, 1, 0], -L), L), min(max(u[k, 1, 1], -L), L)
        e0 = np.exp(-(x0 * h00 + x1 * h01))
        e1 = np.exp(-(x0 * h10 + x1 * h11))
        p1 = e1 / (e0 + e1)
        r0 = (1.0 if choice == 0 else 0.0) - (1.0 - p1)  # indicator - g(a) for a = 0, 1
        r1 = (1.0 if choice == 1 else 0.0) - p1
        u[k, 0, 0] += LAM * beta * (-x0 * r0) + LAM * K * (h00 - u[k, 0, 0])
        u[k, 0, 1] += LAM * beta * (-x1 * r0) + LAM * K * (h01 - u[k, 0, 1])
        u[k, 1, 0] += LAM * beta * (-x0 * r1) + LAM * K * (h10 - u[k, 1, 0])
        u[k, 1, 1] += LAM * beta * (-x1 * r1) + LAM * K * (h11 - u[k, 1, 1])

    @numba.njit(cache=False)
    def best_safe(q, k, cell, other_cell, other_action, next_cell, is_goal):
        """The highest-Q action of the agent on ``cell`` that does not collide with the other
        agent's fixed action (ties random); -1 where none is safe."""
        other_to = next_cell[other_cell, other_action]
        safe = (not collide(cell, other_cell, next_cell[cell, 0], other_to, is_goal),
                not collide(cell, other_cell, next_cell[cell, 1], other_to, is_goal),
                not collide(cell, other_cell, next_cell[cell, 2], other_to, is_goal),
                not collide(cell, other_cell, next_cell[cell, 3], other_to, is_goal))
        return argmax_among(q, k, cell, safe)

    @numba.njit(cache=False)
    def coordinated(q, c0, c1, a0, a1, next_cell, is_goal):
        """The actions after the coordination mechanism for two agents whose preferred
        actions a0, a1 would collide: one agent, chosen uniformly, keeps its action and the
        other takes its best safe one; where it has none, fallback=swap: the other keeps
        its action and the keeper moves aside (where it can)."""
        keeper = np.random.randint(2)
        if keeper == 0:
            safe = best_safe(q, 1, c1, c0, a0, next_cell, is_goal)
            if safe >= 0:
                return a0, safe
            safe = best_safe(q, 0, c0, c1, a1, next_cell, is_goal)
            return (safe if safe >= 0 else a0), a1
        safe = best_safe(q, 0, c0, c1, a1, next_cell, is_goal)
        if safe >= 0:
            return safe, a1
        safe = best_safe(q, 1, c1, c0, a0, next_cell, is_goal)
        return a0, (safe if safe >= 0 else a1)

    # The step-and-learn lines are il's written out again, not a shared function: one that
    # returns the new cells and flags made il's loop 1.8x slower (155 against 85 ns a step,
    # alternating, the same episodes bit for bit).
    @numba.njit(cache=False)
    def twoobserve(seed, episodes, cap, next_cell, bump, is_goal, start, goal, n_cells,
                   distance, sight, danger):
        np.random.seed(seed)
        q = np.zeros((2, n_cells, 4))
        u = np.random.uniform(-1.0, 1.0, (2, 2, 2))
        steps_of = np.zeros(episodes, np.int64)
        coordinations_of = np.zeros(episodes, np.int64)
        for episode in range(episodes):
            c0, c1, on0, on1 = start[0], start[1], True, True
            steps = coordinations = 0
            while (on0 or on1) and steps < cap:
                a0 = epsilon_greedy(q, 0, c0) if on0 else 0
                a1 = epsilon_greedy(q, 1, c1) if on1 else 0
                consulted = on0 and on1 and sight[c0, c1]
                g0 = g1 = 0
                if consulted:
                    d = float(distance[c0, c1])
                    g0 = 1 if np.random.random() < gla_probability(u, 0, d, 1.0) else 0
                    g1 = 1 if np.random.random() < gla_probability(u, 1, d, 1.0) else 0
                    if g0 or g1:
                        coordinations += 1
                        if collide(c0, c1, next_cell[c0, a0], next_cell[c1, a1], is_goal):
                            a0, a1 = coordinated(q, c0, c1, a0, a1, next_cell, is_goal)
                p0, p1 = moved(c0, a0, on0, next_cell), moved(c1, a1, on1, next_cell)
                r0 = -1.0 if on0 and bump[c0, a0] else 0.0
                r1 = -1.0 if on1 and bump[c1, a1] else 0.0
                if on0 and on1 and collide(c0, c1, p0, p1, is_goal):
                    r0, r1, p0, p1 = r0 - 10.0, r1 - 10.0, c0, c1
                if on0:
                    home = p0 == goal[0]
                    learn(q, 0, c0, a0, r0 + 20.0 * home, p0, home)
                    on0 = not home
                if on1:
                    home = p1 == goal[1]
                    learn(q, 1, c1, a1, r1 + 20.0 * home, p1, home)
                    on1 = not home
                if consulted:
                    in_danger = danger[c0, c1]
                    d = float(distance[c0, c1])
                    gla_learn(u, 0, d, 1.0, g0, 1.0 if (g0 == 1) == in_danger else -1.0)
                    gla_learn(u, 1, d, 1.0, g1, 1.0 if (g1 == 1) == in_danger else -1.0)
                c0, c1 = p0, p1
                steps += 1
            steps_of[episode] = steps
            coordinations_of[episode] = coordinations
        return steps_of, coordinations_of

    return il, twoobserve


def run_loop(learner: str, seed: int, episodes: int, cap: int, tables: dict, loops) -> dict:
    il, twoobserve = loops
    common = (seed, episodes, cap, tables["next_cell"], tables["bump"], tables["is_goal"],
              tables["start"], tables["goal"], tables["next_cell"].shape[0])
    if learner == "il":
        return {"steps": il(*common)}
    steps, coordinations = twoobserve(*common, tables["distance"], tables["sight"],
                                      tables["collision_possible"])
    return {"steps": steps, "coordinations": coordinations}


def loop_speed(learner: str, episodes: int = EPISODES, cap: int = CAP) -> dict:
    """The loop's ns a step over one lane's ``episodes``, past numba's compile."""
    from twoobserve_jax.processes import cores

    cores.pin()
    tables, loops = static_tables(), compiled_loops()
    run_loop(learner, 1, 2, cap, tables, loops)  # compiles
    begin = time.perf_counter()
    steps = int(run_loop(learner, 0, episodes, cap, tables, loops)["steps"].sum())
    return {"ns_per_step": 1e9 * (time.perf_counter() - begin) / steps, "steps": steps}


def engine_speed(learner: str, episodes: int = EPISODES, cap: int = CAP) -> dict:
    """The engine's one-lane step over the same episodes, past its compile."""
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.processes import cores

    cores.pin()
    run_experiment(MAP, learner, seeds=1, episodes=1, max_steps=cap)  # imports
    result = run_experiment(MAP, learner, seeds=1, episodes=episodes, max_steps=cap)
    return {"ns_per_step": 1e9 * (result.wall_seconds - result.compile_seconds)
            / result.useful_steps, "steps": result.useful_steps}


def in_process(function: str, learner: str, episodes: int) -> dict:
    """``function(learner, episodes)`` of this file in a fresh process (its own core and
    memory)."""
    done = subprocess.run([sys.executable, __file__, "--_call", function, learner,
                           str(episodes)], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{function}({learner}) failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def validate(learner: str, seeds: int, episodes: int, tail: int) -> dict:
    """Per seed, the mean steps of the last ``tail`` episodes, loop against engine."""
    from scipy.stats import mannwhitneyu

    from twoobserve_jax.api import run_experiment

    tables, loops = static_tables(), compiled_loops()
    loop = np.array([run_loop(learner, 10_000 + s, episodes, CAP, tables, loops)["steps"]
                     for s in range(seeds)], float)
    engine = np.asarray(run_experiment(MAP, learner, seeds=seeds, episodes=episodes,
                                       max_steps=CAP).metrics["steps"][0], float)
    a, b = engine[:, -tail:].mean(1), loop[:, -tail:].mean(1)
    return {"seeds": seeds, "episodes": episodes, "tail": tail,
            "engine_mean": a.mean(), "engine_se": a.std(ddof=1) / np.sqrt(seeds),
            "loop_mean": b.mean(), "loop_se": b.std(ddof=1) / np.sqrt(seeds),
            "engine_median": float(np.median(a)), "loop_median": float(np.median(b)),
            "engine_first_episode_mean": engine[:, 0].mean(),
            "loop_first_episode_mean": loop[:, 0].mean(),
            "mann_whitney_p": float(mannwhitneyu(a, b).pvalue)}


def measure(rounds: int = 3, seeds: int = 200, episodes: int = 500, tail: int = 100,
            speed_episodes: int = EPISODES) -> dict:
    """The part's figures: per learner, each round's ns a step (engine, loop), the best
    rounds' ratio, and the validation."""
    out = {"map": MAP, "episodes": speed_episodes, "cap": CAP, "rounds": rounds}
    for learner in ("il", "2observe"):
        engine, loop = [], []
        for _ in range(rounds):  # alternating, each in a fresh pinned process
            engine.append(in_process("engine_speed", learner, speed_episodes)["ns_per_step"])
            loop.append(in_process("loop_speed", learner, speed_episodes)["ns_per_step"])
        out[learner] = {"engine_ns": engine, "loop_ns": loop,
                        "ratio_best": min(engine) / min(loop),
                        "validation": validate(learner, seeds, episodes, tail)}
    return out


CALLS = {"engine_speed": engine_speed, "loop_speed": loop_speed}


def print_loops(report: dict) -> None:
    for learner in ("il", "2observe"):
        r, v = report[learner], report[learner]["validation"]
        print(f"{learner}: engine {min(r['engine_ns']):.0f} ns, loop {min(r['loop_ns']):.0f} ns "
              f"a step (best of {report['rounds']}): {r['ratio_best']:.2f}x; last {v['tail']} "
              f"episodes of {v['seeds']} seeds: engine {v['engine_mean']:.2f} "
              f"+- {v['engine_se']:.2f} (median {v['engine_median']:.2f}), loop "
              f"{v['loop_mean']:.2f} +- {v['loop_se']:.2f} (median {v['loop_median']:.2f}); "
              f"Mann-Whitney p {v['mann_whitney_p']:.2f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=200, help="validation seeds")
    parser.add_argument("--episodes", type=int, default=500, help="validation episodes")
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("--speed-episodes", type=int, default=EPISODES,
                        help="one lane's episodes a timed round")
    parser.add_argument("--_call", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._call:
        function, learner, episodes = args._call
        print(json.dumps(CALLS[function](learner, int(episodes))))
        return 0
    report = measure(args.rounds, args.seeds, args.episodes, tail=min(100, args.episodes),
                     speed_episodes=args.speed_episodes)
    print_loops(report)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
