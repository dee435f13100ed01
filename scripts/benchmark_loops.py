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
    def greedy(q, cell):
        best, ties, choice = q[cell, 0], 1, 0
        for a in range(1, 4):
            v = q[cell, a]
            if v > best:
                best, ties, choice = v, 1, a
            elif v == best:
                ties += 1
                if np.random.random() * ties < 1.0:
                    choice = a
        return choice

    @numba.njit(cache=False)
    def epsilon_greedy(q, cell):
        if np.random.random() < EPSILON:
            return np.random.randint(4)
        return greedy(q, cell)

    @numba.njit(cache=False)
    def collide(c0, c1, p0, p1, is_goal):
        """Whether two active agents on c0, c1 proposing p0, p1 collide."""
        if p0 == p1 and not is_goal[p0]:
            return True
        return p0 == c1 and p1 == c0 and not is_goal[c0] and not is_goal[c1]

    @numba.njit(cache=False)
    def step(cells, active, actions, rewards, next_cell, bump, is_goal, goal):
        """One step of the dynamics in place; returns the agents that arrived (bit mask)."""
        proposed = np.empty(2, np.int64)
        for k in range(2):
            rewards[k] = 0.0
            if active[k]:
                proposed[k] = next_cell[cells[k], actions[k]]
                if bump[cells[k], actions[k]]:
                    rewards[k] -= 1.0
        if active[0] and active[1] and collide(cells[0], cells[1], proposed[0], proposed[1],
                                               is_goal):
            rewards[0] -= 10.0
            rewards[1] -= 10.0
            proposed[0], proposed[1] = cells[0], cells[1]
        arrived = 0
        for k in range(2):
            if active[k]:
                cells[k] = proposed[k]
                if cells[k] == goal[k]:
                    rewards[k] += 20.0
                    active[k] = False
                    arrived |= 1 << k
        return arrived

    @numba.njit(cache=False)
    def learn(q, before, action, reward, after, arrived):
        target = reward if arrived else reward + GAMMA * q[after].max()
        q[before, action] += ALPHA * (target - q[before, action])

    @numba.njit(cache=False)
    def il(seed, episodes, cap, next_cell, bump, is_goal, start, goal, n_cells):
        np.random.seed(seed)
        q = np.zeros((2, n_cells, 4))
        steps_of = np.zeros(episodes, np.int64)
        cells, actions = np.empty(2, np.int64), np.empty(2, np.int64)
        active, rewards = np.empty(2, np.bool_), np.empty(2)
        for episode in range(episodes):
            cells[0], cells[1] = start[0], start[1]
            active[0] = active[1] = True
            steps = 0
            while (active[0] or active[1]) and steps < cap:
                for k in range(2):
                    if active[k]:
                        actions[k] = epsilon_greedy(q[k], cells[k])
                before0, before1 = cells[0], cells[1]
                was0, was1 = active[0], active[1]
                arrived = step(cells, active, actions, rewards, next_cell, bump, is_goal, goal)
                if was0:
                    learn(q[0], before0, actions[0], rewards[0], cells[0], arrived & 1)
                if was1:
                    learn(q[1], before1, actions[1], rewards[1], cells[1], arrived & 2)
                steps += 1
            steps_of[episode] = steps
        return steps_of

    @numba.njit(cache=False)
    def gla_probability(u, x0, x1):
        """p(coordinate) of a GLA with parameters u [2, 2] at x = [x0, x1]."""
        e0 = np.exp(-(x0 * u[0, 0] + x1 * u[0, 1]))
        e1 = np.exp(-(x0 * u[1, 0] + x1 * u[1, 1]))
        return e1 / (e0 + e1)

    @numba.njit(cache=False)
    def gla_learn(u, x0, x1, choice, beta):
        """Eq. (5): u += lam beta d ln g(x, choice, h(u)) / du + lam K (h(u) - u)."""
        h = np.minimum(np.maximum(u, -L), L)
        p1 = gla_probability(h, x0, x1)
        p = (1.0 - p1, p1)
        for a in range(2):
            indicator = 1.0 if a == choice else 0.0
            for i, x in enumerate((x0, x1)):
                grad = -x * (indicator - p[a])
                u[a, i] += LAM * beta * grad + LAM * K * (h[a, i] - u[a, i])

    @numba.njit(cache=False)
    def best_safe(q, cell, own, other_cell, other_action, next_cell, is_goal):
        """The highest-Q action of the agent on ``cell`` that does not collide with the other
        agent's fixed action (ties random); -1 where none is safe."""
        other_to = next_cell[other_cell, other_action]
        best, ties, choice = -np.inf, 0, -1
        for a in range(4):
            if collide(cell, other_cell, next_cell[cell, a], other_to, is_goal):
                continue
            v = q[cell, a]
            if v > best:
                best, ties, choice = v, 1, a
            elif v == best:
                ties += 1
                if np.random.random() * ties < 1.0:
                    choice = a
        return choice

    @numba.njit(cache=False)
    def twoobserve(seed, episodes, cap, next_cell, bump, is_goal, start, goal, n_cells,
                   distance, sight, danger):
        np.random.seed(seed)
        q = np.zeros((2, n_cells, 4))
        u = np.random.uniform(-1.0, 1.0, (2, 2, 2))
        steps_of = np.zeros(episodes, np.int64)
        coordinations_of = np.zeros(episodes, np.int64)
        cells, actions = np.empty(2, np.int64), np.empty(2, np.int64)
        active, rewards = np.empty(2, np.bool_), np.empty(2)
        choices = np.zeros(2, np.int64)
        for episode in range(episodes):
            cells[0], cells[1] = start[0], start[1]
            active[0] = active[1] = True
            steps = coordinations = 0
            while (active[0] or active[1]) and steps < cap:
                for k in range(2):
                    if active[k]:
                        actions[k] = epsilon_greedy(q[k], cells[k])
                c0, c1 = cells[0], cells[1]
                consulted = active[0] and active[1] and sight[c0, c1]
                if consulted:
                    d = float(distance[c0, c1])
                    for k in range(2):
                        choices[k] = 1 if np.random.random() < gla_probability(u[k], d, 1.0) \
                            else 0
                    if choices[0] or choices[1]:
                        coordinations += 1
                        if collide(c0, c1, next_cell[c0, actions[0]],
                                   next_cell[c1, actions[1]], is_goal):
                            keeper = np.random.randint(2)
                            other = 1 - keeper
                            safe = best_safe(q[other], cells[other], actions[other],
                                             cells[keeper], actions[keeper], next_cell,
                                             is_goal)
                            if safe >= 0:
                                actions[other] = safe
                            else:  # fallback=swap: the keeper moves aside instead
                                safe = best_safe(q[keeper], cells[keeper], actions[keeper],
                                                 cells[other], actions[other], next_cell,
                                                 is_goal)
                                if safe >= 0:
                                    actions[keeper] = safe
                was0, was1 = active[0], active[1]
                arrived = step(cells, active, actions, rewards, next_cell, bump, is_goal, goal)
                if was0:
                    learn(q[0], c0, actions[0], rewards[0], cells[0], arrived & 1)
                if was1:
                    learn(q[1], c1, actions[1], rewards[1], cells[1], arrived & 2)
                if consulted:
                    in_danger = danger[c0, c1]
                    d = float(distance[c0, c1])
                    for k in range(2):
                        beta = 1.0 if (choices[k] == 1) == in_danger else -1.0
                        gla_learn(u[k], d, 1.0, choices[k], beta)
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
