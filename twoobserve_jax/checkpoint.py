"""Checkpoints of a run, so that a killed run can go on where it stopped, bit for bit.

A checkpoint directory holds
  identity.json   what the run is (map, learner, seeds, episodes, grid points, ...): a resume
                  with other arguments is refused;
  metrics.npy     the run's metrics [G * S, E, M] int64 as a memory map: each block's ended
                  episodes go straight into it, so host memory stays small;
  program_<i>.npz the lane state of program i and where it stands (block index, counters),
                  written to a temporary name and renamed.

The state is saved after a block; the rows of every earlier block are already in
metrics.npy (flushed first). Rows written after the last save are written again, with the same
values, when the run resumes: block b's random words depend on the lane keys and b alone.
Plain NumPy files rather than orbax-checkpoint: the state is one process's small pytree, and
atomic renames are all the safety it needs (a multi-process run is refused).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from twoobserve_jax.config import ConfigError
from twoobserve_jax.runner import Position


class CheckpointError(ConfigError):
    pass


class RunCheckpoint:
    """The checkpoint directory of one run. ``resume=False`` starts a new one (the directory
    must not hold a checkpoint); ``resume=True`` opens one whose identity equals ``identity``."""

    def __init__(self, directory: str | os.PathLike, identity: dict, shape: tuple[int, ...],
                 every_seconds: float, resume: bool):
        if jax.process_count() > 1:
            raise CheckpointError("checkpoints are for single-process runs (this is one "
                                  f"process of {jax.process_count()})")
        if not every_seconds > 0:
            raise CheckpointError(f"checkpoint interval must be > 0 seconds, got {every_seconds}")
        self.directory = Path(directory)
        self.every_seconds = float(every_seconds)
        identity = json.loads(json.dumps(identity))  # as it reads back from the file
        if resume:
            saved = self._read_identity()
            for key in sorted(set(saved) | set(identity)):
                if saved.get(key) != identity.get(key):
                    raise CheckpointError(
                        f"cannot resume {self.directory}: this run's {key} differs from the "
                        f"checkpoint's ({_short(identity.get(key))} against "
                        f"{_short(saved.get(key))}); resume with the original arguments")
            self.metrics = np.load(self.directory / "metrics.npy", mmap_mode="r+")
            if self.metrics.shape != tuple(shape):
                raise CheckpointError(f"{self.directory}/metrics.npy has shape "
                                      f"{self.metrics.shape}; this run needs {tuple(shape)}")
        else:
            if (self.directory / "identity.json").exists():
                raise CheckpointError(f"{self.directory} already holds a checkpoint: resume it "
                                      f"(--resume {self.directory}) or remove it")
            self.directory.mkdir(parents=True, exist_ok=True)
            self.metrics = np.lib.format.open_memmap(self.directory / "metrics.npy", mode="w+",
                                                     dtype=np.int64, shape=tuple(shape))
            _write_atomically(self.directory / "identity.json",
                              lambda f: f.write(json.dumps(identity, indent=1).encode()))

    def _read_identity(self) -> dict:
        path = self.directory / "identity.json"
        if not path.exists():
            raise CheckpointError(f"{self.directory} holds no checkpoint (no identity.json)")
        return json.loads(path.read_text())

    def program(self, index: int) -> "ProgramCheckpoint":
        return ProgramCheckpoint(self, self.directory / f"program_{index}.npz")

    def remove(self) -> None:
        """Delete the checkpoint (the run's result is saved)."""
        del self.metrics
        shutil.rmtree(self.directory, ignore_errors=True)


class ProgramCheckpoint:
    """One program's saved state: what ``runner.execute`` takes as ``checkpoint``."""

    def __init__(self, run: RunCheckpoint, path: Path):
        self.run, self.path = run, path
        self.last = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self.last >= self.run.every_seconds

    def save(self, state, position: Position) -> None:
        self.run.metrics.flush()  # the rows before the state that says they were written
        leaves = {f"leaf_{i}": np.asarray(jax.device_get(leaf))
                  for i, leaf in enumerate(jax.tree.leaves(state))}

        def write(handle):
            np.savez(handle, counters=np.asarray(position[:4], np.int64),
                     elapsed=np.float64(position.elapsed), **leaves)
        _write_atomically(self.path, write)
        self.last = time.monotonic()

    def restore(self, like) -> tuple[Any, Position] | None:
        """The saved (state, Position), with the saved leaves placed as ``like``'s are, or None
        if this program has no checkpoint yet."""
        if not self.path.exists():
            return None
        treedef = jax.tree.structure(like)
        current = jax.tree.leaves(like)
        with np.load(self.path) as data:
            leaves = [data[f"leaf_{i}"] for i in range(len(current))]
            counters, elapsed = data["counters"], float(data["elapsed"])
        for saved, now in zip(leaves, current):
            if saved.shape != now.shape or saved.dtype != now.dtype:
                raise CheckpointError(f"{self.path} holds a state of another shape: "
                                      f"{saved.shape} {saved.dtype} against {now.shape} "
                                      f"{now.dtype}")
        state = jax.tree.unflatten(treedef, [jax.device_put(saved, now.sharding)
                                             for saved, now in zip(leaves, current)])
        position = Position(*(int(v) for v in counters), elapsed)
        return state, position


def _write_atomically(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as handle:
        write(handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."
