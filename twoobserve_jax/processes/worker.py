"""A worker process: ``python -m twoobserve_jax.processes.worker PARENT READ WRITE CORE CACHE
[SCRIPT]``.

It dies with its parent (Linux: ``PR_SET_PDEATHSIG``), pins itself to its core before JAX
starts any thread, turns the persistent compilation cache on, says it is ready, then runs the
jobs ``(index, fn, args)`` its parent sends over the pipe until it reads ``None``. A job's
result, or its exception with the traceback, goes back over the other pipe. It never imports
the parent's ``__main__`` for the package's own jobs, so a script needs no
``if __name__ == "__main__":`` guard; a job function defined in the parent's script (SCRIPT)
is found by loading that script under another name, as ``multiprocessing`` does.
"""

from __future__ import annotations

import os
import signal
import sys
import traceback


def die_with_parent(parent: int) -> None:
    """Ask the kernel to SIGKILL this process when its parent dies, and exit if it already
    has (Linux only; elsewhere the closed pipe ends the worker between jobs)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(1)


def load_script(path: str) -> None:
    """Make the parent script's functions what ``__main__.NAME`` unpickles to."""
    import runpy
    import types

    module = types.ModuleType("__mp_main__")
    module.__dict__.update(runpy.run_path(path, run_name="__mp_main__"))
    sys.modules["__mp_main__"] = sys.modules["__main__"] = module


def main(argv: list[str]) -> int:
    parent, read_fd, write_fd, core = (int(a) for a in argv[:4])
    cache_dir = argv[4] if len(argv) > 4 else ""
    script = argv[5] if len(argv) > 5 else ""
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    from multiprocessing.connection import Connection

    import twoobserve_jax  # noqa: F401  (its XLA flags, before JAX starts)
    from twoobserve_jax.processes import cores

    cores.pin(core)  # before JAX starts: the threads it starts inherit the core

    if cache_dir:
        from twoobserve_jax.run.compile_cache import use_cache_folder
        use_cache_folder(cache_dir)
    if script:
        load_script(script)
    jobs = Connection(read_fd, writable=False)
    results = Connection(write_fd, readable=False)
    results.send(("ready", os.getpid(), None))
    while True:
        try:
            job = jobs.recv()
        except EOFError:  # the parent has gone
            return 1
        if job is None:
            return 0
        index, fn, args = job
        try:
            results.send(("done", index, fn(*args)))
        except BaseException as error:  # noqa: BLE001  (sent to the parent, which raises it)
            text = traceback.format_exc()
            try:
                results.send(("failed", index, (error, text)))
            except Exception:  # an exception that cannot be pickled
                results.send(("failed", index, (None, text)))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
