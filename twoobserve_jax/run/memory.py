"""What a run needs in device memory, host memory and on disk, estimated before it compiles.

The device holds each program's lane state (learner tables, keys, counters) and one block's
output rows and random words; it never holds the [lanes, E] metrics, which stream to the host
block by block. The host holds the metrics [G * S, E, M] int64, in memory, or, when that would
take more than ``HOST_SHARE`` of the memory available or a checkpoint is kept, as a memory map
on disk. A run that does not fit is refused (a ConfigError, exit 2) with the figure and the
limit, before anything compiles.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from typing import NamedTuple, Sequence

import jax
import numpy as np

from twoobserve_jax.engine import BLOCK_STEPS, plan_chunks
from twoobserve_jax.options import ConfigError

# Metrics go to a memory map once they would take more than this share of available memory.
HOST_SHARE = 0.5
# A run's working set is this many copies of its lane state: the initial state, the host's
# lanes, a call's input chunk and its output (measured: js on tunnel_to_goal_4, one lane of
# 1.17 GB, peaks at 4.85 GB); drawing the random words holds about twice their size.
STATE_COPIES = 4
# A map's pair tables: the host's copy and the device's.
TABLE_COPIES = 2
WORD_COPIES = 2


class InsufficientMemory(ConfigError):
    """A run that does not fit; ``needed``: the figure it needs, as text ('46.9 GB')."""

    def __init__(self, message: str, needed: str = ""):
        super().__init__(message)
        self.needed = needed


class MemoryEstimate(NamedTuple):
    """Bytes a run needs; ``streamed``: its metrics go to a memory map on disk."""

    device_bytes: int
    host_bytes: int
    disk_bytes: int
    metrics_bytes: int
    streamed: bool

    def describe(self) -> str:
        return (f"device {human(self.device_bytes)}, host {human(self.host_bytes)}, disk "
                f"{human(self.disk_bytes)} (metrics {human(self.metrics_bytes)}"
                f"{', memory-mapped' if self.streamed else ''})")


def fits_in_memory(metrics_bytes: int, host_available: int | None = None) -> bool:
    """Whether a run's metrics stay in memory: at most ``HOST_SHARE`` of the memory available
    (else they go to a memory-mapped file)."""
    host_available = available_host_bytes() if host_available is None else host_available
    return metrics_bytes <= HOST_SHARE * host_available


def human(n: float) -> str:
    """Bytes in decimal units; past a thousand petabytes, as a power of ten."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n * 1e15:.1e} B"


