"""Which cores a run's processes use.

XLA:CPU runs a program's work on one thread, yet left free to move, a process's threads hop
between cores and a small batch's step costs several times more (docs/speed.md). So each worker
process is pinned to a core of its own, and a single run to the core it starts on.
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
