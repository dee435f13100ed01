#!/usr/bin/env python
"""results/deep_baselines.md, .json and .png: the deep learners beside the tabular learners.

    python scripts/deep_baselines.py run --out runs/deep [--timesteps 3000000] [--seeds 10]
        [--jobs 2] [--learners ippo,mappo,iql,vdn,qmix] [--observations sight]
        [--maps tunnel_to_goal,two_robot,isr,tunnel_to_goal_3,four_robot]
    python scripts/deep_baselines.py table runs/deep --out results

``run`` trains each learner, map and observation with ``twoobserve deep`` (10 seeds vmapped,
a greedy evaluation every 100,000 steps at 3M), each configuration in a process of its own,
``--jobs`` at a time; a configuration whose folder already holds a result is not run again,
so a stopped ``run`` goes on. ``table`` reads those folders: at each budget (0.3M, 1M, 3M
steps a seed: the checkpoints of the one run nearest below them) the greedy steps (mean over
seeds; 1,000 where some agent never arrives), the share of greedy episodes in which every
agent arrived, and the sampled episodes' steps; the first checkpoint where the seeds' mean
greedy steps come within 10% of the joint optimum; the run's wall time. The tabular rows
(il, js, 2observe, cq) come from the committed suites (results/suite, results/n_agents):
their greedy evaluation after training, at their useful steps a seed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

LEARNERS = ("ippo", "mappo", "iql", "vdn", "qmix")
MAPS = ("tunnel_to_goal", "two_robot", "isr", "tunnel_to_goal_3", "four_robot")
BUDGETS = (300_000, 1_000_000, 3_000_000)
TABULAR = ("il", "js", "2observe", "cq")
WITHIN = 0.1  # "reaches the optimum": mean greedy steps at most 10% above it


def run(args) -> int:
    out = Path(args.out)
    todo = [(learner, name, observation) for name in args.maps.split(",")
            for learner in args.learners.split(",") for observation in args.observations.split(",")]
    running: list[tuple[subprocess.Popen, str]] = []
    for learner, name, observation in todo:
        folder = out / f"{learner}_{name}_{observation}"
        if (folder / "config.json").exists():
            continue
        while len(running) >= args.jobs:
            running = wait_some(running)
        command = ["twoobserve", "deep", "--learner", learner, "--map", name, "--observation",
                   observation, "--seeds", str(args.seeds), "--timesteps", str(args.timesteps),
                   "--eval-every", str(args.timesteps // 30), "--out", str(folder), "--quiet"]
        print(" ".join(command), flush=True)
        running.append((subprocess.Popen(command), folder.name))
    while running:
        running = wait_some(running)
    return 0


def wait_some(running):
    time.sleep(2)
    left = []
    for process, name in running:
        if process.poll() is None:
            left.append((process, name))
        elif process.returncode != 0:
            print(f"{name} failed with status {process.returncode}", file=sys.stderr)
    return left


def deep_row(folder: Path, optimum: int) -> dict:
    config = json.loads((folder / "config.json").read_text())
    metrics = np.load(folder / "metrics.npz")
    steps = np.asarray(config["env_steps"])
    greedy = metrics["steps"][0].astype(float)  # [S, C + 1]
    curve = greedy.mean(0)
    within = np.flatnonzero(curve <= (1 + WITHIN) * optimum)
    row = {"map": config["map"]["name"], "learner": config["learner"].upper(),
           "observation": config["observation"], "seeds": config["seeds"], "optimum": optimum,
           "env_steps": steps.tolist(), "greedy_curve": curve.tolist(),
           "arrived_curve": (~metrics["truncated"][0]).mean(0).tolist(),
           "sampled_curve": metrics["sampled_steps"][0].mean(0).tolist(),
           "reaches_at": int(steps[within[0]]) if within.size else None,
           "wall_seconds": config["wall_seconds"], "compile_seconds": config["compile_seconds"]}
    for budget in BUDGETS:
        if budget <= steps[-1] * 1.05:  # the checkpoint nearest below the budget
            k = int(np.searchsorted(steps, budget * 1.001, side="right") - 1)
            row[f"at_{budget}"] = {"env_steps": int(steps[k]), "greedy_steps": float(curve[k]),
                                   "arrived": float(row["arrived_curve"][k]),
                                   "sampled_steps": float(row["sampled_curve"][k])}
    return row


def tabular_rows(suites: list[Path]) -> tuple[list[dict], dict]:
    rows, optima = [], {}
    for suite in suites:
        summary = json.loads((suite / "suite.json").read_text())
        walls = {(j["map"], j["learner"]): j["wall_seconds"]
                 for j in json.loads((suite / "suite_run.json").read_text())["jobs"]}
        seeds = summary["protocol"]["seeds"]
        for r in summary["rows"]:
            optima[r["map"]] = r["joint_optimum"]
            if r["map"] in MAPS and r["learner"] in TABULAR and r.get("refused") is None:
                rows.append({"map": r["map"], "learner": r["learner"], "seeds": seeds,
                             "env_steps_per_seed": r["useful_steps"] // seeds,
                             "greedy_steps": r["greedy_steps"],
                             "arrived": r["greedy_arrived"], "cap": r["max_steps"],
                             "wall_seconds": walls[(r["map"], r["learner"])]})
    return rows, optima


def markdown(deep: list[dict], tabular: list[dict]) -> str:
    budget = max(r["env_steps"][-1] for r in deep)
    timesteps = min(b for b in BUDGETS if b >= budget * 0.99)
    maps = ",".join(m for m in MAPS if any(r["map"] == m for r in deep))
    lines = ["# Deep learners beside the tabular learners", "",
             f"Made by `python scripts/deep_baselines.py run --out runs/deep --timesteps "
             f"{timesteps} --maps {maps}` and `python scripts/deep_baselines.py table runs/deep "
             f"--out results`. Deep: `twoobserve deep`, 10 seeds, each learner at its defaults "
             f"(JaxMARL's names and values, docs/marl.md), episodes capped at 200 steps in "
             f"training; one run of {budget:,} environment steps a seed gives the smaller "
             f"budgets (its checkpoint nearest below each). 'greedy': the tabular protocol's greedy evaluation (10 episodes a "
             "seed, at most 1,000 steps), the slowest agent's steps, mean over seeds (1,000: "
             "some agent never arrives), and the share of episodes in which every agent "
             "arrived; 'sampled': the behaviour policy (PPO sampled, a Q-learner "
             "epsilon-greedy at its final epsilon); 'reaches': the first checkpoint at which "
             "the seeds' mean greedy steps are within 10% of the joint optimum. Tabular: the "
             "committed suites (10 seeds x 10,000 unbounded episodes), at their useful steps "
             "a seed. Wall: the run on this machine's two cores, beside the others.", "",
             "| map (optimum) | learner | greedy 0.3M | greedy 1M | greedy 3M | greedy after "
             "training | sampled, last | reaches | env steps / seed | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name in [m for m in MAPS if any(r["map"] == m for r in deep)]:
        for r in [r for r in tabular if r["map"] == name]:
            cap = "" if r["cap"] is None else f" (cap {r['cap']:,})"
            lines.append(f"| {name} | {r['learner']}{cap} | - | - | - | "
                         f"{r['greedy_steps']:.1f} ({r['arrived']:.0%}) | - | - | "
                         f"{r['env_steps_per_seed']:,} | {r['wall_seconds']:.0f} |")
        for r in [r for r in deep if r["map"] == name]:
            cells = [f"{r[f'at_{b}']['greedy_steps']:.1f} ({r[f'at_{b}']['arrived']:.0%})"
                     if f"at_{b}" in r else "-" for b in BUDGETS]
            largest = [r[f"at_{b}"] for b in BUDGETS if f"at_{b}" in r]
            sampled = largest[-1]["sampled_steps"] if largest else None
            reaches = "no" if r["reaches_at"] is None else f"{r['reaches_at']:,}"
            lines.append(f"| {name} ({r['optimum']}) | {r['learner']} ({r['observation']}) | "
                         + " | ".join(cells) + " | - | "
                         + f"{'-' if sampled is None else f'{sampled:.1f}'}"
                         f" | {reaches} | {r['env_steps'][-1]:,} | {r['wall_seconds']:.0f} |")
    return "\n".join(lines) + "\n"


def figure(deep: list[dict], tabular: list[dict], optima: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = [m for m in MAPS if any(r["map"] == m for r in deep)]
    fig, axes = plt.subplots(1, len(maps), figsize=(4.2 * len(maps), 3.8), squeeze=False)
    for ax, name in zip(axes[0], maps):
        for k, r in enumerate(r for r in deep if r["map"] == name):
            ax.plot(np.maximum(r["env_steps"], 1e3), r["greedy_curve"], color=f"C{k}",
                    label=f"{r['learner']} ({r['observation']})")
        for k, r in enumerate(r for r in tabular if r["map"] == name):
            ax.scatter(r["env_steps_per_seed"], r["greedy_steps"], marker="os^D"[k % 4],
                       color="black", label=r["learner"], zorder=3)
        ax.axhline(optima[name], color="grey", ls="--", lw=0.8, label="joint optimum")
        ax.set(xscale="log", yscale="log", title=name, xlabel="environment steps a seed",
               ylabel="greedy steps (mean over seeds)")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(args) -> int:
    root = Path(__file__).resolve().parents[1]
    tabular, optima = tabular_rows([root / "results/suite", root / "results/n_agents"])
    folders = [p for p in Path(args.runs).iterdir() if (p / "config.json").exists()]
    order = {name: k for k, name in enumerate(LEARNERS)}
    folders.sort(key=lambda p: (order.get(p.name.split("_")[0], len(order)), p.name))
    deep = [deep_row(f, optima[json.loads((f / "config.json").read_text())["map"]["name"]])
            for f in folders]
    deep.sort(key=lambda r: MAPS.index(r["map"]) if r["map"] in MAPS else len(MAPS))
    out = Path(args.out)
    md = out / "deep_baselines.md"
    text = markdown(deep, tabular)
    if md.exists() and "## Reading" in md.read_text():
        text += "\n" + md.read_text()[md.read_text().index("## Reading"):]
    md.write_text(text)
    (out / "deep_baselines.json").write_text(json.dumps({"deep": deep, "tabular": tabular},
                                                        indent=2))
    figure(deep, tabular, optima, out / "deep_baselines.png")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("run")
    p.add_argument("--out", default="runs/deep")
    p.add_argument("--timesteps", type=int, default=BUDGETS[-1])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--learners", default=",".join(LEARNERS))
    p.add_argument("--maps", default=",".join(MAPS))
    p.add_argument("--observations", default="sight")
    p = sub.add_parser("table")
    p.add_argument("runs")
    p.add_argument("--out", default="results")
    args = parser.parse_args()
    return run(args) if args.what == "run" else table(args)


if __name__ == "__main__":
    raise SystemExit(main())
