#!/usr/bin/env python
"""Why a lane stays trapped, from the checkpoint of a pilot that did not finish: where its
agents go, what they have learned there, and how the lanes that escaped escaped.

    python scripts/trap_figures.py SUITE_OUT [SUITE_OUT ...] --out results [--steps 1000000]
        [--keep-maps MAP,...]

Each SUITE_OUT is a `twoobserve suite` output directory; the checkpoints of its unfinished
pilots stay in SUITE_OUT/.jobs/. (A run checkpoint directory, `twoobserve run
--checkpoint DIR`, is read the same way.) For each, the lane in the longest current episode
is traced on from where the pilot stopped, exactly as the engine would run it
(``engine.trace``: the same steps and random words), for --steps steps. Writes
OUT/traps/MAP_LEARNER.png and OUT/traps.json, and OUT/traps.md with a section per program;
the reading below "## Reading" in an existing traps.md is kept. --keep-maps keeps the
programs of those maps from the existing OUT/traps.json, and their figures, as an earlier
run made them (where their checkpoints are not among the paths given).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax.analysis.gla_distance import coordination_by_distance
from twoobserve_jax.analysis.trap_plots import trap_figure
from twoobserve_jax.engine import BLOCK_STEPS
from twoobserve_jax.engine.trace import make_trace
from twoobserve_jax.files.checkpoint import DEFAULT_EVERY_SECONDS, ShardCheckpoint, read_identity
from twoobserve_jax.run.execution import plan_programs
from twoobserve_jax.run.experiment import prepare
from twoobserve_jax.world.gridmap import BUNDLED_MAPS
from twoobserve_jax.world.mapfile import bundled_map_path, parse_map
from twoobserve_jax.world.search import distances

READING = "## Reading"


def map_of(text: str):
    """The GridMap of a checkpoint's map text, named as the bundled map it is, if it is one."""
    name = next((n for n in BUNDLED_MAPS if bundled_map_path(n).read_text() == text), "map")
    return parse_map(text, name=name)


def restore(directory: Path):
    """(experiment, program, lane state, block index) of a one-program checkpoint."""
    identity = read_identity(directory)
    experiment = prepare(map_of(identity["map"]), identity["learner"], identity["seeds"],
                         identity["episodes"], identity["points"][0], None,
                         identity["max_steps"], identity["dtype"], identity["save_tables"],
                         None, 0)
    mask = np.ones((len(experiment.points), len(experiment.seeds)), bool)
    [(_, program, _)] = plan_programs(experiment, mask)
    like = program.state_shape()
    # The checkpoint's own restore, which checks the saved leaves against this program's.
    restored = ShardCheckpoint(str(directory), DEFAULT_EVERY_SECONDS).program(0).restore(
        jax.tree.leaves(like))
    if restored is None:
        raise SystemExit(f"{directory}: no saved program state (program_0.npz)")
    leaves, position = restored
    return experiment, program, jax.tree.unflatten(jax.tree.structure(like), leaves), position[0]


def trace_lane(program, state, lane: int, block_index: int, steps: int):
    """(cells [T, n] of the lane's next ``steps`` steps (whole blocks), its state after)."""
    one = jax.tree.map(lambda x: jnp.asarray(x[lane:lane + 1]), state)
    blocks = max(1, math.ceil(steps / BLOCK_STEPS))
    trace = jax.jit(make_trace(program.learner, program.tables, program.max_steps),
                    static_argnums=3)
    after, cells = trace(one, jnp.int32(block_index), jnp.asarray(program.limits), blocks)
    return np.asarray(cells[:, 0]), after


def facts_of(grid, tables, q: np.ndarray, q_after: np.ndarray, visits: np.ndarray) -> list[dict]:
    """Per agent, what keeps it there: the cells holding 90% of its steps, the greedy values
    there, the share of steps in cells whose greedy value is exactly 0, its most visited
    cell's distance to the goal and Q values, and how many of those 90% cells' Q values
    changed at all during the trace."""
    out = []
    for agent in range(visits.shape[0]):
        share = visits[agent] / visits[agent].sum()
        order = np.argsort(-share)
        top = order[:int(np.searchsorted(np.cumsum(share[order]), 0.9)) + 1]
        greedy = q[agent].max(-1)
        to_goal = distances(tables, int(np.asarray(tables.goal)[agent]))
        most = int(order[0])
        changed = (q[agent, top] != q_after[agent, top]).any(-1)
        out.append({"cells_holding_90_percent": int(top.size),
                    "of_them_with_q_changed_in_the_trace": int(changed.sum()),
                    "greedy_value_min_there": float(greedy[top].min()),
                    "greedy_value_max_there": float(greedy[top].max()),
                    "share_in_zero_valued_cells": float(share[greedy == 0].sum()),
                    "share_at_goal": float(share[int(np.asarray(tables.goal)[agent])]),
                    "most_visited_cell": most,
                    "most_visited_share": float(share[most]),
                    "most_visited_distance_to_goal": int(to_goal[most]),
                    "most_visited_q": [float(v) for v in q[agent, most]]})
    return out


