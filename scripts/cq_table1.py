#!/usr/bin/env python
"""The CQ paper's Table 1 beside ours: il, js and cq on the four maps we share with it.

Runs each learner on TunnelToGoal, ISR, CIT and CMU on the default protocol (10 seeds x
10,000 episodes, unbounded episodes unless --cap says otherwise, float64), then its greedy
evaluation (10 episodes per seed, epsilon 0, nothing learning, at most 1,000 steps each), and
writes OUT/cq_table1.md and OUT/cq_table1.json: the greedy steps as the mean over agents of
their own steps (the paper's measure), with a 95% bootstrap interval over seeds and the share
of episodes in which every agent arrived, cq's states per agent (cells + augmented states at
the end of training), and the paper's figures. ``--cause`` adds the runs that test a named
cause of a difference (cq with reward noise, another window or another discount).

    python scripts/cq_table1.py [--out results] [--cap cit:il=10000 ...] [--workers N]

Programs keep records in OUT/.cq_table1_programs until the files are written, so the same
command run again goes on where it stopped (``twoobserve_jax.protocols.common``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from twoobserve_jax.analysis.statistics import aggregate, greedy_summary
from twoobserve_jax.run.compile_cache import enable_compilation_cache
from twoobserve_jax.files.outputs import replace_files
from twoobserve_jax.protocols.common import FULL, jsonable, protocol, remove_records, run_jobs
from twoobserve_jax.world.dynamics import motion
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.search import fewest_own_steps

# The CQ paper's Table 1 (greedy steps, the mean over agents; cq's states per agent).
PAPER = {"tunnel_to_goal": {"il": 11.0, "js": 13.3, "cq": 10.6, "states": 27},
         "isr": {"il": 7.7, "js": 5.8, "cq": 5.0, "states": 48.3},
         "cit": {"il": 18.9, "js": 15.4, "cq": 11.2, "states": 77},
         "cmu": {"il": 35.9, "js": 47.7, "cq": 31.3, "states": 140.5}}
LEARNERS = ("il", "js", "cq")
# Runs that test a cause: (map, label, params). Less exploration (the collisions it keeps
# causing keep augmenting states), a stricter test, reward noise (the paper's rewards may be
# noisy), a longer window, another discount.
CAUSES = [(m, f"cq ({k}={v})", {k: v}) for m in ("tunnel_to_goal", "isr", "cit")
          for k, v in (("epsilon", 0.05), ("significance", 0.001), ("reward_noise", 1.0),
                       ("window", 50), ("gamma", 0.95))]
# The episodes at which cq's states per agent are read (the last is the end of training).
STATES_AT = (100, 1_000, 10_000)
OUTPUT_FILES = ("cq_table1.md", "cq_table1.json")


def states_per_agent(metrics: dict, cells: int, episode: int) -> tuple[float, float, float]:
    """cq's states per agent after ``episode`` episodes (cells + augmented): the mean over
    seeds and agents, and its 95% bootstrap interval over seeds."""
    per_seed = cells + metrics["augmented"][:, episode - 1].astype(np.float64).mean(-1)
    estimate, low, high = aggregate(per_seed, "mean")
    return float(estimate), float(low), float(high)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results")
    parser.add_argument("--cap", action="append", default=[], metavar="MAP:LEARNER=STEPS",
                        help="a step cap for one program (default: unbounded)")
    parser.add_argument("--cause", action="store_true", help="also run the cause tests")
    parser.add_argument("--seeds", type=int, default=None, help="override the 10 seeds")
    parser.add_argument("--episodes", type=int, default=None,
                        help="override the 10,000 episodes")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    enable_compilation_cache()
    caps = {}
    for item in args.cap:
        name, _, steps = item.partition("=")
        caps[name] = int(steps)
    proto = protocol(FULL, False, args.seeds, args.episodes)
    jobs = [(m, learner, learner, {}, caps.get(f"{m}:{learner}")) for m in PAPER
            for learner in LEARNERS]
    if args.cause:
        jobs += [(m, label, "cq", params, None) for m, label, params in CAUSES]
    out = Path(args.out)
    store = out / ".cq_table1_programs"
    outcomes = run_jobs(jobs, proto, args.quiet, args.workers, True, store)
    rows, best = [], {m: fewest_own_steps(motion(load_map(m))) for m in PAPER}
    for (m, label, learner, params, cap) in jobs:
        outcome = outcomes[(m, label)]
        cells = load_map(m).n_free
        row = {"map": m, "learner": label, "params": params, "cap": cap, "cells": cells,
               "best_own_steps": best[m],
               **greedy_summary(outcome["evaluation"]),
               "wall_seconds": outcome["wall_seconds"],
               "useful_steps": outcome["useful_steps"],
               "longest_episode": int(outcome["metrics"]["steps"].max())}
        if learner == "cq":
            row["states"], row["states_low"], row["states_high"] = states_per_agent(
                outcome["metrics"], cells, proto["episodes"])
            row["states_at"] = {e: states_per_agent(outcome["metrics"], cells, e)[0]
                                for e in (*STATES_AT, proto["episodes"])
                                if e <= proto["episodes"]}
            row["overflow"] = int(outcome["metrics"]["overflow"][:, -1].sum())
            row["collisions_last_500"] = float(outcome["metrics"]["collisions"][:, -500:].mean())
        row["paper"] = PAPER[m].get(label)
        row["paper_states"] = PAPER[m]["states"] if learner == "cq" else None
        rows.append(row)
    summary = {"protocol": proto, "caps": caps, "rows": rows, "paper": PAPER}

    def write(tmp: Path) -> None:
        (tmp / "cq_table1.json").write_text(json.dumps(summary, indent=2, default=jsonable))
        (tmp / "cq_table1.md").write_text(markdown(rows, proto))

    replace_files(out, OUTPUT_FILES, write)
    remove_records(store)
    print(markdown(rows, proto))
    return 0


def _greedy(r: dict) -> str:
    return (f"{r['greedy_own_steps']:.2f} [{r['greedy_own_steps_low']:.2f}, "
            f"{r['greedy_own_steps_high']:.2f}] ({100 * r['greedy_arrived']:.0f}%)")


def markdown(rows: list[dict], proto: dict) -> str:
    main = [r for r in rows if r["learner"] in LEARNERS]
    lines = ["# The CQ paper's Table 1, beside ours", "",
             f"il, js and cq on the four maps the CQ paper (De Hauwere, Vrancx & Nowe, AAMAS "
             f"2010) shares with us: {proto['seeds']} seeds x {proto['episodes']:,} episodes "
             f"of training on our rules (docs/rules.md: collisions, discount 0.9, unbounded "
             f"episodes except where 'cap' says, float64), then {proto['evaluation']} greedy "
             f"episodes per seed (epsilon 0, nothing learning, at most 1,000 steps). 'Greedy "
             f"own steps': the mean over agents of their own steps to the goal (the paper's "
             f"measure), an agent that never arrives counting 1,000; mean over seeds [95% "
             f"bootstrap interval], (the share of greedy episodes in which every agent "
             f"arrived). The paper's figures are transcribed second-hand. Made by "
             f"`python scripts/cq_table1.py --cause --cap cit:il=10000 --cap cmu:il=10000`. "
             f"'Best': the fewest mean own steps any joint policy needs on our map and rules "
             f"(an exact search over joint states).",
             "", "| map | best | il, ours | il, paper | js, ours | js, paper | cq, ours | "
                 "cq, paper |", "|---|---|---|---|---|---|---|---|"]
    for m in PAPER:
        cells = {r["learner"]: r for r in main if r["map"] == m}
        lines.append(f"| {m} | {cells['cq']['best_own_steps']:.1f} | " + " | ".join(
            f"{_greedy(cells[lr])}{' (cap ' + format(cells[lr]['cap'], ',') + ')' if cells[lr]['cap'] else ''} | {PAPER[m][lr]}"
            for lr in LEARNERS) + " |")
    lines += ["", "cq's states per agent (cells, goals included, + augmented states; mean over "
                  "seeds and agents) as training goes on, against the paper's '#states':", "",
              "| map | cells | after 100 episodes | 1,000 | 10,000 [95%] | paper | "
              "collisions per episode, last 500 |", "|---|---|---|---|---|---|---|"]
    for r in main:
        if r["learner"] != "cq":
            continue
        at = r["states_at"]
        lines.append(f"| {r['map']} | {r['cells']} | " + " | ".join(
            f"{at[e]:.1f}" for e in STATES_AT[:-1] if e in at)
            + f" | {r['states']:.1f} [{r['states_low']:.1f}, {r['states_high']:.1f}] | "
            f"{r['paper_states']} | {r['collisions_last_500']:.3f} |")
    causes = [r for r in rows if r["learner"] not in LEARNERS]
    if causes:
        lines += ["", "Runs that test a cause (cq, one parameter changed):", "",
                  "| map | run | greedy own steps [95%] (arrived) | states after 1,000 | "
                  "after 10,000 | collisions per episode, last 500 |",
                  "|---|---|---|---|---|---|"]
        for r in causes:
            lines.append(f"| {r['map']} | {r['learner']} | {_greedy(r)} | "
                         f"{r['states_at'].get(1_000, float('nan')):.1f} | {r['states']:.1f} | "
                         f"{r['collisions_last_500']:.3f} |")
    return "\n".join(lines + ["", *reading(rows)]) + "\n"


def reading(rows: list[dict]) -> list[str]:
    """Where our figures and the paper's differ, and why, from the rows' numbers."""
    at = {(r["map"], r["learner"]): r for r in rows}
    g = lambda m, lr: at[(m, lr)]["greedy_own_steps"]  # noqa: E731
    s = lambda m, lr="cq", e=None: (at[(m, lr)]["states"] if e is None  # noqa: E731
                                    else at[(m, lr)]["states_at"][e])
    lines = [
        "## Reading", "",
        f"- **Where they agree.** cq on TunnelToGoal: {g('tunnel_to_goal', 'cq'):.2f} against "
        f"10.6, the best our map allows ({at[('tunnel_to_goal', 'cq')]['best_own_steps']:.1f}). "
        f"js on TunnelToGoal ({g('tunnel_to_goal', 'js'):.2f} against 13.3) and on CIT "
        f"({g('cit', 'js'):.2f} against 15.4). cq is the best of the three on every map, as "
        f"in the paper, wherever its greedy policy arrives.",
        f"- **cq's steps on ISR, CIT and CMU.** On ISR the paper's 5.0 is the best our map "
        f"allows; ours is {g('isr', 'cq'):.2f}, "
        f"{g('isr', 'cq') - at[('isr', 'cq')]['best_own_steps']:.2f} steps above it. On CIT and CMU the paper's 11.2 and 31.3 are below the best "
        f"our maps allow ({at[('cit', 'cq')]['best_own_steps']:.1f} and "
        f"{at[('cmu', 'cq')]['best_own_steps']:.1f}, by an exact search over joint states): "
        f"its maps differ from ours (its CIT has 69 cells, ours 70), so those two cannot be "
        f"matched. On CMU our cq's greedy policy livelocks in some seeds "
        f"({100 * at[('cmu', 'cq')]['greedy_arrived']:.0f}% of greedy episodes arrive; two "
        f"agents step back in their augmented states and forward again outside them), and "
        f"those count 1,000 steps; over the episodes that arrive the mean is "
        f"{at[('cmu', 'cq')]['greedy_own_steps_arrived']:.1f}.",
        f"- **il.** Ours never arrives greedily on TunnelToGoal "
        f"({100 * at[('tunnel_to_goal', 'il')]['greedy_arrived']:.0f}%): both greedy agents "
        f"make for the tunnel and collide, and on our collision rule (both stay where they "
        f"were) a deterministic policy repeats that collision every step. The paper's 11.0 "
        f"says its il agents pass each other, so its collisions or its tie-breaking differ "
        f"from ours. On CIT and CMU our il is trapped for millions of steps (the runs are "
        f"capped, see the table) and its greedy policy arrives in "
        f"{100 * at[('cit', 'il')]['greedy_arrived']:.0f}% and "
        f"{100 * at[('cmu', 'il')]['greedy_arrived']:.0f}% of episodes.",
        f"- **js.** Close on TunnelToGoal and CIT; on ISR {g('isr', 'js'):.2f} against 5.8; "
        f"on CMU (17,689 joint states) its greedy policy still fails in some seeds after "
        f"10,000 episodes ({100 * at[('cmu', 'js')]['greedy_arrived']:.0f}% arrive; "
        f"{at[('cmu', 'js')]['greedy_own_steps_arrived']:.1f} over those that do, against "
        f"47.7).",
        f"- **cq's states per agent are higher than the paper's on every map** "
        f"({s('tunnel_to_goal'):.1f} against 27 on TunnelToGoal, {s('cmu'):.1f} against 140.5 "
        f"on CMU). The cause named here: cq keeps augmenting for as long as exploration keeps "
        f"causing collisions, and nothing in its rules stops detection. Its count grows all "
        f"through training (the second table): after 1,000 episodes ours is near the paper's "
        f"on TunnelToGoal ({s('tunnel_to_goal', e=1000):.1f} against 27) and on ISR "
        f"({s('isr', e=1000):.1f} against 48.3), and it keeps growing while the agents "
        f"still collide about "
        f"{at[('tunnel_to_goal', 'cq')]['collisions_last_500']:.2f} times an episode at the "
        f"end. Tested (the third table): with half the exploration (epsilon 0.05) "
        f"TunnelToGoal ends at {s('tunnel_to_goal', 'cq (epsilon=0.05)'):.1f} states, and a "
        f"stricter test (significance 0.001) at "
        f"{s('tunnel_to_goal', 'cq (significance=0.001)'):.1f}; reward noise (sigma 1) adds "
        f"false alarms ({s('tunnel_to_goal', 'cq (reward_noise=1.0)'):.1f}), so noise-free "
        f"rewards are not the cause; a longer window (50) or another discount (0.95) changes "
        f"the count little ({s('tunnel_to_goal', 'cq (window=50)'):.1f}, "
        f"{s('tunnel_to_goal', 'cq (gamma=0.95)'):.1f}), though with gamma 0.95 the greedy "
        f"policy livelocks on ISR and CIT "
        f"({100 * at[('isr', 'cq (gamma=0.95)')]['greedy_arrived']:.0f}% and "
        f"{100 * at[('cit', 'cq (gamma=0.95)')]['greedy_arrived']:.0f}% arrive), and with "
        f"epsilon 0.05 CIT's agents collide "
        f"{at[('cit', 'cq (epsilon=0.05)')]['collisions_last_500']:.1f} times an episode at "
        f"the end. The paper's counts fit a shorter "
        f"training, a lower exploration rate or a detection that stops; it states none of "
        f"them. We did not tune until the table matched.",
        "- **Two-robot is left out**: the paper's 9.0 steps is below our map's shortest path "
        "of 10, so its starts or goals differ from ours."]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
