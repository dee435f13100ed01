"""A run's shards as a job array on a scheduler, through submitit: submitted, watched,
retried, and merged into the run's result.

``twoobserve run ... --submit slurm --shards N --out OUT`` submits N jobs, one per shard
(``twoobserve_jax.shards``), each running ``twoobserve run ... --shard I/N --workers 1 --out
OUT.parts/I``. While they run, OUT.parts/ also holds submitit's folder (its pickles and each
job's log) and ``submission.json``, what ``collect`` reads. A job that fails or is preempted
is named and submitted again, up to ``retries`` times. When every shard has ended, the parts
are merged into OUT (``files.results.merge_results``: bit-identical to one process) and
OUT.parts/ is removed. ``--submit local`` runs the same path with submitit's local
executor, each job a process of this machine.

Ctrl-C cancels the array and writes nothing. ``detach`` returns once the array is submitted;
``collect(OUT)`` merges later, or says which shards are still running or failed.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from twoobserve_jax.options import ConfigError

SCHEDULERS = ("local", "slurm")
EXTRA = "cluster"  # the package extra that installs submitit
RECORD = "submission.json"
POLL_SECONDS = 1.0


class ShardFailed(RuntimeError):
    """A shard's ``twoobserve run`` exited with an error."""


def import_submitit():
    """submitit, or a ConfigError naming the extra that installs it."""
    try:
        import submitit
    except ImportError:
        raise ConfigError(f"--submit needs submitit: pip install 'twoobserve-jax[{EXTRA}]'"
                          ) from None
    return submitit


def parts_folder(out) -> Path:
    return Path(f"{Path(out)}.parts")


def check_submission(scheduler: str, shards: int | None, lanes: int, out,
                     resume: bool) -> None:
    """Refuse a submission that cannot run, before anything is submitted."""
    if scheduler not in SCHEDULERS:
        raise ConfigError(f"--submit {scheduler!r}: use one of {', '.join(SCHEDULERS)}")
    if shards is None or shards < 1:
        raise ConfigError(f"--submit {scheduler} needs --shards N with N >= 1 (got {shards})")
    if shards > lanes:
        raise ConfigError(f"--shards {shards}: the run has {lanes} lanes (grid points x "
                          f"seeds); a shard needs at least one, so at most {lanes}")
    if resume:
        raise ConfigError("--resume with --submit: a submitted run's shards are jobs of "
                          "their own; `twoobserve collect OUT` merges the finished ones and "
                          "names the others, which the same --submit command runs again")
    if out is None:
        raise ConfigError("--submit needs --out")
    import_submitit()
    if parts_folder(out).exists():
        raise ConfigError(f"--out {out}: {parts_folder(out)} exists: an earlier submission's "
                          f"parts (`twoobserve collect {out}` merges them), or remove it")


def run_shard(argv: list[str]) -> str:
    """One job: ``twoobserve`` with ``argv``, a process of its own (its output goes to the
    job's log); its result folder. A job cancelled or killed kills that process."""
    import os
    import subprocess

    from twoobserve_jax.processes.worker import die_with_parent

    job = os.getpid()
    done = subprocess.run([sys.executable, "-m", "twoobserve_jax", *argv], text=True,
                          stderr=subprocess.PIPE, preexec_fn=lambda: die_with_parent(job))
    sys.stderr.write(done.stderr)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise ShardFailed(f"exit status {done.returncode}: {last}")
    return argv[argv.index("--out") + 1]


def make_executor(scheduler: str, folder: Path, options: dict):
    """A submitit executor writing into ``folder``; ``options``: submitit's parameters
    (timeout_min, slurm_partition, cpus_per_task, gpus_per_node,
    slurm_additional_parameters)."""
    submitit = import_submitit()
    try:
        executor = submitit.AutoExecutor(folder=str(folder), cluster=scheduler)
        executor.update_parameters(name="twoobserve", **options)
    except (RuntimeError, AssertionError, ValueError) as error:
        # no Slurm here ('Could not detect "srun"'), or a parameter submitit refuses
        raise ConfigError(f"--submit {scheduler}: {error}") from None
    return executor


