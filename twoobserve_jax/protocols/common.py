"""What ``twoobserve paper`` and ``twoobserve suite`` share: the protocol's counts, its jobs
run in worker processes, and the record of each job that lets the same command, run again
after a crash, go on where it stopped.

A job is one experiment of a protocol: ``(map, label, learner, params, step cap)``, one
seed-averaged row of its table. Its record is a directory
``OUT/.jobs/<map>-<learner>-<digest of job and protocol>/``: while the job runs, a run
checkpoint (``files.checkpoint``, saved every minute); once it has finished, also
``outcome.pkl``. So a record is a half-finished run (resumed) or a finished job (reused), and
the two commands share the jobs they have in common. The records are removed once the output
files are written, except an unfinished pilot's (the suite's ``--pilot``): a job without a cap
that stopped when its seconds were spent keeps its checkpoint, and the next pilot of it, with
more seconds, goes on from there.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np

from twoobserve_jax.files.outputs import replace_files, write_atomically
from twoobserve_jax.files.results import versions
from twoobserve_jax.options import (DEFAULT_DTYPE, DEFAULT_EPISODES, DEFAULT_EVALUATION_EPISODES,
                                    DEFAULT_SEEDS, DEFAULT_TAIL, DEFAULT_WINDOW)
from twoobserve_jax.run.config import check_counts, check_dtype, check_evaluation

FULL = {"seeds": DEFAULT_SEEDS, "episodes": DEFAULT_EPISODES, "max_steps": None,
        "window": DEFAULT_WINDOW, "tail": DEFAULT_TAIL,
        "evaluation": DEFAULT_EVALUATION_EPISODES}
# Which jobs tend to run longest (trapped lanes): started first so that the workers
# finish together.
SLOW_FIRST = ("il", "2observe (danger=imminent)")


def protocol(quick_defaults: dict, quick: bool, seeds: int | None = None,
             episodes: int | None = None, max_steps: int | None = None,
             dtype: str = DEFAULT_DTYPE, evaluation: int | None = None) -> dict:
    """FULL or ``quick_defaults``, with the given overrides (tail and window shrink with a
    short run), its dtype and counts checked before anything compiles."""
    check_dtype(dtype)
    chosen = {"evaluation": FULL["evaluation"], **(quick_defaults if quick else FULL),
              "dtype": dtype}
    if max_steps is not None:
        chosen["max_steps"] = max_steps
    if seeds is not None:
        chosen["seeds"] = seeds
    if episodes is not None:
        chosen["episodes"] = episodes
        chosen["tail"] = min(chosen["tail"], max(1, episodes // 5))
        chosen["window"] = min(chosen["window"], max(1, episodes // 10))
    if evaluation is not None:
        chosen["evaluation"] = check_evaluation(evaluation)
    check_counts(range(chosen["seeds"]), chosen["episodes"], chosen["max_steps"])
    return chosen


def job_workers(workers: int | None) -> int:
    """Jobs run at once: ``workers``, default one per core."""
    from twoobserve_jax.processes import cores
    return max(1, int(workers if workers is not None else cores.count()))


def run_job(job, proto: dict, quiet: bool, lines: bool, store: str,
            pilot: float | None = None) -> dict:
    """One job of the protocol, as plain arrays, through its record in ``store``.
    ``lines``: progress as whole lines (workers share the terminal). ``pilot``: the seconds
    an unbounded job may run (``run_experiment``'s ``time_budget``); one that does not finish
    in them returns ``{"finished": False, "pilot": its figures, "record": its directory}``
    and keeps its record, so that a longer pilot goes on from where it stopped. A job that
    does not fit in memory returns ``{"refused": the figure it needs, "message": why}``: the
    estimate its own run makes, before anything compiles, is the only one."""
    from twoobserve_jax.api import Checkpointing, TimeBudgetSpent, run_experiment
    from twoobserve_jax.run.memory import InsufficientMemory
    from twoobserve_jax.run.progress import ProgressPrinter

    map_name, label, learner, params, cap = job
    key = hashlib.sha256(json.dumps([job, proto], sort_keys=True, default=str).encode())
    record = Path(store) / f"{map_name}-{learner}-{key.hexdigest()[:16]}"
    outcome_path = record / "outcome.pkl"
    if outcome_path.exists():
        with open(outcome_path, "rb") as handle:
            return {"finished": True, **pickle.load(handle), "reused": True}
    printer = None if quiet else ProgressPrinter(f"{map_name} {label}",
                                                 tty=False if lines else None)
    record.parent.mkdir(parents=True, exist_ok=True)
    checkpoint = Checkpointing(record, resume=(record / "identity.json").exists())
    try:
        result = run_experiment(map_name, learner, seeds=proto["seeds"],
                                episodes=proto["episodes"], params=params, max_steps=cap,
                                dtype=proto["dtype"], save_tables=learner == "2observe",
                                progress=printer, checkpoint=checkpoint,
                                evaluation_episodes=proto["evaluation"],
                                time_budget=pilot if cap is None else None)
    except TimeBudgetSpent as spent:
        return {"finished": False, "record": str(record), "pilot": stopped_pilot(spent)}
    except InsufficientMemory as refusal:
        return {"finished": True, "refused": refusal.needed, "message": str(refusal)}
    outcome = {"finished": True,
               "metrics": {k: np.array(v[0]) for k, v in result.metrics.items()},
               "evaluation": (None if result.evaluation is None
                              else {k: np.array(v[0]) for k, v in result.evaluation.items()}),
               "u": result.learned["u"][0] if learner == "2observe" else None,
               "wall_seconds": result.wall_seconds, "compile_seconds": result.compile_seconds,
               "useful_steps": result.useful_steps,
               "executed_lane_steps": result.executed_lane_steps,
               "utilisation": result.utilisation}
    write_atomically(outcome_path, lambda handle: pickle.dump(outcome, handle))
    return outcome


def stopped_pilot(spent) -> dict:
    """A pilot's figures where its budget ran out (``run.host.TimeBudgetSpent``)."""
    progress = spent.progress
    return {"finished": False, "seconds": progress.elapsed,
            "episodes_done": progress.episodes_done, "episodes_total": progress.episodes_total,
            "lanes_running": progress.live_lanes,
            "longest_episode": max(spent.longest_ended, progress.longest_episode),
            "lane_steps_per_second": progress.executed_lane_steps / max(progress.elapsed, 1e-9)}


def finished_pilot(outcome: dict) -> dict:
    """A finished unbounded job's figures, as a pilot's."""
    seconds = outcome["wall_seconds"] - outcome["compile_seconds"]
    steps = outcome["metrics"]["steps"]
    return {"finished": True, "seconds": seconds, "episodes_done": int(steps.size),
            "episodes_total": int(steps.size), "lanes_running": 0,
            "longest_episode": int(steps.max()),
            "lane_steps_per_second": outcome["executed_lane_steps"] / max(seconds, 1e-9)}


def run_packed_job(packed: tuple) -> dict:
    """run_job(*packed): one argument, as a job array passes it."""
    return run_job(*packed)


def run_jobs(jobs, proto: dict, quiet: bool, workers: int | None, pin: bool,
             store: Path, submission: dict | None = None, pilot: float | None = None) -> dict:
    """{(map, label): run_job(...)} for every job, ``workers`` at a time, each worker
    pinned to a core of its own; or, with ``submission`` ({"scheduler", "options",
    "retries"}), as one job array on that scheduler (processes.submission). ``pilot``: the
    seconds each job without a cap may run (``run_job``)."""
    from twoobserve_jax.processes import cores
    from twoobserve_jax.processes.pool import WorkerPool

    if submission is not None and jobs:
        from twoobserve_jax.processes.submission import run_array

        packed = [(j, proto, True, True, str(store), pilot) for j in jobs]
        say = (lambda line: None) if quiet else (lambda line: print(line, file=sys.stderr))
        results = run_array(submission["scheduler"], submission["options"],
                            submission["retries"], run_packed_job, packed,
                            store / "submitit", "job", say)
        return {(j[0], j[1]): r for j, r in zip(jobs, results)}
    workers = min(job_workers(workers), len(jobs))
    if workers == 1:
        if pin:
            cores.pin()
        return {(j[0], j[1]): run_job(j, proto, quiet, False, str(store), pilot) for j in jobs}
    ordered = sorted(jobs, key=lambda j: j[1] not in SLOW_FIRST)
    results = WorkerPool(workers).run(run_job, [(j, proto, quiet, True, str(store), pilot)
                                                    for j in ordered])
    return {(j[0], j[1]): r for j, r in zip(ordered, results)}


# What a job's outcome says of how it ran rather than of what it learned. These go into the
# run record, apart from the metrics, so that a reproduced result's files are unchanged.
RUN_KEYS = ("wall_seconds", "compile_seconds", "utilisation", "executed_lane_steps")


def run_record(command: str, wall: float, outcomes: dict, workers: int | None) -> dict:
    """How a protocol ran, the contents of its ``*_run.json``: the command, the wall time,
    the worker count, each job's times and the versions. ``outcomes``: run_jobs's result
    (a job refused for its memory ran nothing and is left out)."""
    outcomes = {key: o for key, o in outcomes.items() if "refused" not in o}
    return {"command": command, "wall_seconds": wall, "workers": job_workers(workers),
            "reused_jobs": sum(bool(o.get("reused")) for o in outcomes.values()),
            "jobs_wall_seconds": sum(o["wall_seconds"] for o in outcomes.values()),
            "compile_seconds": sum(o["compile_seconds"] for o in outcomes.values()),
            "jobs": [{"map": map_name, "learner": label, **{k: o[k] for k in RUN_KEYS}}
                     for (map_name, label), o in outcomes.items()],
            "versions": versions()}


def finish(out: Path, names, write, store: Path, wall: float, quiet: bool, keep=()) -> None:
    """A protocol's ending: its files ``names`` written by ``write(tmp)`` and moved into
    ``out`` together (``files.outputs.replace_files``), then the job records removed (all
    but ``keep``), then a line saying so."""
    replace_files(out, names, write)
    remove_records(store, keep)
    if not quiet:
        print(f"wrote {', '.join(names)} to {out} in {wall:.1f}s", flush=True)


def job_records(out: Path) -> Path:
    """The folder of a protocol's job records, ``OUT/.jobs`` (a folder of the name that older
    versions used, ``OUT/.programs``, is taken over: its records go on)."""
    store, older = Path(out) / ".jobs", Path(out) / ".programs"
    if older.is_dir() and not store.exists():
        older.rename(store)
    return store


def remove_records(store: Path, keep=()) -> None:
    """Remove the jobs' records, all but the directories ``keep`` (unfinished pilots)."""
    keep = {Path(path).resolve() for path in keep}
    if not keep:
        shutil.rmtree(store, ignore_errors=True)
        return
    for path in Path(store).iterdir() if Path(store).is_dir() else ():
        if path.resolve() in keep:
            continue
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink()


def jsonable(value):
    """``json.dumps``'s default for NumPy values."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value))