def one_program(directory: Path, steps: int, out: Path) -> dict | None:
    with jax.enable_x64(True):
        experiment, program, state, block_index = restore(directory)
        episodes = experiment.episodes
        episode, current = np.asarray(state.episode), np.asarray(state.counters[:, 0])
        live = np.flatnonzero(episode < episodes)
        if not live.size:
            return None
        lane = int(live[np.argmax(current[live])])
        cells, after = trace_lane(program, state, lane, block_index, steps)
    grid, tables = experiment.map, program.tables
    n_cells = int(np.asarray(tables.next_cell).shape[0])
    visits = np.stack([np.bincount(cells[:, a], minlength=n_cells)
                       for a in range(cells.shape[1])])
    q = np.asarray(state.learner.q[lane], np.float64)
    metrics = np.load(directory / "metrics.npy", mmap_mode="r")
    lengths = np.asarray(metrics[:, :, 0]).ravel()
    lengths = lengths[lengths > 0]
    gla = None
    if experiment.learner == "2observe":
        u = np.asarray(state.learner.u)[lane][None]
        gla = coordination_by_distance(u, tables, experiment.points[0]["features"])[0]
    name = f"{grid.name}_{experiment.learner}"
    figure = out / "traps" / f"{name}.png"
    figure.parent.mkdir(parents=True, exist_ok=True)
    title = (f"{experiment.learner} on {grid.name}: seed {experiment.seeds[lane]}'s episode "
             f"{int(episode[lane]) + 1} at {int(current[lane]):,} steps, traced "
             f"{cells.shape[0]:,} steps on")
    trap_figure(grid, visits, q, lengths, [int(current[i]) for i in live], title, figure,
                gla)
    return {"map": grid.name, "learner": experiment.learner, "figure": f"traps/{name}.png",
            "seed": int(experiment.seeds[lane]), "episode": int(episode[lane]) + 1,
            "steps_when_the_pilot_stopped": int(current[lane]),
            "traced_steps": int(cells.shape[0]),
            "still_in_that_episode": bool(np.asarray(after.episode)[0] == episode[lane]),
            "lanes_running": int(live.size), "lanes": int(episode.size),
            "episodes_ended": int(lengths.size),
            "ended_over_100k_steps": int((lengths >= 100_000).sum()),
            "longest_ended": int(lengths.max(initial=0)),
            "agents": facts_of(grid, tables, q, np.asarray(after.learner.q[0], np.float64),
                               visits)}


def records(paths) -> list[Path]:
    """The checkpoint directories under each path: a suite's kept pilots, or a checkpoint."""
    found = []
    for path in map(Path, paths):
        if (path / "identity.json").exists():
            found.append(path)
        else:
            found += sorted(p for p in (path / ".jobs").glob("*")
                            if (p / "identity.json").exists())
    return found


def markdown(programs: list[dict], reading: str) -> str:
    lines = ["# Lanes that stay trapped", "",
             "Made by `python scripts/trap_figures.py` from the checkpoints of the pilots that "
             "did not finish (the suite's and the n-agent suite's). In each, the lane in the "
             "longest current episode was traced on from where its pilot stopped, exactly as "
             "the engine runs it (the same steps and random words). Top: where each agent "
             "spends the traced steps; middle: its greedy value max_a Q and greedy move in the "
             "cells it visited; bottom: the ended episodes' lengths of every lane of the "
             "program (how the others escaped), and 2observe's GLAs. The numbers are in "
             "traps.json.", ""]
    for p in programs:
        agents = "; ".join(
            f"agent {k + 1}: 90% of steps in {a['cells_holding_90_percent']} cell(s) "
            f"({a['of_them_with_q_changed_in_the_trace']} of them learned anything in the "
            f"trace), greedy values there {a['greedy_value_min_there']:.3g} to "
            f"{a['greedy_value_max_there']:.3g}, {100 * a['share_in_zero_valued_cells']:.0f}% "
            f"of steps in cells valued exactly 0, {100 * a['share_at_goal']:.0f}% at its goal"
            for k, a in enumerate(p["agents"]))
        kept = " (kept from an earlier run of this script)" if p.get("kept") else ""
        lines += [f"## {p['learner']} on {p['map']}{kept}", "",
                  f"Seed {p['seed']}, episode {p['episode']:,}: "
                  f"{p['steps_when_the_pilot_stopped']:,} steps when the pilot stopped, "
                  f"{p['traced_steps']:,} traced on "
                  f"({'still in that episode' if p['still_in_that_episode'] else 'it ended'}). "
                  f"{p['lanes_running']} of {p['lanes']} lanes were running; "
                  f"{p['episodes_ended']:,} episodes had ended, {p['ended_over_100k_steps']:,} "
                  f"of them after 100,000 steps or more (the longest "
                  f"{p['longest_ended']:,}). {agents}.", "",
                  f"![{p['learner']} on {p['map']}]({p['figure']})", ""]
    return "\n".join(lines) + "\n" + (reading or f"{READING}\n\n(to be written)\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", help="suite output or checkpoint directories")
    parser.add_argument("--out", type=Path, default=Path("results"))
    parser.add_argument("--steps", type=int, default=1_000_000,
                        help="steps to trace the trapped lane on")
    parser.add_argument("--keep-maps", default="",
                        help="maps whose programs OUT/traps.json already has, kept as they are")
    args = parser.parse_args(argv)
    if args.steps < 1:
        print(f"--steps {args.steps}: trace at least one step", file=sys.stderr)
        return 2
    found = records(args.paths)
    if not found:
        print(f"no checkpoint of an unfinished pilot under {', '.join(args.paths)}",
              file=sys.stderr)
        return 2
    keep = {m for m in args.keep_maps.split(",") if m}
    earlier = json.loads((args.out / "traps.json").read_text())["programs"] \
        if keep and (args.out / "traps.json").exists() else []
    kept = [{**p, "kept": True} for p in earlier if p["map"] in keep]
    programs = kept + [p for p in (one_program(d, args.steps, args.out) for d in found)
                       if p and p["map"] not in keep]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "traps.json").write_text(json.dumps({"programs": programs}, indent=1) + "\n")
    md = args.out / "traps.md"
    reading = ""
    if md.exists() and READING in md.read_text():
        reading = md.read_text()[md.read_text().index(READING):]
    md.write_text(markdown(programs, reading))
    print(f"wrote {md}, traps.json and {len(programs)} figure(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
