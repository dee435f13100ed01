"""`twoobserve suite`: every learner on every bundled map, one table and one figure.

The three maps of the paper, the five floor plans of the sparse-interaction benchmark
(Melo & Veloso 2009; docs/rules.md, "Maps") and the three maps with three and four agents,
each with every learner and the onehot-feature 2observe, on the paper's protocol and defaults
(10 seeds x 10,000 episodes, unbounded episodes, float64); ``maps`` chooses some of them. A
job that would not fit in memory (js and mmdp on four agents) is not run: its row says
"refused" with the estimate's figure. Writes into the output directory:

- suite.md / suite.csv / suite.json: per map and learner, over the last episodes of each
  seed, steps, collisions and coordinations (IQM over seeds with its 95% bootstrap
  interval), the settle episode, the step cap used, useful steps and the longest episode;
- suite_run.json: how the run went: its command, each job's wall and compile time, the
  workers and the versions (the only file that changes when the suite is run again);
- suite.png: the maps as columns, steps / collisions / coordinations as rows (Figure 3's
  layout).

``caps`` sets a step cap per map, or per map and job, where the paper's unbounded
protocol does not finish in reasonable time; the table says which cap each job ran with.
Each job keeps a record in ``OUT/.jobs/`` until the files are written, so the same
command run again after a crash (or with a cap changed for one map) goes on where it stopped
(``protocols.common``). ``--quick``: 2 seeds x
300 episodes, cap 2,000: the same files, fast (a smoke test).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from twoobserve_jax.analysis.plots import LEARNER_STYLE, comparison_figure
from twoobserve_jax.analysis.statistics import (STATISTIC_TEXT, greedy_summary, greedy_text,
                                                settle_text, summarise, window_text)
from twoobserve_jax.files.outputs import check_protocol_dir, csv_text
from twoobserve_jax.learners import LEARNERS
from twoobserve_jax.options import (DEFAULT_DTYPE, EVAL_STEP_CAP, PILOT_CAP, PILOT_SECONDS,
                                    ConfigError)
from twoobserve_jax.options import QUICK as OPTION_QUICK
from twoobserve_jax.protocols.common import (finish, finished_pilot, job_records, jsonable,
                                             protocol, run_jobs, run_record)
from twoobserve_jax.run.config import check_time_budget, is_integer
from twoobserve_jax.world.gridmap import BUNDLED_MAPS
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.facts import map_facts

OUTPUT_FILES = ("suite.md", "suite.csv", "suite.json", "suite_run.json", "pilots.json",
                "suite.png")
ONEHOT = "2observe (features=onehot)"
JOBS_PER_MAP = [(learner, learner, {}) for learner in LEARNERS] + [
    (ONEHOT, "2observe", {"features": "onehot"})]
QUICK = OPTION_QUICK["suite"]
STYLES = {**LEARNER_STYLE, ONEHOT: ("tab:purple", "2observe (onehot)", "--")}


# How --cap names a job: its learner, or 'onehot' for the onehot-feature 2observe.
CAP_NAMES = {**{learner: learner for learner in LEARNERS}, "onehot": ONEHOT}


def parse_caps(items) -> dict[str, int]:
    """{'map' or 'map:label': cap} from ["mit=100000", "cmu:il=50000", ...] (a job's own
    cap wins over its map's); a ConfigError names a bad item."""
    caps = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        map_name, colon, program = name.partition(":")
        if not sep or map_name not in BUNDLED_MAPS or (colon and program not in CAP_NAMES):
            raise ConfigError(f"--cap {item!r}: expected MAP=STEPS or MAP:LEARNER=STEPS with MAP "
                              f"one of {', '.join(BUNDLED_MAPS)} and LEARNER one of "
                              f"{', '.join(CAP_NAMES)}")
        if colon:
            name = f"{map_name}:{CAP_NAMES[program]}"
        try:
            caps[name] = int(value)
        except ValueError:
            raise ConfigError(f"--cap {item!r}: {value!r} is not a whole number") from None
        if caps[name] < 1:
            raise ConfigError(f"--cap {item!r}: a cap is at least 1 step")
    return caps


def check_maps(maps) -> tuple[str, ...]:
    """The suite's maps, bundled names in their own order; a ConfigError names a bad one."""
    maps = tuple(maps)
    unknown = [m for m in maps if m not in BUNDLED_MAPS]
    if unknown or not maps or len(set(maps)) != len(maps):
        raise ConfigError(f"--maps {','.join(maps)!r}: give distinct bundled maps, one or more "
                          f"of {', '.join(BUNDLED_MAPS)}")
    return maps


def run_suite(out: str | os.PathLike, quick: bool = False, force: bool = False,
              quiet: bool = False, seeds: int | None = None, episodes: int | None = None,
              max_steps: int | None = None, caps: dict[str, int] | None = None,
              maps=BUNDLED_MAPS, dtype: str = DEFAULT_DTYPE, workers: int | None = None,
              pin: bool = False, command: str | None = None,
              evaluation: int | None = None, submission: dict | None = None,
              pilot: float | None = PILOT_SECONDS, pilot_cap: int = PILOT_CAP) -> dict:
    """Run every program and write the files; returns the machine-readable summary.
    ``submission``: as run_paper's, the jobs as a job array on a scheduler. ``pilot``: the
    seconds each program without a cap runs unbounded first (None or inf: to its end);
    ``pilot_cap``: the cap of a program whose pilot did not finish."""
    maps = check_maps(maps)
    budget, pilot_cap = check_pilot(pilot, pilot_cap)
    out = check_protocol_dir(out, OUTPUT_FILES, force)
    proto = protocol(QUICK, quick, seeds, episodes, max_steps, dtype, evaluation)
    caps = dict(caps or {})
    unknown = {key.partition(":")[0] for key in caps} - set(maps)
    if unknown:
        raise ConfigError(f"caps for maps the suite does not run: {', '.join(sorted(unknown))}")

    def cap_of(name, label):
        return caps.get(f"{name}:{label}", caps.get(name, proto["max_steps"]))

    start = time.perf_counter()
    jobs = [(name, label, learner, params, cap_of(name, label))
            for name in maps for label, learner, params in JOBS_PER_MAP]
    store = job_records(out)  # the jobs' records: a rerun after a crash goes on from them
    outcomes = run_jobs(jobs, proto, quiet, workers, pin, store, submission, budget)
    refused = {key: o["refused"] for key, o in outcomes.items() if "refused" in o}
    pilots = {key: o["pilot"] if not o["finished"] else finished_pilot(o)
              for key, o in outcomes.items() if budget is not None
              and cap_of(*key) is None and key not in refused}
    stopped = {key: o["record"] for key, o in outcomes.items() if not o["finished"]}
    capped = [(*j[:4], pilot_cap) for j in jobs if (j[0], j[1]) in stopped]
    outcomes.update(run_jobs(capped, proto, quiet, workers, pin, store, submission))
    used = {(j[0], j[1]): j[4] for j in [*jobs, *capped]}
    rows, curves, optima = [], {}, {}
    for name in maps:
        grid = load_map(name)
        optima[name] = map_facts(grid).joint_optimum
        curves[name] = {}
        for label, learner, params in JOBS_PER_MAP:
            head = {"map": name, "cells": grid.n_free, "agents": grid.n_agents,
                    "learner": label, "joint_optimum": optima[name],
                    "max_steps": used.get((name, label), cap_of(name, label)),
                    "cap_from": cap_origin((name, label), caps, proto, stopped),
                    "refused": None}
            if (name, label) in refused:
                rows.append({**head, "refused": refused[(name, label)]})
                continue
            result = outcomes[(name, label)]
            metrics = result["metrics"]
            curves[name][label] = metrics
            rows.append({**head,
                         **summarise(metrics, proto["tail"], proto["window"]),
                         **(greedy_summary(result["evaluation"]) if result.get("evaluation")
                            else {}),
                         "longest_episode": int(metrics["steps"].max())})
    wall = time.perf_counter() - start
    summary = {"protocol": proto, "caps": caps, "pilot_seconds": budget,
               "pilot_cap": pilot_cap, "maps": list(maps), "rows": rows,
               "joint_optima": optima}
    record = run_record(command or "twoobserve suite", wall, outcomes, workers)
    finish(out, OUTPUT_FILES,
           _writer(summary, record, pilot_file(pilots, used, budget, pilot_cap), curves),
           store, wall, quiet, keep=stopped.values())
    return summary


def check_pilot(pilot, pilot_cap) -> tuple[float | None, int]:
    """(the pilot's seconds, None for no limit; the cap after a pilot), or a ConfigError
    naming --pilot or --pilot-cap."""
    try:
        budget = check_time_budget(pilot)
    except ConfigError:
        raise ConfigError(f"--pilot {pilot}: a pilot's seconds are a number > 0 (inf: every "
                          f"program unbounded to its end)") from None
    if not is_integer(pilot_cap) or int(pilot_cap) < 1:
        raise ConfigError(f"--pilot-cap {pilot_cap}: the cap after a pilot is a whole number "
                          f"of steps >= 1")
    return budget, int(pilot_cap)


def cap_origin(key, caps: dict, proto: dict, stopped: dict) -> str | None:
    """Where a program's cap comes from: 'pilot' (its pilot did not finish), 'cap' (--cap),
    'protocol' (--max-steps or --quick), None (unbounded)."""
    if key in stopped:
        return "pilot"
    if f"{key[0]}:{key[1]}" in caps or key[0] in caps:
        return "cap"
    return None if proto["max_steps"] is None else "protocol"


def pilot_file(pilots: dict, used: dict, budget, pilot_cap: int) -> dict:
    """The contents of pilots.json: each piloted program's figures and what the suite then
    ran."""
    return {"pilot_seconds": budget, "pilot_cap": pilot_cap,
            "programs": [{"map": key[0], "learner": key[1], **figures,
                          "suite_cap": used[key]} for key, figures in pilots.items()]}


def _writer(summary: dict, record: dict, pilots: dict, curves: dict):
    """What writes every file into a directory (``common.finish``'s ``write``)."""
    proto, optima = summary["protocol"], summary["joint_optima"]

    def write(tmp: Path) -> None:
        (tmp / "suite.md").write_text(markdown(summary))
        (tmp / "suite.csv").write_text(csv_text(summary["rows"]))
        (tmp / "suite.json").write_text(json.dumps(summary, indent=2, default=jsonable))
        (tmp / "suite_run.json").write_text(json.dumps(record, indent=2, default=jsonable))
        (tmp / "pilots.json").write_text(json.dumps(pilots, indent=2, default=jsonable))
        comparison_figure(curves, STYLES, proto["window"],
                          f"twoobserve suite: {proto['seeds']} seeds x {proto['episodes']:,} "
                          f"episodes per map; {window_text(proto['window'])}; "
                          f"{STATISTIC_TEXT['iqm']}", [tmp / "suite.png"], optima=optima,
                          height=9.0, log_episodes=True, column_width=3.6)
    return write


def maps_text(maps) -> str:
    return "every bundled map" if tuple(maps) == BUNDLED_MAPS else ", ".join(maps)


def pilot_text(summary: dict) -> str:
    """What the pilots were, for the table's caption ('' without pilots)."""
    seconds = summary.get("pilot_seconds")
    if seconds is None or not any(r.get("cap_from") == "pilot" or r["max_steps"] is None
                                  for r in summary["rows"]):
        return ""
    return (f" Each program without a cap first ran unbounded as a pilot of {seconds:g} s "
            f"of its own running; one whose pilot did not finish ran again with a "
            f"{summary['pilot_cap']:,}-step cap ('(pilot)' in column 'cap'), and its trapped "
            f"seeds stay trapped for the rest of the run. Each pilot's figures (episodes "
            f"done, lanes still running, the longest episode, steps a second): pilots.json.")


def cap_text(row: dict) -> str:
    """A row's cap: 'none', the cap, or the cap and '(pilot)' where a pilot set it."""
    if row["max_steps"] is None:
        return "none"
    return f"{row['max_steps']:,}" + (" (pilot)" if row.get("cap_from") == "pilot" else "")


def markdown(summary: dict) -> str:
    proto = summary["protocol"]
    cap = ("unbounded episodes" if proto["max_steps"] is None
           else f"a {proto['max_steps']:,}-step cap")
    caps = summary["caps"]
    lines = ["# The sparse-interaction suite", "",
             f"Every learner on {maps_text(summary['maps'])}: {proto['seeds']} seeds x "
             f"{proto['episodes']:,} episodes, {cap}"
             + (" except " + ", ".join(f"{m} (cap {c:,})" for m, c in caps.items())
                + " (column 'cap')" if caps else "")
             + f", {proto['dtype']}. Per seed the mean over the last {proto['tail']} episodes; "
             f"over seeds the interquartile mean with its 95% stratified bootstrap interval. "
             f"'settles': the episode from which the IQM of the seeds' steps "
             f"({window_text(proto['window'])}) stays within 10% of its final value ('no': "
             f"never). How the run went (its command, times, workers and versions): "
             f"suite_run.json."
             + pilot_text(summary)
             + (f" Greedy: {proto['evaluation']} evaluation episodes per seed after training "
                f"(epsilon 0, nothing learns, at most {EVAL_STEP_CAP:,} steps each); 'greedy "
                f"own steps' is the mean over agents of their own steps to the goal (the cap "
                f"for an agent that never arrives), mean over seeds [95% bootstrap interval], "
                f"with the share of episodes in which every agent arrived; 'greedy "
                f"collisions' per episode." if proto.get("evaluation") else "")
             + (" 'refused: N GB': the job was not run, its memory estimate (N) exceeds the "
                "memory available." if any(r["refused"] for r in summary["rows"]) else ""), "",
             "| map | cells | agents | learner | cap | steps (optimum) | collisions | "
             "coordinations | greedy own steps (arrived) | greedy collisions | settles | "
             "useful steps | longest episode |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        if r["refused"]:
            lines.append(f"| {r['map']} | {r['cells']} | {r['agents']} | {r['learner']} | - | "
                         f"refused: {r['refused']} ({r['joint_optimum']}) |"
                         + " - |" * 7)
            continue

        def cell(name):
            return (f"{r[name + '_iqm']:.2f} [{r[name + '_iqm_low']:.2f}, "
                    f"{r[name + '_iqm_high']:.2f}]")
        lines.append(f"| {r['map']} | {r['cells']} | {r['agents']} | {r['learner']} | "
                     f"{cap_text(r)} | "
                     f"{cell('steps')} ({r['joint_optimum']}) | {cell('collisions')} | "
                     f"{cell('coordinations')} | "
                     f"{greedy_text(r) if 'greedy_arrived' in r else '-'} | "
                     f"{format(r['greedy_collisions'], '.2f') if 'greedy_arrived' in r else '-'}"
                     f" | {settle_text(r['settle_episode'])} | "
                     f"{r['useful_steps']:,} | {r['longest_episode']:,} |")
    return "\n".join(lines) + "\n"