def shard_argv(base: list[str], index: int, count: int, out) -> list[str]:
    """The ``twoobserve`` arguments of shard ``index`` of ``count``."""
    return [*base, "--shard", f"{index}/{count}", "--workers", "1", "--quiet", "--out",
            str(parts_folder(out) / str(index))]


def submit(scheduler: str, base: list[str], count: int, out, options: dict,
           retries: int = 1, detach: bool = False, force: bool = False,
           say=print) -> Path | None:
    """Submit the ``count`` shards of ``twoobserve`` ``base`` as one job array, then (unless
    ``detach``) watch them, submit failed ones again (``retries`` times each) and merge
    into ``out``. Returns the merged result folder (None when detached)."""
    parts = parts_folder(out)
    parts.mkdir(parents=True)
    try:
        executor = make_executor(scheduler, parts / "submitit", options)
        argvs = [shard_argv(base, i, count, out) for i in range(count)]
        jobs = submit_array(executor, run_shard, argvs)
        record = {"scheduler": scheduler, "count": count, "argvs": argvs,
                  "jobs": [job.job_id for job in jobs], "out": str(out), "force": force}
        (parts / RECORD).write_text(json.dumps(record, indent=1))
        say(f"twoobserve: submitted {count} shards to {scheduler} as jobs "
            f"{_job_range(jobs)}; their parts and logs: {parts}")
    except BaseException:
        shutil.rmtree(parts, ignore_errors=True)
        raise
    if detach:
        say(f"twoobserve: detached; `twoobserve collect {out}` merges them when they end")
        return None
    try:
        watch(executor, run_shard, argvs, jobs, retries, "shard", say)
    except KeyboardInterrupt:
        shutil.rmtree(parts, ignore_errors=True)
        raise
    return _merge(out, count, force)


def run_array(scheduler: str, options: dict, retries: int, function, arguments: list,
              folder: Path, noun: str, say=print) -> list:
    """``function(a)`` for each ``a`` of ``arguments``, as one job array on ``scheduler``
    (submitit's files in ``folder``): the results in order, once all have ended."""
    executor = make_executor(scheduler, folder, options)
    jobs = submit_array(executor, function, arguments)
    say(f"twoobserve: submitted {len(jobs)} {noun}s to {scheduler} as jobs {_job_range(jobs)}; "
        f"their logs: {folder}")
    return watch(executor, function, arguments, jobs, retries, noun, say)


def submit_array(executor, function, arguments: list) -> list:
    """The jobs of ``function(a)`` for each ``a`` of ``arguments``, as one array; a
    scheduler's refusal becomes a ConfigError with its message."""
    import subprocess

    from submitit.core.utils import FailedJobError, FailedSubmissionError

    try:
        return executor.map_array(function, arguments)
    except (FailedJobError, FailedSubmissionError, subprocess.CalledProcessError, OSError,
            ValueError) as error:
        detail = getattr(error, "stderr", None) or getattr(error, "output", None) or error
        if isinstance(detail, bytes):
            detail = detail.decode(errors="replace")
        raise ConfigError(f"the scheduler refused the job array: {str(detail).strip()}"
                          ) from None


def _job_range(jobs) -> str:
    ids = [job.job_id for job in jobs]
    return ", ".join(ids) if len(ids) <= 4 else f"{ids[0]}, {ids[1]}, ..., {ids[-1]}"


def _outcome(job) -> tuple[str, object] | None:
    """('done', its result) or ('failed', what went wrong) for an ended job; None while it
    runs."""
    if not job.done():
        return None
    try:
        return "done", job.result()
    except Exception as error:  # submitit raises the job's own error, or its own
        lines = str(error).strip().splitlines() or [""]
        return "failed", f"{type(error).__name__}: {lines[-1][:300]}"


