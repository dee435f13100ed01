"""`twoobserve paper`: the paper's protocol end to end, and the files a reader looks at.

Runs the paper's protocol (3 maps x 4 learners x 10 seeds x 10,000 episodes, alpha 0.05,
epsilon 0.1, gamma 0.9, GLA lam 0.01, K 1, L 5, unbounded episodes as in the paper, float64)
plus a 2observe ablation (features=onehot, danger=imminent), then writes into the output
directory:

- figure3.png / figure3.svg: steps, collisions, coordinations per episode;
- summary.md / summary.csv: last-episode statistics per map x learner (ablation included);
- state_space.md: the paper's Section 4 table from the learners' actual sizes;
- gla_distance.png: what 2observe's GLAs learned, p(coordinate) per distance;
- paper.json: the same numbers and the protocol, machine-readable;
- paper_run.json: how the run went: its command, wall and compile times, workers, versions.
  Only this file changes when the same protocol is run again, elsewhere or later.

``--quick`` runs 3 seeds x 1,000 episodes with a 5,000-step cap: the same files, fast (a
smoke test, not the paper's protocol: the cap keeps trapped lanes short).

The jobs are independent, so they run in ``workers`` processes at once (default: one
per core), the slowest kinds first; each job's results are the same as when run alone.
Each job keeps a record in ``OUT/.jobs/`` until the files are written, so the same
command run again after a crash goes on where it stopped (``protocols.common``).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path


from twoobserve_jax.analysis.gla_distance import coordination_by_distance, danger_by_distance
from twoobserve_jax.analysis.plots import figure3, gla_distance
from twoobserve_jax.analysis.statistics import greedy_summary, settle_text, summarise, window_text
from twoobserve_jax.files.outputs import check_protocol_dir, csv_text
from twoobserve_jax.learners import sizes
from twoobserve_jax.options import DEFAULT_DTYPE, PAPER_LEARNERS
from twoobserve_jax.run.memory import InsufficientMemory
from twoobserve_jax.options import QUICK as OPTION_QUICK
from twoobserve_jax.protocols.common import (finish, job_records, jsonable, protocol, run_jobs,
                                             run_record)
from twoobserve_jax.world.gridmap import PAPER_MAPS
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.facts import map_facts
from twoobserve_jax.world.tables import build_tables

OUTPUT_FILES = ("figure3.png", "figure3.svg", "summary.md", "summary.csv", "state_space.md",
                "gla_distance.png", "paper.json", "paper_run.json")
ABLATIONS = {"2observe (features=onehot)": {"features": "onehot"},
             "2observe (danger=imminent)": {"danger": "imminent"}}
QUICK = OPTION_QUICK["paper"]


def run_paper(out: str | os.PathLike, quick: bool = False, force: bool = False,
              quiet: bool = False, seeds: int | None = None, episodes: int | None = None,
              max_steps: int | None = None, maps=PAPER_MAPS,
              command: str | None = None, dtype: str = DEFAULT_DTYPE,
              workers: int | None = None, pin: bool = False, evaluation: int | None = None,
              submission: dict | None = None) -> dict:
    """Run the protocol and write the files; returns the machine-readable summary.
    ``workers`` processes (default: one per core) run the jobs, each pinned to a core;
    with one worker the jobs run in this process, pinned to its core only if ``pin``.
    ``submission`` ({"scheduler", "options", "retries"}): the jobs run as a job array on a
    scheduler instead (processes.submission)."""
    out = check_protocol_dir(out, OUTPUT_FILES, force)
    proto = protocol(QUICK, quick, seeds, episodes, max_steps, dtype, evaluation)
    start = time.perf_counter()
    configs = [(label, learner, params) for label, learner, params in JOBS_PER_MAP]
    jobs = [(map_name, label, learner, params, proto["max_steps"]) for map_name in maps
            for label, learner, params in configs]
    store = job_records(out)  # the jobs' records: a rerun after a crash goes on from them
    outcomes = run_jobs(jobs, proto, quiet, workers, pin, store, submission)
    for outcome in outcomes.values():
        if "refused" in outcome:  # every job of the paper is one of its tables' rows
            raise InsufficientMemory(outcome["message"], outcome["refused"])
    curves, rows, gla_panels, optima = {}, [], {}, {}
    for map_name in maps:
        grid = load_map(map_name)
        tables = build_tables(grid)
        optima[map_name] = map_facts(grid).joint_optimum
        curves[map_name] = {}
        gla_curves = {}
        for label, learner, params in configs:
            result = outcomes[(map_name, label)]
            metrics = result["metrics"]
            if label in PAPER_LEARNERS:
                curves[map_name][label] = metrics
            row = {"map": map_name, "learner": label,
                   **summarise(metrics, proto["tail"], proto["window"]),
                   **(greedy_summary(result["evaluation"]) if result.get("evaluation") else {}),
                   "longest_episode": int(metrics["steps"].max()),
                   "longest_lane_steps": int(metrics["steps"].sum(1).max())}
            rows.append(row)
            if learner == "2observe" and params.get("danger", "possible") == "possible":
                features = params.get("features", "distance")
                gla_curves[f"features={features}"] = coordination_by_distance(
                    result["u"], tables, features)
        gla_panels[map_name] = {**danger_by_distance(tables), "curves": gla_curves}
    wall = time.perf_counter() - start

    summary = {"protocol": proto, "maps": list(maps), "rows": rows, "joint_optima": optima,
               "state_space": {m: sizes(m) for m in maps}}
    record = run_record(command or "twoobserve paper", wall, outcomes, workers)
    finish(out, OUTPUT_FILES, _writer(curves, summary, record, gla_panels, proto), store, wall,
           quiet)
    return summary


# (label, learner, params) of every job per map; the ablation after the paper's learners.
JOBS_PER_MAP = [(learner, learner, {}) for learner in PAPER_LEARNERS] + [
    (label, "2observe", params) for label, params in ABLATIONS.items()]


def _summary_markdown(summary: dict) -> str:
    proto = summary["protocol"]
    lines = ["# Reproduction summary",
             "",
             f"Protocol: {proto['seeds']} seeds x {proto['episodes']:,} episodes per map and "
             f"learner, {_cap_text(proto['max_steps'])}, {proto['dtype']} arithmetic; "
             f"per seed, the mean over the last {proto['tail']} episodes; over seeds, the "
             f"interquartile mean (IQM) with its 95% stratified bootstrap interval in brackets "
             f"(2,000 resamples, fixed seed), then the mean and the min-max. 'settles' is the "
             f"episode from which the IQM of the seeds' steps ({window_text(proto['window'])}) "
             f"stays within 10% of its final value ('no': never). How the run went (its "
             f"command, wall and compile times, workers and versions): paper_run.json.",
             "",
             "| map | learner | steps | collisions | coordinations | settles | truncated | "
             "useful steps | longest episode |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        def cell(name):
            return (f"**{r[name + '_iqm']:.2f}** [{r[name + '_iqm_low']:.2f}, "
                    f"{r[name + '_iqm_high']:.2f}]; {r[name]:.2f} ({r[name + '_min']:.2f}-"
                    f"{r[name + '_max']:.2f})")
        lines.append(f"| {r['map']} | {r['learner']} | {cell('steps')} | {cell('collisions')} | "
                     f"{cell('coordinations')} | {settle_text(r['settle_episode'])} | "
                     f"{100 * r['truncated_fraction']:.2f}% | {r['useful_steps']:,} | "
                     f"{r.get('longest_episode', 0):,} |")
    lines += ["", "Joint optima (breadth-first search): " + ", ".join(
        f"{m} {v}" for m, v in summary["joint_optima"].items()), ""]
    return "\n".join(lines)


def _cap_text(max_steps) -> str:
    return ("unbounded episodes (no step cap, as in the paper)" if max_steps is None
            else f"step cap {max_steps:,}")


def _state_space_markdown(summary: dict) -> str:
    lines = ["# State-action space per learner (paper, Section 4)", "",
             "Learned values per learner, computed from the learners' table shapes on each map "
             "(F free cells; per agent where the learner keeps one table per agent).", "",
             "| map | F | il (per agent) | js (per agent) | mmdp | 2observe (per agent: Q + GLA) |",
             "|---|---|---|---|---|---|"]
    for name, table in summary["state_space"].items():
        f = load_map(name).n_free
        lines.append(f"| {name} | {f} | {table['il']['total'] // 2} ({f} x 4) | "
                     f"{table['js']['total'] // 2} ({f}^2 x 4) | {table['mmdp']['total']} "
                     f"({f}^2 x 16) | {table['2observe']['q'] // 2} + "
                     f"{table['2observe']['gla'] // 2} ({f} x 4 + 2 x 2) |")
    return "\n".join(lines) + "\n"


def _writer(curves, summary, record, gla_panels, proto):
    """What writes every file into a directory (``common.finish``'s ``write``)."""
    def write(tmp: Path) -> None:
        figure3(curves, summary["joint_optima"], proto["window"], proto["seeds"],
                proto["episodes"], [tmp / "figure3.png", tmp / "figure3.svg"])
        gla_distance(gla_panels, [tmp / "gla_distance.png"])
        (tmp / "summary.md").write_text(_summary_markdown(summary))
        (tmp / "summary.csv").write_text(csv_text(summary["rows"]))
        (tmp / "state_space.md").write_text(_state_space_markdown(summary))
        (tmp / "paper.json").write_text(json.dumps(summary, indent=2, default=jsonable))
        (tmp / "paper_run.json").write_text(json.dumps(record, indent=2, default=jsonable))
    return write