def available_host_bytes() -> int:
    """Memory available to a new allocation (Linux: MemAvailable), else physical memory."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def device_limit_bytes(device) -> int | None:
    """The device's memory limit, or None where the device is the host's memory (CPU)."""
    if device.platform == "cpu":
        return None
    stats = device.memory_stats() or {}
    limit = stats.get("bytes_limit")
    return None if limit is None else int(limit) - int(stats.get("bytes_in_use", 0))


def program_device_bytes(program) -> int:
    """One program's peak device bytes: its lane state, copied while a call runs, plus the
    output rows and random words of its first chunks' calls (dispatched together; they may
    pad the lanes up; a serial chunk's call holds several blocks' rows per lane)."""
    state = program.state_shape()
    plan = plan_chunks(program.n_lanes, program.sizes)
    lanes = sum(plan)
    row_lanes = sum(program.blocks_per_call(size) * size for size in plan)
    if len(program.sizes) > 1:
        # Besides the first plan's chunks, a later plan has at most half the next size's
        # lanes in serial chunks.
        serial = program.sizes[-1]
        most = min(program.n_lanes, program.sizes[-2] // 2)
        row_lanes += -(-most // serial) * serial * program.blocks_per_call(serial)
    state_bytes = sum(math.prod(leaf.shape[1:]) * leaf.dtype.itemsize  # Python ints: no wrap
                      for leaf in jax.tree.leaves(state)) * max(lanes, program.n_lanes)
    rows = row_lanes * program.rows_per_block * program.n_metrics * 8
    words = BLOCK_STEPS * lanes * program.learner.n_words * 4
    return int(STATE_COPIES * state_bytes + rows + WORD_COPIES * words)


def estimate(programs: Sequence, metrics_shape: tuple[int, ...], save_tables: bool,
             host_available: int | None = None, sink_given: bool = False) -> MemoryEstimate:
    """The run's needs: programs run one after another (device: the largest); the metrics
    array is ``metrics_shape`` int64; ``save_tables`` keeps every lane's final state on the
    host. The metrics stream to a memory map when ``sink_given`` (a checkpoint's or a split
    run's file, which exists already) or when they would take more than ``HOST_SHARE`` of
    the memory available (a new file then needs the disk)."""
    per_program = [program_device_bytes(p) for p in programs]
    tables = sum(b // STATE_COPIES for b in per_program) if save_tables else 0
    metrics = int(np.prod(metrics_shape, dtype=np.int64)) * 8
    streamed = sink_given or not fits_in_memory(metrics, host_available)
    host = tables + (0 if streamed else metrics)
    return MemoryEstimate(device_bytes=max(per_program, default=0), host_bytes=host,
                          disk_bytes=metrics if streamed and not sink_given else 0,
                          metrics_bytes=metrics, streamed=streamed)


def check(need: MemoryEstimate, device, disk_path: str | os.PathLike | None = None,
          host_available: int | None = None, disk_free: int | None = None) -> None:
    """Refuse (InsufficientMemory, a ConfigError) a run whose estimate exceeds what there is."""
    host_available = available_host_bytes() if host_available is None else host_available
    device_limit = device_limit_bytes(device)
    host_need = need.host_bytes + (need.device_bytes if device_limit is None else 0)
    if device_limit is not None and need.device_bytes > device_limit:
        raise InsufficientMemory(f"this run needs an estimated {human(need.device_bytes)} of "
                                 f"device memory ({need.describe()}); {device} has "
                                 f"{human(device_limit)} free. Run fewer lanes per program "
                                 f"(--shard I/N, or the API's shard argument)",
                                 human(need.device_bytes))
    if host_need > host_available:
        raise InsufficientMemory(f"this run needs an estimated {human(host_need)} of memory "
                                 f"({need.describe()}); this machine has "
                                 f"{human(host_available)} available. Run fewer lanes or "
                                 f"episodes, or split it into shards (--shard I/N, or the API's "
                                 f"shard argument)", human(host_need))
    if need.disk_bytes:
        path = disk_path or tempfile.gettempdir()
        free = shutil.disk_usage(_existing(path)).free if disk_free is None else disk_free
        if need.disk_bytes > free:
            raise InsufficientMemory(f"this run needs an estimated {human(need.disk_bytes)} of "
                                     f"disk for its memory-mapped metrics ({need.describe()}); "
                                     f"{path} has {human(free)} free")


def _existing(path) -> str:
    path = os.path.abspath(path)
    while not os.path.exists(path):
        path = os.path.dirname(path)
    return path


def check_metrics(metrics_bytes: int, host_available: int | None = None,
                  disk_free: int | None = None, what: str = "") -> None:
    """The cheap first check, before any program or worker exists: the metrics array alone must
    fit in memory or, memory-mapped, on the temporary directory's disk."""
    host_available = available_host_bytes() if host_available is None else host_available
    if fits_in_memory(metrics_bytes, host_available):
        return
    path = tempfile.gettempdir()
    free = shutil.disk_usage(path).free if disk_free is None else disk_free
    if metrics_bytes > free:
        raise InsufficientMemory(
            f"this run's metrics{what} need an estimated {human(metrics_bytes)}: more than "
            f"{HOST_SHARE:.0%} of the {human(host_available)} of memory available, and more "
            f"than the {human(free)} free on {path} for a memory map. Run fewer lanes or "
            f"episodes, or split it into shards (--shard I/N, or the API's shard argument)")



def check_learned_values(learner, lanes: int, itemsize: int, device,
                         host_available: int | None = None) -> None:
    """Refuse, from the learner's table shapes alone (before its program is traced: a
    joint-action learner's choice unrolls over 4**n actions), lanes whose learned values do
    not fit: ``lanes`` x its values x their bytes x ``STATE_COPIES`` against the device's
    memory, or the host's on a CPU (``itemsize``: a value's bytes). ``estimate`` makes the
    full figure afterwards."""
    need = STATE_COPIES * lanes * learner.n_values * itemsize
    limit = device_limit_bytes(device)
    if limit is None:
        limit = available_host_bytes() if host_available is None else host_available
    if need > limit:
        raise InsufficientMemory(
            f"learner={learner.name!r} learns {learner.n_values:,} values a lane on this map: "
            f"{lanes:,} lane(s) need at least an estimated {human(need)} ({STATE_COPIES} "
            f"copies of the lane state), more than the {human(limit)} of memory available. "
            f"Use a learner whose tables grow more slowly with the agents (il, 2observe, cq, "
            f"loc), a smaller map, or fewer lanes a program (--shard I/N)", human(need))


def check_map_tables(n_cells: int, learner: str, host_available: int | None = None) -> None:
    """Refuse, before they are built, the [F, F] tables (distance, sight, danger) of a map too
    large for them, for a learner that reads them (``options.PAIR_TABLE_LEARNERS``)."""
    from twoobserve_jax.options import PAIR_TABLE_LEARNERS
    from twoobserve_jax.world.tables import pair_table_bytes

    if learner not in PAIR_TABLE_LEARNERS:
        return
    need = TABLE_COPIES * pair_table_bytes(n_cells)
    host_available = available_host_bytes() if host_available is None else host_available
    if need > host_available:
        raise InsufficientMemory(
            f"learner={learner!r} reads the map's distance, sight and danger tables of "
            f"{n_cells:,} x {n_cells:,} cells: an estimated {human(need)} (a host and a "
            f"device copy), more than the {human(host_available)} of memory available. Use a "
            f"smaller map, or a learner that needs no pair tables (il, js, mmdp, cq)")
