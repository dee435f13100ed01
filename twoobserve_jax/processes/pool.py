"""The one scheduler of worker processes: jobs run in pinned worker processes, results come
back in order, and a fault never hangs the caller.

``WorkerPool(workers, first_core).run(fn, jobs, here=job)`` runs ``fn(*job)`` for every job,
each worker taking the next job when it is free; ``here``, if given, runs in the calling
process meanwhile (pinned to core 0), so it starts without a worker's start-up. Guarantees:

- a worker that dies (killed, crashed, out of memory) makes ``run`` raise ``WorkerFailed``
  within about a second, naming the worker and how it ended, also while ``here`` runs;
- a job that raises in a worker raises the same exception here, the worker's traceback
  attached as a note;
- the workers die with the calling process, even when it is SIGKILLed (``worker.py``);
- every worker is gone when ``run`` returns or raises.
"""

from __future__ import annotations

import _thread
import os
import signal
import subprocess
import sys
import threading
from collections import deque
from multiprocessing.connection import Connection, wait

from twoobserve_jax.processes.cores import pinned_to


class WorkerFailed(RuntimeError):
    """A worker process ended before it finished its job."""


def _ended(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}"


class _Worker:
    """One worker process and its two pipes."""

    def __init__(self, number: int, core: int, cache_dir: str, main_path: str):
        import twoobserve_jax

        jobs_read, self._jobs_write = os.pipe()
        self._results_read, results_write = os.pipe()
        env = dict(os.environ)
        package_root = os.path.dirname(os.path.dirname(twoobserve_jax.__file__))
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH"))
                                            if p)
        self.number = number
        self.process = subprocess.Popen(
            [sys.executable, "-m", "twoobserve_jax.processes.worker", str(os.getpid()),
             str(jobs_read), str(results_write), str(core), cache_dir, main_path],
            pass_fds=(jobs_read, results_write), env=env, stdin=subprocess.DEVNULL)
        os.close(jobs_read)
        os.close(results_write)
        self.jobs = Connection(self._jobs_write, readable=False)
        self.results = Connection(self._results_read, writable=False)
        self.ready = False
        self.job: int | None = None  # the index of the job it runs

    def stop(self) -> None:
        """End the process (politely if it is idle) and reap it."""
        if self.process.poll() is None and self.job is None and self.ready:
            try:
                self.jobs.send(None)
                self.process.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                pass
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()
        for connection in (self.jobs, self.results):
            connection.close()


class WorkerPool:
    """``workers`` worker processes, worker i pinned to core ``first_core + i`` (modulo the
    cores available), sharing this process's compilation cache."""

    def __init__(self, workers: int, first_core: int = 0,
                 numbering: tuple[int, int] | None = None):
        self.count, self.first_core = workers, first_core
        # How messages number the workers: (the first's number - 1, the total), e.g. (1, 3)
        # when the calling process is worker 1 of 3 and the pool's are 2 and 3.
        self.numbering = numbering or (0, workers)

    def run(self, fn, jobs: list, here: tuple | None = None) -> list:
        """``[fn(*here)] + [fn(*job) for job in jobs]`` (without the first when ``here`` is
        None), the jobs in worker processes; see the module docstring."""
        import jax

        in_main = threading.current_thread() is threading.main_thread()
        if here is not None and not in_main:  # a worker's death could not interrupt it
            jobs, here = [here, *jobs], None
        cache_dir = jax.config.jax_compilation_cache_dir or ""
        # A job function of the caller's script: the workers load that script (not as their
        # __main__, so its guarded part does not run). The package's own never need it.
        main_path = ""
        if getattr(fn, "__module__", None) == "__main__":
            main_path = getattr(sys.modules["__main__"], "__file__", "") or ""
        workers = [_Worker(i, self.first_core + i, cache_dir, main_path)
                   for i in range(min(self.count, len(jobs)))]
        state = {"results": [None] * len(jobs), "failure": None, "done": threading.Event(),
                 "here_running": here is not None}
        dispatcher = threading.Thread(target=self._dispatch, args=(fn, jobs, workers, state),
                                      daemon=True, name="twoobserve-workers")
        try:
            dispatcher.start()
            mine = []
            try:
                if here is not None:
                    with pinned_to(0):
                        mine = [fn(*here)]
                    state["here_running"] = False
                while not state["done"].wait(0.2):
                    pass
            except KeyboardInterrupt:  # Ctrl-C, or a worker's failure interrupting ``here``
                if state["failure"] is None:
                    raise
            finally:
                state["here_running"] = False
            if state["failure"] is not None:
                raise state["failure"]
            return mine + state["results"]
        finally:
            state["done"].set()
            for worker in workers:
                worker.stop()
            dispatcher.join(timeout=5)

    def _dispatch(self, fn, jobs, workers, state) -> None:
        """Hand out jobs and collect results until every job is done or a worker fails."""
        queue = deque(range(len(jobs)))
        finished = 0
        try:
            while finished < len(jobs) and not state["done"].is_set():
                by_connection = {w.results: w for w in workers}
                for connection in wait(list(by_connection), timeout=0.5):
                    worker = by_connection[connection]
                    try:
                        kind, index, value = connection.recv()
                    except (EOFError, OSError):
                        raise self._death(worker) from None
                    if kind == "failed":
                        raise self._job_error(worker, *value)
                    if kind == "done":
                        state["results"][index] = value
                        finished += 1
                    worker.ready, worker.job = True, None
                    if queue:
                        worker.job = queue.popleft()
                        worker.jobs.send((worker.job, fn, jobs[worker.job]))
        except BaseException as failure:  # noqa: BLE001  (handed to the caller's thread)
            state["failure"] = failure
            for worker in workers:
                if worker.process.poll() is None:
                    worker.process.kill()
            if state["here_running"]:
                _thread.interrupt_main()
        finally:
            state["done"].set()

    def _name(self, worker: _Worker) -> str:
        offset, total = self.numbering
        return f"worker {worker.number + offset + 1}/{total} (pid {worker.process.pid})"

    def _death(self, worker: _Worker) -> WorkerFailed:
        code = worker.process.wait()
        doing = ("while running its job" if worker.job is not None
                 else "before it was ready" if not worker.ready else "while idle")
        return WorkerFailed(f"{self._name(worker)} {_ended(code)} {doing}; the run is stopped "
                            f"and nothing of it was written")

    def _job_error(self, worker: _Worker, error, text: str) -> BaseException:
        note = f"in {self._name(worker)}:\n{text}"
        if error is None:
            return WorkerFailed(note)
        error.add_note(note)
        return error

