"""Going on after a crash: a run's checkpoint directory, so that a killed run resumes bit for bit.

A checkpoint directory holds
  identity.json   the format version and what the run is (map, learner, seeds, episodes,
                  grid points, workers, ...): a resume with other arguments is refused;
  lock            held (``flock``) by the run using the directory: a second run is refused;
  metrics.npy     the run's metrics [G * S, E, M] int64 as a memory map, shared by its
                  workers: each call's ended episodes go straight into it;
  program_<i>.npz the lane state of program i and where it stands (block index, counters),
                  written to a temporary name and renamed; a run with N > 1 workers keeps
                  worker w's in ``shard_<w>_of_<N>/``.

A program's state is saved after a call, once the rows before it are flushed. Rows written
after the last save are written again, with the same values, when the run resumes: block b's
random words depend on the lane keys and b alone. A finished program saves its final state,
so a resume skips its work. Plain NumPy files and atomic renames: the state is a process's
small pytree.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from twoobserve_jax.files.leaves import load_leaves, save_leaves
from twoobserve_jax.files.outputs import write_atomically
from twoobserve_jax.files.reading import read_json
from twoobserve_jax.files.sink import new_sink, open_sink
from twoobserve_jax.options import ConfigError

# The layout's version; a checkpoint of another version is refused.
FORMAT = 3
DEFAULT_EVERY_SECONDS = 60.0


class CheckpointError(ConfigError):
    pass


@dataclasses.dataclass(frozen=True)
class Checkpointing:
    """Where and how often a run saves its checkpoint; ``resume``: go on from the one there."""

    directory: Any
    every_seconds: float = DEFAULT_EVERY_SECONDS
    resume: bool = False


def read_identity(directory) -> dict:
    """A checkpoint's identity, refused with a clear error if it is missing or of another
    format."""
    path = Path(directory) / "identity.json"
    if not path.exists():
        raise CheckpointError(f"--resume {directory}: it holds no checkpoint (no identity.json)")
    identity = read_json(path)
    found = identity.get("format", 1)
    if found != FORMAT:
        raise CheckpointError(f"--resume {directory}: a checkpoint of format {found}, written "
                              f"by another version of twoobserve-jax; this version resumes "
                              f"format {FORMAT} only: start the run again without --resume")
    return identity


class RunCheckpoint:
    """The checkpoint directory of one run, locked while this object lives. ``resume=False``
    starts a new one (the directory must not hold a checkpoint); ``resume=True`` opens one
    whose identity equals ``identity``."""

    def __init__(self, checkpointing: Checkpointing, identity: dict, shape: tuple[int, ...]):
        if not checkpointing.every_seconds > 0:
            raise CheckpointError(f"--checkpoint-every {checkpointing.every_seconds}: the "
                                  f"interval must be > 0 seconds")
        self.checkpointing = checkpointing
        self.directory = Path(checkpointing.directory)
        identity = json.loads(json.dumps({"format": FORMAT, **identity}))  # as read back
        if checkpointing.resume:
            saved = read_identity(self.directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock = _lock(self.directory)
        try:
            if checkpointing.resume:
                _same(self.directory, saved, identity)
                self.metrics = open_sink(self.metrics_path)
                if self.metrics.shape != tuple(shape):
                    raise CheckpointError(f"{self.directory}/metrics.npy has shape "
                                          f"{self.metrics.shape}; this run needs {tuple(shape)}")
            else:
                if (self.directory / "identity.json").exists():
                    raise CheckpointError(f"{self.directory} already holds a checkpoint: resume "
                                          f"it (--resume {self.directory}) or remove it")
                self.metrics = new_sink(shape, self.metrics_path)
                write_atomically(self.directory / "identity.json",
                                  lambda f: f.write(json.dumps(identity, indent=1).encode()))
        except BaseException:
            self.close()
            raise

    @property
    def metrics_path(self) -> Path:
        return self.directory / "metrics.npy"

    def shard(self, worker: int, workers: int, metrics=None) -> "ShardCheckpoint":
        """Worker ``worker`` of ``workers``'s part (picklable, for a worker process, which
        opens its own ``metrics``; in this process pass them)."""
        return ShardCheckpoint(str(self.directory), self.checkpointing.every_seconds, worker,
                               workers, metrics)

    def close(self) -> None:
        """Release the lock (the files stay for a resume)."""
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None


@dataclasses.dataclass
class ShardCheckpoint:
    """One worker's program states in a run's checkpoint directory."""

    directory: str
    every_seconds: float
    worker: int = 0
    workers: int = 1
    metrics: Any = None  # the sink whose rows a save flushes first

    def program(self, index: int) -> "ProgramCheckpoint":
        folder = Path(self.directory)
        if self.workers > 1:
            folder = folder / f"shard_{self.worker}_of_{self.workers}"
            folder.mkdir(exist_ok=True)
        return ProgramCheckpoint(self, folder / f"program_{index}.npz")


class ProgramCheckpoint:
    """One program's saved state: what ``run.host.execute`` takes as ``checkpoint``."""

    def __init__(self, shard: ShardCheckpoint, path: Path):
        self.shard, self.path = shard, path
        self.last = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self.last >= self.shard.every_seconds

    def save(self, leaves, position) -> None:
        """Save a state's ``leaves`` and its ``position`` (block index, executed and useful
        steps, elapsed seconds), after flushing the metrics rows written before it."""
        if self.shard.metrics is not None:
            self.shard.metrics.flush()  # the rows before the state that says they were written
        save_leaves(self.path, leaves, counters=np.asarray(position[:3], np.int64),
                    elapsed=np.float64(position[3]))
        self.last = time.monotonic()

    def restore(self, like) -> tuple[list, tuple] | None:
        """The saved (leaves, position), checked against the leaves ``like`` (their shapes and
        dtypes), or None if this program has no checkpoint yet."""
        if not self.path.exists():
            return None
        leaves, named = load_leaves(self.path, ["counters", "elapsed"])
        if len(leaves) != len(like):
            raise CheckpointError(f"{self.path} holds a state of {len(leaves)} arrays; this "
                                  f"run's has {len(like)}")
        for saved, now in zip(leaves, like):
            if saved.shape != tuple(now.shape) or saved.dtype != now.dtype:
                raise CheckpointError(f"{self.path} holds a state of another shape: "
                                      f"{saved.shape} {saved.dtype} against {now.shape} "
                                      f"{now.dtype}")
        return leaves, (*(int(v) for v in named["counters"]), float(named["elapsed"]))


def _lock(directory: Path) -> int:
    """Hold ``directory/lock`` exclusively (released when the process ends, however it ends)."""
    import fcntl

    fd = os.open(directory / "lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 32).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise CheckpointError(f"checkpoint {directory} is in use by a running run (pid "
                              f"{holder}); wait for it to end or stop it") from None
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    return fd


def _same(directory: Path, saved: dict, identity: dict) -> None:
    for key in sorted(set(saved) | set(identity)):
        if saved.get(key) != identity.get(key):
            raise CheckpointError(
                f"cannot resume {directory}: this run's {key} differs from the checkpoint's "
                f"({_short(identity.get(key))} against {_short(saved.get(key))}); resume with "
                f"the original arguments")



def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."
