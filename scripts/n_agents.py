#!/usr/bin/env python
"""results/n_agents.md, .json and .png: the learners with two, three and four agents.

    twoobserve suite --maps tunnel_to_goal_3,tunnel_to_goal_4,four_robot --max-steps 2000 \\
        --out runs/n_agents
    python scripts/n_agents.py runs/n_agents --out results

1. The state-action space of every learner on the tunnel family (tunnel_to_goal, 2 agents;
   tunnel_to_goal_3; tunnel_to_goal_4), counted from the learners' own table shapes
   (``jax.eval_shape`` of their initial state, one lane: the Q tables, the GLA parameters, cq's
   augmented rows, loc's coordinated Q; checked against each learner's declared count), beside the
   bytes a lane's tables take in float64 (the paper's Section 4 table, extended).
2. The suite's rows for the three maps with three and four agents: steps, collisions and
   coordinations over the last episodes (IQM over seeds, 95% bootstrap interval) and the
   greedy evaluation; a job refused by its memory estimate says so with the figure.
3. A figure: the state-action space against the number of agents, and each map's steps and
   collisions per learner.

The reading below the tables ("## Reading", written by hand) is kept when the script runs
again.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pilot_table

TUNNELS = {2: "tunnel_to_goal", 3: "tunnel_to_goal_3", 4: "tunnel_to_goal_4"}
READING = "## Reading"
# The learned tables of a learner's state (not its caches, counters or detection statistics).
LEARNED = ("q", "u", "augmented", "coordinated_q")
ONEHOT = "2observe (features=onehot)"
# (label, learner, static options) of each program whose values are counted.
SIZED = [(learner, learner, {}) for learner in ("il", "js", "mmdp", "2observe")] + [
    (ONEHOT, "2observe", {"features": "onehot"})] + [(learner, learner, {}) for learner in
                                                   ("cq", "loc")]
COLORS = {"il": "tab:blue", "js": "tab:orange", "mmdp": "tab:green", "2observe": "tab:red",
          "2observe (features=onehot)": "tab:purple", "cq": "tab:brown", "loc": "tab:olive"}


def table_sizes() -> dict:
    """{map: {"agents", "cells", learner: values}} from the learners' table shapes."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from twoobserve_jax.learners import HParams, make_learner
    from twoobserve_jax.world.mapfile import load_map
    from twoobserve_jax.world.tables import EnvTables, build_tables

    out = {}
    for n, name in TUNNELS.items():
        grid = load_map(name)
        tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
        hp = HParams.per_lane(1, "float32")
        row = {"agents": n, "cells": grid.n_free}
        for label, learner, static in SIZED:
            made = make_learner(learner, tables, dtype="float32", **static)
            shape = jax.eval_shape(lambda keys, made=made: made.init(keys, tables, hp),
                                   jnp.zeros((1, 2), jnp.uint32))
            fields = shape._asdict()
            leaves = [leaf for name in LEARNED if name in fields
                      for leaf in jax.tree.leaves(fields[name])]
            row[label] = int(sum(np.prod(leaf.shape[1:]) for leaf in leaves))
            if row[label] != made.n_values:
                raise AssertionError(f"{label} on {name}: its tables hold {row[label]} "
                                     f"values, it declares {made.n_values}")
        out[name] = row
    return out


def size_table(sizes: dict, learners) -> list[str]:
    lines = ["| map | agents | cells | " + " | ".join(learners) + " |",
             "|---|---|---|" + "---|" * len(learners)]
    for name, row in sizes.items():
        cells = [f"{row[lr]:,} ({human(8 * row[lr])})" for lr in learners]
        lines.append(f"| {name} | {row['agents']} | {row['cells']} | " + " | ".join(cells) + " |")
    return lines


