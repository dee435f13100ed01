#!/usr/bin/env python
"""results/deep_baselines.md and .json: IPPO on tunnel_to_goal, two_robot and isr beside the
tabular learners.

    python scripts/deep_baselines.py [--timesteps 500000] [--out results]

For each map and observation (own, sight, joint): 10 seeds of IPPO (twoobserve_jax.marl.ippo,
its defaults: 16 environments x 128 steps a rollout, episodes capped at 200 steps), trained
together in one compiled program (vmapped over the seeds), then evaluated on the tabular
learners' greedy protocol (10 episodes per seed, at most 1,000 steps: the slowest agent's
steps, the agents' mean own steps, collisions, share of episodes in which every agent
arrived), greedy (argmax) and with the trained stochastic policy sampled. The tabular rows (il,
js, 2observe, cq) are read from results/suite/ (suite.json, and suite_run.json for the wall
times), the committed suite run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

MAPS = ("tunnel_to_goal", "two_robot", "isr")
TABULAR = ("il", "js", "2observe", "cq")


def train_and_evaluate(name: str, observation: str, timesteps: int, seeds: int) -> dict:
    import jax

    from twoobserve_jax.marl.ippo import configure, make_train
    from twoobserve_jax.marl.learners import evaluate

    config = configure({"ENV_NAME": name, "ENV_KWARGS": {"observation": observation},
                        "TOTAL_TIMESTEPS": timesteps, "TEST_INTERVAL": 0})
    begin = time.perf_counter()
    out = jax.jit(jax.vmap(make_train(config)))(jax.random.split(jax.random.PRNGKey(0), seeds))
    jax.block_until_ready(out)
    wall = time.perf_counter() - begin
    returns = np.asarray(out["metrics"]["returns"])
    row = {"map": name, "learner": f"IPPO ({observation})", "seeds": seeds,
           "env_steps_per_seed": config["NUM_UPDATES"] * config["NUM_STEPS"] * config["NUM_ENVS"],
           "wall_seconds": wall, "first_returns": float(returns[:, :5].mean()),
           "last_returns": float(returns[:, -5:].mean())}
    evaluation = jax.tree.map(np.asarray, evaluate("ippo", config, out["runner_state"][0].params,
                                                   key=jax.random.PRNGKey(7)))
    for kind, ev in evaluation.items():
        row.update({f"{kind}_steps": float(ev["steps"].mean()),
                    f"{kind}_own_steps": float(ev["own_steps"].mean()),
                    f"{kind}_collisions": float(ev["collisions"].mean()),
                    f"{kind}_arrived": float(ev["arrived"].mean())})
    return row


def in_subprocess(name: str, observation: str, args) -> dict:
    """One map and observation in a process of its own, given ``args.timeout`` seconds: a
    run that does not finish by then is recorded as such."""
    command = [sys.executable, __file__, "--_one", name, observation, "--timesteps",
               str(args.timesteps), "--seeds", str(args.seeds)]
    begin = time.perf_counter()
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"map": name, "learner": f"IPPO ({observation})", "seeds": args.seeds,
                "unfinished": f"did not finish in {args.timeout} s",
                "wall_seconds": time.perf_counter() - begin}
    if done.returncode != 0:
        raise RuntimeError(f"{name} {observation} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def tabular_rows(suite: Path) -> list[dict]:
    """The tabular learners' rows of a suite output folder, with each job's wall time."""
    summary = json.loads((suite / "suite.json").read_text())
    walls = {(j["map"], j["learner"]): j["wall_seconds"]
             for j in json.loads((suite / "suite_run.json").read_text())["jobs"]}
    rows = []
    for r in summary["rows"]:
        if r["map"] in MAPS and r["learner"] in TABULAR:
            rows.append({"map": r["map"], "learner": r["learner"],
                         "seeds": summary["protocol"]["seeds"],
                         "env_steps_per_seed": r["useful_steps"] // summary["protocol"]["seeds"],
                         "wall_seconds": walls[(r["map"], r["learner"])],
                         "greedy_steps": r["greedy_steps"],
                         "greedy_own_steps": r["greedy_own_steps"],
                         "greedy_collisions": r["greedy_collisions"],
                         "greedy_arrived": r["greedy_arrived"], "optimum": r["joint_optimum"]})
    return rows


def markdown(rows: list[dict], timesteps: int) -> str:
    budgets = sorted({r["env_steps_per_seed"] for r in rows
                      if r["learner"].startswith("IPPO") and "env_steps_per_seed" in r})
    budget = " or ".join(f"{b:,}" for b in budgets) or "no"
    lines = ["# A deep baseline beside the tabular learners", "",
             f"Made by `python scripts/deep_baselines.py --timesteps {timesteps}`. IPPO: 10 "
             f"seeds, {budget} environment steps each (the whole rollouts that fit in "
             f"{timesteps:,}: 16 environments x 128 steps a rollout, episodes capped at 200 "
             "steps), the three observations; evaluated on the "
             "tabular learners' protocol: 10 episodes per seed, at most 1,000 steps, greedy "
             "(argmax) and with the trained policy sampled. Tabular rows: the committed suite "
             "(`results/suite/`, 10 seeds x 10,000 unbounded episodes, their greedy "
             "evaluation). 'steps': the slowest agent's, mean over seeds and episodes (1,000: "
             "some agent never arrives); 'own': the agents' mean own steps; 'arrived': the "
             "share of episodes in which every agent arrived. Environment steps: per seed "
             "(tabular: the useful steps of training); wall: the whole job on this machine's "
             "two cores.", "",
             "| map | learner | greedy steps | own | collisions | arrived | sampled steps | "
             "sampled arrived | env steps / seed | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "unfinished" in r:
            lines.append(f"| {r['map']} | {r['learner']} | {r['unfinished']} |" + " - |" * 7)
            continue
        sampled = (f"{r['sampled_steps']:.1f} | {r['sampled_arrived']:.0%}"
                   if "sampled_steps" in r else "- | -")
        lines.append(f"| {r['map']} | {r['learner']} | {r['greedy_steps']:.1f} | "
                     f"{r['greedy_own_steps']:.1f} | {r['greedy_collisions']:.2f} | "
                     f"{r['greedy_arrived']:.0%} | {sampled} | {r['env_steps_per_seed']:,} | "
                     f"{r['wall_seconds']:.0f} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=500_000)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default="results")
    parser.add_argument("--timeout", type=int, default=400,
                        help="seconds for one map and observation's training and evaluation")
    parser.add_argument("--_one", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._one:
        print(json.dumps(train_and_evaluate(*args._one, args.timesteps, args.seeds)))
        return 0
    root = Path(__file__).resolve().parents[1]
    rows = []
    for name in MAPS:
        rows += [r for r in tabular_rows(root / "results/suite") if r["map"] == name]
        for observation in ("own", "sight", "joint"):
            rows.append(in_subprocess(name, observation, args))
            print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    text = markdown(rows, args.timesteps)
    md = out / "deep_baselines.md"
    if md.exists() and "## Reading" in md.read_text():
        text += "\n" + md.read_text()[md.read_text().index("## Reading"):]
    md.write_text(text)
    (out / "deep_baselines.json").write_text(json.dumps({"rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
