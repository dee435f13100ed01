"""An experiment split over worker processes, one shard each, joined into the one-process
result bit for bit.

Shard 0 runs in the calling process (pinned to core 0 meanwhile), the others in the pool's
workers (cores 1, 2, ...). Every shard writes its lanes' metrics straight into one shared
file (a temporary one, or the checkpoint's ``metrics.npy``), so nothing large travels back;
the evaluations and learned state come back with each shard's result and are joined by the
one merge (``shards.merge_lanes``). A worker whose lanes have all finished takes half a busy
worker's live lanes (``processes.handoff``; not under a checkpoint, whose state is each
shard's own). The shards' processes share a temporary run directory for their compile claims
and hand-offs; it is removed on every way out, and a directory left by a run whose process no
longer exists (SIGKILL) is removed by the next split run.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from twoobserve_jax import shards
from twoobserve_jax.files.sink import new_sink, open_sink
from twoobserve_jax.processes.claims import CompileClaims
from twoobserve_jax.processes.handoff import LaneHandoff, SharingRunner
from twoobserve_jax.processes.pool import WorkerPool
from twoobserve_jax.run.execution import ExperimentResult, metrics_by_name, run_lanes
from twoobserve_jax.run.experiment import Experiment

RUN_PREFIX = "twoobserve-run-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale_runs(root: str | None = None) -> None:
    """Remove the run directories of processes that no longer exist."""
    root = Path(root or tempfile.gettempdir())
    for path in root.glob(f"{RUN_PREFIX}*"):
        match = re.match(rf"{RUN_PREFIX}(\d+)-", path.name)
        if match and not _alive(int(match.group(1))):
            shutil.rmtree(path, ignore_errors=True)


def run_shard(experiment: Experiment, shard: tuple[int, int], show_progress: bool,
              metrics_path: str, run_dir: str, checkpoint=None,
              checked=None) -> ExperimentResult:
    """One shard of a split run, in whichever process runs it: its lanes' metrics go into the
    shared file ``metrics_path``, and the result comes back without them. ``checked``: the
    whole run's MemoryEstimate (``execution.check_whole_run``)."""
    progress = None
    if show_progress:
        from twoobserve_jax.run.progress import ProgressPrinter
        progress = ProgressPrinter(f"worker {shard[0] + 1}/{shard[1]}", tty=False)
    sink = open_sink(metrics_path)
    runner = None
    if checkpoint is not None:
        checkpoint = dataclasses.replace(checkpoint, metrics=sink)
    else:  # handed-off lanes would be missing from a checkpoint's state
        runner = SharingRunner(LaneHandoff(run_dir, *shard))
    with jax.enable_x64(True):
        result = run_lanes(experiment, shard, sink, progress, checkpoint,
                           compiler_for=lambda name: CompileClaims(run_dir, name),
                           runner=runner, checked=checked)
    sink.flush()
    result.metrics = None
    return result


def run_split(experiment: Experiment, count: int, show_progress: bool,
              checkpoint=None, checked=None) -> ExperimentResult:
    """The experiment's lanes over ``count`` processes; ``checkpoint``: the run's
    ``checkpoint.RunCheckpoint`` (its metrics file is the shared one), or None; ``checked``:
    the whole run's MemoryEstimate, which the workers' shares of the plan run under."""
    start = time.perf_counter()
    sweep_stale_runs()
    run_dir = tempfile.mkdtemp(prefix=f"{RUN_PREFIX}{os.getpid()}-")
    try:
        if checkpoint is not None:
            flat, metrics_path = checkpoint.metrics, checkpoint.metrics_path
        else:
            metrics_path = os.path.join(run_dir, "metrics.npy")
            flat = new_sink(experiment.metrics_shape, metrics_path)
        jobs = [(experiment, (i, count), show_progress, str(metrics_path), run_dir,
                 checkpoint and checkpoint.shard(i, count), checked) for i in range(count)]
        parts = WorkerPool(count - 1, first_core=1, numbering=(1, count)).run(
            run_shard, jobs[1:], here=jobs[0])
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)  # a mapping outlives its file
    n_points, n_seeds = len(experiment.points), len(experiment.seeds)
    final = evaluation = None
    if experiment.save_tables:
        final = shards.merge_lanes([piece for p in parts for piece in
                                    shards.point_pieces(p.learned, p.lane_mask)],
                                   n_points, n_seeds)
    if experiment.evaluation_episodes:
        evaluation = shards.merge_lanes([piece for p in parts for piece in
                                         shards.point_pieces(p.evaluation, p.lane_mask)],
                                        n_points, n_seeds, whole=True)
    return dataclasses.replace(
        parts[0], metrics=metrics_by_name(flat, n_points, n_seeds, experiment.learner),
        learned=final, evaluation=evaluation,
        shard=None, lane_mask=np.ones((n_points, n_seeds), bool),
        wall_seconds=time.perf_counter() - start,
        programs=[p for part in parts for p in part.programs])