def human(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"


def result_table(rows: list[dict]) -> list[str]:
    lines = ["| map | agents | learner | episodes | steps (optimum) | collisions | "
             "coordinations | greedy own steps (arrived) | greedy collisions |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        episodes = "unbounded" if r["max_steps"] is None else f"cap {r['max_steps']:,}"
        if r["refused"]:
            episodes = "not run"
            lines.append(f"| {r['map']} | {r['agents']} | {r['learner']} | {episodes} | "
                         f"refused: {r['refused']} ({r['joint_optimum']}) | - | - | - | - |")
            continue

        def cell(name):
            return (f"{r[name + '_iqm']:.2f} [{r[name + '_iqm_low']:.2f}, "
                    f"{r[name + '_iqm_high']:.2f}]")
        greedy = (f"{r['greedy_own_steps']:.1f} ({r['greedy_arrived']:.0%})"
                  if "greedy_arrived" in r else "-")
        lines.append(f"| {r['map']} | {r['agents']} | {r['learner']} | {episodes} | "
                     f"{cell('steps')} "
                     f"({r['joint_optimum']}) | {cell('collisions')} | {cell('coordinations')} | "
                     f"{greedy} | {r.get('greedy_collisions', float('nan')):.2f} |")
    return lines


def figure(sizes: dict, rows: list[dict], learners, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twoobserve_jax.analysis.plots import save

    maps = list(dict.fromkeys(r["map"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for learner in learners:
        axes[0].plot([row["agents"] for row in sizes.values()],
                     [row[learner] for row in sizes.values()], marker="o",
                     color=COLORS.get(learner, "gray"), label=learner)
    axes[0].set(yscale="log", xlabel="agents (tunnel_to_goal, _3, _4)", xticks=[2, 3, 4],
                ylabel="learned values per lane", title="state-action space")
    axes[0].legend(fontsize=7)
    labels = list(dict.fromkeys(r["learner"] for r in rows))
    width = 0.8 / len(labels)
    for panel, metric in ((1, "steps"), (2, "collisions")):
        ax, refused = axes[panel], []
        for i, label in enumerate(labels):
            color = COLORS.get(label, "gray")
            for m, name in enumerate(maps):
                row = next(r for r in rows if r["map"] == name and r["learner"] == label)
                x = m + (i - len(labels) / 2 + 0.5) * width
                if row["refused"]:
                    refused.append((x, color))
                    continue
                value = row[f"{metric}_iqm"]
                ax.bar(x, value, width, color=color, label=label if m == 0 else None)
                ax.errorbar(x, value, [[value - row[f"{metric}_iqm_low"]],
                                       [row[f"{metric}_iqm_high"] - value]], color="black",
                            linewidth=0.8)
        if metric == "steps":
            ax.set_yscale("log")
        for x, color in refused:
            ax.text(x, ax.get_ylim()[0], "x", ha="center", va="bottom", color=color,
                    fontsize=9)
        ax.set(xticks=range(len(maps)), xticklabels=maps,
               title=f"{metric}, IQM of the last episodes (x: refused)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    save(fig, [path])
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("suite", help="a `twoobserve suite` output directory (suite.json and "
                                      "suite_run.json)")
    parser.add_argument("--out", default="results")
    args = parser.parse_args()
    from twoobserve_jax.learners import LEARNERS

    summary = json.loads((Path(args.suite) / "suite.json").read_text())
    record = json.loads((Path(args.suite) / "suite_run.json").read_text())
    sizes = table_sizes()
    out = Path(args.out)
    proto = summary["protocol"]
    capped = sorted({r["max_steps"] for r in summary["rows"] if r["max_steps"] is not None})
    if not capped:
        episodes = "unbounded episodes"
    elif proto["max_steps"] is not None:
        episodes = f"a {proto['max_steps']:,}-step cap for every program"
    else:
        episodes = ("unbounded episodes where the program's unbounded pilot finished, a "
                    + " or ".join(f"{c:,}" for c in capped) + "-step cap where it did not "
                    "(the episodes column names it; the pilots are below)")
    pilots_file = Path(args.suite) / "pilots.json"
    pilots = json.loads(pilots_file.read_text()) if pilots_file.exists() else None
    md = out / "n_agents.md"
    reading = ""
    if md.exists() and READING in md.read_text():
        reading = md.read_text()[md.read_text().index(READING):]
    text = "\n".join([
        "# Two, three and four agents", "",
        f"Made by `{record['command']}` ({record['wall_seconds']:.0f} s, {record['workers']} "
        f"workers, jax {record['versions']['jax']}, {record['versions']['backend']}; its "
        f"files are in `{args.suite}/`), then `python scripts/n_agents.py {args.suite} --out "
        f"{args.out}`.", "",
        "## State-action space", "",
        "Learned values per lane, counted from each learner's table shapes (float64 bytes in "
        "brackets; cq's count is its prior table plus its pool of augmented rows, "
        "`augment_capacity` rows per agent). The paper's Section 4 table, extended to three "
        "and four agents:", "",
        *size_table(sizes, [label for label, _, _ in SIZED]), "",
        "## Every learner on the three maps", "",
        f"{proto['seeds']} seeds x {proto['episodes']:,} episodes, {episodes}, "
        f"{proto['dtype']}; per seed the mean over the last "
        f"{proto['tail']} episodes, over seeds the interquartile mean [95% stratified "
        f"bootstrap interval]. Greedy: {proto['evaluation']} episodes per seed after training "
        "(epsilon 0, at most 1,000 steps), the agents' mean own steps and the share of "
        "episodes in which every agent arrived. 'refused: N': the job's memory estimate (four "
        "copies of its lane state) exceeds this machine's memory.", "",
        *result_table(summary["rows"]), "",
        "![steps, collisions and state-action space](n_agents.png)", "",
        *([] if pilots is None or not pilots["programs"] else [
            "## Pilots", "",
            f"Each program without a cap first ran unbounded as a pilot of "
            f"{pilots['pilot_seconds']:g} s of its own running, in the same command (its "
            f"figures are in `{args.suite}/pilots.json`). A program that finished keeps that "
            f"result above; one that did not ran again with a "
            f"{pilots['pilot_cap']:,}-step cap, and its trapped seeds stay trapped for the "
            "rest of the run (the bootstrap intervals show it). The pilots that took at "
            "least a second:", "",
            pilot_table.markdown(pilots, summary["maps"], min_seconds=1.0), ""]),
        reading.rstrip()]) + "\n"
    md.write_text(text)
    (out / "n_agents.json").write_text(json.dumps(
        {"sizes": sizes, "protocol": proto, "rows": summary["rows"],
         "command": record["command"]}, indent=2))
    figure(sizes, summary["rows"], LEARNERS, out / "n_agents.png")
    print(f"wrote {md}, n_agents.json and n_agents.png to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
