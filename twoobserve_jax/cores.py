"""Which cores a run's processes use.

XLA:CPU runs these programs' kernels one after another, yet left free to move, the process's
threads hop between cores and a small batch's step costs 2-3x more (measured at 16 lanes: il
3.5 us pinned against 9.3 us free; 2observe 13.7 us against 38.7 us). So each worker process
is pinned to a core of its own, and a single run to the core it starts on.
"""

from __future__ import annotations

import os


def available() -> list[int]:
    """The cores this process may run on."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return list(range(os.cpu_count() or 1))


def count() -> int:
    return len(available())


def current() -> int | None:
    """The core this process runs on now (Linux), else None."""
    try:
        with open("/proc/self/stat") as handle:
            return int(handle.read().rsplit(")", 1)[1].split()[36])
    except (OSError, ValueError, IndexError):
        return None


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def pin(core: int | None = None) -> int | None:
    """Pin this process to ``core`` (an index into ``available()``, taken modulo its length)
    or, with None, to the core it runs on now. Returns the core, or None where pinning is not
    possible."""
    cores = available()
    target = cores[core % len(cores)] if core is not None else current()
    if target is None or not hasattr(os, "sched_setaffinity"):
        return None
    # Every thread: sched_setaffinity acts on one thread, and XLA's pools may exist already.
    pinned = False
    for thread in _threads():
        try:
            os.sched_setaffinity(thread, {target})
            pinned = True
        except OSError:  # a thread that has ended
            pass
    return target if pinned else None


class pinned_to:
    """``with pinned_to(core):`` this process pinned to ``core`` (as ``pin``), and every thread
    it has then given back the cores it had before."""

    def __init__(self, core: int | None):
        self.core = core

    def __enter__(self):
        self.before = available()
        return pin(self.core)

    def __exit__(self, *exc):
        if hasattr(os, "sched_setaffinity"):
            for thread in _threads():
                try:
                    os.sched_setaffinity(thread, set(self.before))
                except OSError:  # a thread that has ended
                    pass
        return False


def _pinned_worker(cache_dir, counter):
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    pin(index)
    if cache_dir:
        from twoobserve_jax.cache import enable_compilation_cache
        enable_compilation_cache(cache_dir)


class PinnedPool:
    """A process pool whose workers are each pinned to a core of their own and share this
    process's compilation cache. ``run(fn, jobs)`` returns ``[fn(*job) for job in jobs]`` in
    order; on an error or Ctrl-C the running workers are terminated, not awaited."""

    def __init__(self, workers: int, first_core: int = 0):
        import concurrent.futures
        import multiprocessing

        import jax

        context = multiprocessing.get_context("spawn")
        self.pool = concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=context, initializer=_pinned_worker,
            initargs=(jax.config.jax_compilation_cache_dir, context.Value("i", first_core)))

    def run(self, fn, jobs: list, here: tuple | None = None) -> list:
        """With ``here``, one more job runs in this process, pinned to core 0 meanwhile,
        while the workers run theirs (so it starts without a worker's 1-1.5 s of start and
        imports); its result comes first."""
        futures = [self.pool.submit(fn, *job) for job in jobs]
        processes = list((self.pool._processes or {}).values())
        try:
            mine = []
            if here is not None:
                with pinned_to(0):
                    mine = [fn(*here)]
            return mine + [future.result() for future in futures]
        finally:
            self.pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                if process.is_alive():
                    process.terminate()