def watch(executor, function, arguments: list, jobs: list, retries: int, noun: str,
          say) -> list:
    """The results of ``jobs`` (``function`` over ``arguments``), once every one has ended;
    a failed or preempted job is named and submitted again up to ``retries`` times, and
    ShardFailed names one that failed every try. Ctrl-C cancels the jobs left."""
    tries, results = [0] * len(jobs), [None] * len(jobs)
    ended, shown = [False] * len(jobs), None
    try:
        while not all(ended):
            for index, job in enumerate(jobs):
                outcome = None if ended[index] else _outcome(job)
                if outcome is None:
                    continue
                if outcome[0] == "done":
                    ended[index], results[index] = True, outcome[1]
                    continue
                name = f"{noun} {index}/{len(jobs)} (job {job.job_id})"
                if tries[index] >= retries:
                    raise ShardFailed(f"{name} failed {tries[index] + 1} time(s): "
                                      f"{outcome[1]}; its log: {job.paths.stderr}")
                tries[index] += 1
                say(f"twoobserve: {name} failed: {outcome[1]}; submitted again "
                    f"({tries[index]} of {retries})")
                jobs[index] = executor.submit(function, arguments[index])
            counts = (sum(ended), len(jobs) - sum(ended))
            if counts != shown:
                say(f"twoobserve: {noun}s: {counts[0]} done, {counts[1]} running or "
                    f"waiting, of {len(jobs)}")
                shown = counts
            if not all(ended):
                time.sleep(POLL_SECONDS)
    except BaseException:
        _cancel([job for job, done in zip(jobs, ended) if not done])
        raise
    return results


def _cancel(jobs) -> None:
    for job in jobs:
        try:
            job.cancel(check=False)
        except Exception:  # a job that has ended meanwhile
            pass
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not all(_ended(job) for job in jobs):
        time.sleep(0.2)


def _ended(job) -> bool:
    try:
        return job.done()
    except Exception:
        return True


def _merge(out, count: int, force: bool) -> Path:
    from twoobserve_jax.files.results import merge_results

    parts = parts_folder(out)
    path = merge_results([parts / str(i) for i in range(count)], out, force=force,
                         option="--out")
    shutil.rmtree(parts, ignore_errors=True)
    return path


def collect(out, say=print) -> Path | None:
    """Merge a detached submission's shards into ``out`` once all have finished; otherwise
    name the ones still running and the failed ones (with their logs) and return None."""
    parts = parts_folder(out)
    if not (parts / RECORD).exists() and (Path(out) / "config.json").exists():
        say(f"collect {out}: already merged")
        return Path(out)
    if not (parts / RECORD).exists():
        raise ConfigError(f"collect {out}: no submission there ({parts / RECORD} is missing)")
    record = json.loads((parts / RECORD).read_text())
    count = record["count"]
    finished = [i for i in range(count) if (parts / str(i) / "config.json").exists()]
    if len(finished) == count:
        path = _merge(out, count, record.get("force", False))
        say(f"merged {count} shards into {path}")
        return path
    failed, running = [], []
    for index in sorted(set(range(count)) - set(finished)):
        folder = parts / "submitit"
        error = _logged_error(folder, record["jobs"][index])
        (failed if error else running).append((index, record["jobs"][index], error))
    say(f"collect {out}: {len(finished)} of {count} shards finished")
    for index, job_id, _ in running:
        say(f"  shard {index}/{count} (job {job_id}): still running or waiting")
    for index, job_id, error in failed:
        say(f"  shard {index}/{count} (job {job_id}): failed: {error}")
    return None


def _logged_error(folder: Path, job_id: str) -> str | None:
    """The error a job's result file records, or None while it has none."""
    import pickle

    result = folder / f"{job_id}_result.pkl"
    if not result.exists():
        return None
    with open(result, "rb") as handle:
        status, value = pickle.load(handle)
    return None if status == "success" else str(value).strip().splitlines()[-1][:300]

