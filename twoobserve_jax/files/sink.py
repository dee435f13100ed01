"""The metrics sink: the int64 array [R, E, M] a run's ended episodes go into, one row of
E episodes per lane, in memory or as a memory map. Every sink is made here.

A run's own sink is an array, or a memory map in the temporary directory where the metrics
would not fit in memory (its file unlinked at once: the mapping lives on). The workers of a
split run, and a checkpointed run, share a named ``.npy`` file: one process creates it and
each opens it.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np


def new_sink(shape, path=None, streamed: bool = False) -> np.ndarray:
    """A zeroed sink of ``shape``: a memory map of the new file ``path``, else an unlinked
    temporary memory map (``streamed``), else an array."""
    shape = tuple(int(n) for n in shape)
    if path is not None:
        return np.lib.format.open_memmap(path, mode="w+", dtype=np.int64, shape=shape)
    if not streamed:
        return np.zeros(shape, np.int64)
    handle, temporary = tempfile.mkstemp(prefix="twoobserve-metrics-", suffix=".npy")
    os.close(handle)
    try:
        return np.lib.format.open_memmap(temporary, mode="w+", dtype=np.int64, shape=shape)
    finally:
        os.unlink(temporary)


def open_sink(path) -> np.ndarray:
    """The shared sink in the file ``path``, mapped for reading and writing."""
    return np.load(path, mmap_mode="r+")
