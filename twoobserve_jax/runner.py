"""The batched runner: a whole grid of (grid point, seed) lanes as one compiled program.

Each lane runs its own stream of episodes: when its episode ends it writes
that episode's metrics to the block's output rows and resets, so short and long
episodes of different lanes never wait for each other. A compiled block
advances a batch of lanes ``BLOCK_STEPS`` steps (a ``lax.scan``; no
``while_loop`` or ``cond`` under ``vmap``: finished lanes are masked
arithmetically). Between blocks the Python driver copies the ended episodes'
rows into the host's metrics array (memory or a memory map: the device holds
no [lanes, E] buffer) and reports progress. Work follows the live lanes: on one
device they run as chunks of a few fixed sizes (``CHUNK_SIZES``; one compiled
block per size, called once per chunk; the last size a serial chunk, whose lanes
run one after another, on the CPU the only one), dealt anew into fewer or smaller
chunks as lanes finish (``plan_chunks``); over several devices, when each device's live
lanes fit a smaller bucket they move to the front and that bucket's block runs.
Each size's block compiles on first use.

Random numbers: lane (g, s) owns a key derived from seed s alone; block b's
words are drawn in bulk from fold_in(key, b), so a seed's results never
depend on which other seeds or grid points ran beside it, nor on the chunk or
bucket it ran in. ``BLOCK_STEPS`` is part of that stream's definition.

Data flow: tables (env) + learner -> LaneState -> block rows -> metrics [lanes, E, M].
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax import env as environment
from twoobserve_jax import rng, writes
from twoobserve_jax.learners import HParams, Learner
from twoobserve_jax.learners.base import Decision

BLOCK_STEPS = 512
# No step cap: the paper does not bound episodes ("to allow agents to find the goal without
# time limit"), and a cap changes results (SPEC, Dynamics). A cap is for sweeps.
DEFAULT_MAX_STEPS = None
# Per-episode counters and metrics: one episode can pass 2**31 steps (a float32 trap, unbounded),
# and so can its summed penalties, so they are 64-bit (the runner runs under jax.enable_x64).
COUNTER_DTYPE = jnp.int64
BUCKET_RATIO = 2
# Halving stops here; below it the tail buckets are TAIL_BUCKETS. A step of one lane costs a
# third of a 16-lane step (pinned, 2observe: 2.8 against 8.4 us), and an unbounded run's
# wall time is often one trapped lane's 10^7-10^8-step episode, so the last lane runs alone.
# Where the halving reached MIN_BUCKET (a sweep), a few capped lanes often outlast the rest
# (2observe, 1000 lanes, cap 10,000: 3-5 lanes for 4,800 blocks), so 4 lanes get a bucket too
# (4.5 us a step).
MIN_BUCKET = 16
TAIL_BUCKETS = (4, 1)
# A one-device run steps its live lanes as chunks of these sizes (largest first; by the
# device's platform), each size one executable called once per chunk: a chunk's block depends
# on its size alone, never on the run's lane count, and runs of other sizes or grids on the
# same map and learner reuse it through the persistent cache. The last size is a serial
# chunk's: its lanes run one after another in one call, each as a one-lane block (one kernel,
# ``writes``; up to MAX_BLOCKS_PER_CALL blocks or more, none once the lane has finished), so a
# finished or padding lane costs nothing and the chunk never waits for its slowest lane. On
# XLA:CPU a lane's step costs about as much alone as in a wide batch (pinned, float64: il 0.094
# against 0.085 us a lane in a 256-lane chunk; 2observe 0.19-0.22 against 0.33, its single lane
# skipping the GLA's work where it is idle, ``twoobserve.only_where``), so the CPU runs serial
# chunks only. The 1000-lane sweep (2 workers, a new compile cache each run) against (256, 1):
# il 9.6-10.2 s against 12.9-13.8, 2observe 5.8-6.5 s against 8.6-9.5. Serial widths 16 and 32
# ran alike, 8 and 128 slower (more calls; longer idle tails). Elsewhere (a GPU) a lane alone
# wastes the device: wide chunks, and single lanes for the last few.
CHUNK_SIZES = {"cpu": (32,), "default": (256, 1)}
# A call of a compiled block costs about 0.1 ms on the host whatever its size: a one-lane
# chunk's block (512 steps: il 0.07 ms, 2observe 0.22-0.3 ms) runs up to this many blocks in
# one call, and so does each lane of a serial chunk (``Program.blocks_per_call``); a wide chunk
# of c lanes up to MAX_BLOCKS_PER_CALL // c (``blocks_per_call``). One lane's step cost il
# 0.39 -> 0.14 us, 2observe 0.78 -> 0.44 (pinned, float64).
MAX_BLOCKS_PER_CALL = 16
# A serial chunk copies each live lane's state out and back once a call: a lane of large
# tables runs more blocks a call, one more doubling per SERIAL_BYTES_PER_BLOCK of its learned
# values per MAX_BLOCKS_PER_CALL blocks, up to SERIAL_MAX_BLOCKS (``serial_blocks_per_call``).
# mmdp on cmu (2.3 MB a lane, 128 blocks): 0.20 -> 0.15 us a step (pinned, float64).
SERIAL_BYTES_PER_BLOCK = 16 * 1024
SERIAL_MAX_BLOCKS = 128
# The initial state runs once: LLVM's optimisations would cost more than they save (2observe's
# compile 1.5 -> 0.9 s; the same bits, tests/test_runner.py).
INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}
METRIC_NAMES = ("steps", "collisions", "wall_bumps", "coordinations", "truncated")
STEPS = 0  # LaneState.counters' columns: steps, collisions, wall bumps, coordinations, returns


class LaneState(NamedTuple):
    """Everything one batch of B lanes carries (leading axis B on every leaf).

    lane: [B] int32, the lane's index among its device's lanes.
    key: [B, 2] uint32, the lane's random stream.
    hp: HParams of [B] leaves.
    learner: the learner's state.
    env: EnvState of [B, n] leaves.
    episode: [B] int32, the current episode's index (== E once the lane is done).
    counters: [B, 4 + n] int64, the current episode so far: steps, collisions, wall bumps,
      coordinations, then each agent's return. One array updated in one expression: XLA:CPU
      gives every carried array its own kernels, so 5 arrays cost 5x what one costs.
    choice: [B, n + 1] int32, the next step's actions and whether it coordinates, and
    extra: that choice's ``Decision.extra``: chosen at the end of the step before (for a
      block's first step, at the end of the block before; for the run's first, by ``init``),
      so a block compiles the learner's ``act`` once, in its loop.
    """

    lane: jnp.ndarray
    key: jnp.ndarray
    hp: HParams
    learner: Any
    env: environment.EnvState
    episode: jnp.ndarray
    counters: jnp.ndarray
    choice: jnp.ndarray
    extra: Any

    @property
    def steps(self) -> jnp.ndarray:
        return self.counters[:, STEPS]


def bucket_sizes(n_lanes: int, ratio: int = BUCKET_RATIO, smallest: int = MIN_BUCKET,
                 tail: tuple[int, ...] = TAIL_BUCKETS) -> tuple[int, ...]:
    """Batch sizes the live lanes are moved between, largest first: n, n/ratio, ... while
    above ``smallest``, then the ``tail`` sizes below the last (only the last of them, a
    single lane, for a run that never had more than ``smallest`` lanes)."""
    sizes = [n_lanes]
    while sizes[-1] > smallest:
        sizes.append(-(-sizes[-1] // ratio))
    tail = tail if n_lanes > smallest else tail[-1:]
    sizes += [size for size in tail if size < sizes[-1]]
    return tuple(sizes)


def chunk_sizes(n_lanes: int, platform: str = "cpu") -> tuple[int, ...]:
    """The chunk sizes of a one-device run of ``n_lanes`` lanes, largest first, the last a
    serial chunk's: those of ``CHUNK_SIZES[platform]`` (or ``["default"]``) up to
    ``n_lanes``, and a serial chunk of at most ``n_lanes``."""
    menu = CHUNK_SIZES[platform if platform in CHUNK_SIZES else "default"]
    wide = tuple(size for size in menu[:-1] if size <= n_lanes)
    return wide + (min(menu[-1], max(n_lanes, 1)),)


def blocks_per_call(size: int) -> int:
    """How many blocks a chunk of ``size`` lanes may run in one call of its executable."""
    return max(1, MAX_BLOCKS_PER_CALL // size)


def serial_blocks_per_call(lane_bytes: int) -> int:
    """How many blocks each lane of a serial chunk runs in a call, for a lane whose learned
    values take ``lane_bytes``: MAX_BLOCKS_PER_CALL, doubled while its copies would cost more
    than about SERIAL_BYTES_PER_BLOCK a block, at most SERIAL_MAX_BLOCKS."""
    blocks = MAX_BLOCKS_PER_CALL
    while blocks < SERIAL_MAX_BLOCKS and lane_bytes > blocks * SERIAL_BYTES_PER_BLOCK:
        blocks *= 2
    return blocks


def plan_chunks(live: int, sizes: Sequence[int]) -> tuple[int, ...]:
    """The chunks (their sizes, largest first) that ``live`` lanes run in: as many of the
    largest size as they fill, then the rest in smaller ones, except that a rest over half a
    size takes one more chunk of it (a few idle lanes cost less than more calls)."""
    layout, rest = [], live
    for index, size in enumerate(sizes):
        count, rest = divmod(rest, size)
        if rest and (index == len(sizes) - 1 or 2 * rest > size):
            count, rest = count + 1, 0
        layout += [size] * count
    return tuple(layout)


def bucket_for(live: int, sizes: Sequence[int]) -> int:
    """The index of the smallest bucket that holds ``live`` lanes."""
    return max(i for i, size in enumerate(sizes) if size >= live)


def episode_rows_per_block(tables: environment.EnvTables, max_steps: int | None) -> int:
    """How many episodes one lane can end in one block: the one under way when the block
    starts, then at most one per shortest possible episode (``environment.fewest_steps``, or
    the cap if shorter)."""
    shortest = max(1, environment.fewest_steps(tables))
    if max_steps is not None:
        shortest = min(shortest, max_steps)
    return 1 + (BLOCK_STEPS - 1) // shortest


class BlockOutput(NamedTuple):
    """What one block returns besides the lane state, for the B lanes of its bucket (B per
    device, concatenated over devices) and per device (D).

    rows: [B, K, M] int64, the metrics of the episodes each lane ended in this block, in order
      (K = ``Program.rows_per_block``); row k is episode first + k.
    lane: [B] int32, each lane's row in its device's lanes.
    first: [B] int32, each lane's episode index when the block started.
    ended: [B] int32, how many episodes each lane ended (its rows 0..ended-1 are filled).
    live, episodes_done, longest: [D], lanes still running, episodes ended so far, and the
      longest current episode.
    blocks: [D] int32, the blocks run (a chunk's call runs several, ``blocks_per_call``,
      and stops early once none of its lanes is live); a serial chunk's [B], per lane.
    """

    rows: jnp.ndarray
    lane: jnp.ndarray
    first: jnp.ndarray
    ended: jnp.ndarray
    live: jnp.ndarray
    episodes_done: jnp.ndarray
    longest: jnp.ndarray
    blocks: jnp.ndarray


@dataclasses.dataclass
class Program:
    """One experiment's program and its inputs.

    ``init()`` gives the first lane state; ``block(bucket)`` the compiled block for bucket
    ``sizes[bucket]`` ((state, block index, limits, blocks) -> (state, BlockOutput)): blocks
    ``block index``, ... of at most ``blocks`` (at most ``blocks_per_call(size)``), stopping
    early once no lane is live; compiled on first use, so a run compiles only the buckets it
    reaches. A ``chunked`` (one-device) program's block takes a chunk of exactly that many
    lanes, and ``execute`` keeps the live lanes in chunks of ``sizes`` (``plan_chunks``), the
    last a serial chunk (its lanes one after another, each up to ``serial_blocks`` blocks a
    call, ``Program.blocks_per_call``); a
    multi-device program's takes the whole state and runs its first ``sizes[bucket]`` lanes
    per device, and ``compact(state, limits)`` moves each device's live lanes to the front.
    ``limits`` ([2] int64: episodes per lane, step cap or 0) are inputs, not constants:
    programs that differ only in them compile to the same executables, which the persistent
    compilation cache then shares. ``sizes`` are the buckets of one device's
    ``lanes_per_device`` lanes (the last device's tail is padded with lanes that start
    finished). The episodes' metrics leave the program call by call (``BlockOutput.rows``):
    device memory depends on the lanes, not on the episodes."""

    learner: Learner
    tables: environment.EnvTables
    n_lanes: int
    episodes: int
    max_steps: int | None
    sizes: tuple[int, ...]
    rows_per_block: int
    init: Callable
    compact: Callable
    bucket_block: Callable
    n_devices: int = 1
    lanes_per_device: int = 0
    chunked: bool = False
    serial_blocks: int = MAX_BLOCKS_PER_CALL  # a serial chunk's lane's blocks a call
    compile_seconds: float = 0.0
    background_compile_seconds: float = 0.0
    exchange: "BlockExchange | None" = None
    _compiled: dict = dataclasses.field(default_factory=dict)
    _pending: dict = dataclasses.field(default_factory=dict)
    _lowered: dict = dataclasses.field(default_factory=dict)
    _state_shape: Any = None
    limits: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2, np.int64))

    def state_shape(self):
        """The lane state's shapes and dtypes (``init`` traced once, not run; the trace counts
        as compiling)."""
        if self._state_shape is None:
            begin = time.perf_counter()
            self._state_shape = jax.eval_shape(self.init)
            self.compile_seconds += time.perf_counter() - begin
        return self._state_shape

    def blocks_per_call(self, size: int) -> int:
        """How many blocks a call of size ``size``'s executable may run: a serial chunk's
        (a chunked program's last size) ``serial_blocks``, others ``blocks_per_call``."""
        if self.chunked and size == self.sizes[-1]:
            return self.serial_blocks
        return blocks_per_call(size)

    def chunk_shape(self, lanes: int):
        """The shapes of a chunk of ``lanes`` lanes of the lane state."""
        return jax.tree.map(lambda leaf: jax.ShapeDtypeStruct((lanes, *leaf.shape[1:]),
                                                              leaf.dtype), self.state_shape())

    def lower(self, bucket: int):
        """The block of bucket ``bucket``, lowered (not compiled), once: over the whole lane
        state, or, for a chunked program, over a chunk of ``sizes[bucket]`` lanes. (A cache
        hit needs the lowered program too: its key is the program's hash.)"""
        if bucket not in self._lowered:
            state = self.chunk_shape(self.sizes[bucket]) if self.chunked else self.state_shape()
            scalar = jax.ShapeDtypeStruct((), jnp.int32)
            self._lowered[bucket] = self.bucket_block(bucket).lower(
                state, scalar, jax.ShapeDtypeStruct((2,), jnp.int64), scalar)
        return self._lowered[bucket]

    def _compile(self, bucket: int, waiting: bool = True):
        """(compiled block, seconds). With an ``exchange`` (``BlockExchange``): this worker's
        compile if it claims the block, a cache hit once the worker that claimed it has
        compiled it; until then ``waiting`` waits, compiling meanwhile a later block nobody
        has claimed, and a background call returns (None, seconds) instead."""
        start = time.perf_counter()
        with jax.enable_x64(True):  # a thread's own setting: a background one starts without it
            compiled = self._obtain(bucket, self.lower(bucket), waiting, after=bucket)
        return compiled, time.perf_counter() - start

    def _obtain(self, what, lowered, waiting: bool, after: int, options=None):
        """``lowered`` compiled (with XLA compiler ``options``), coordinated with the other
        workers by the exchange under the name ``what`` (see ``_compile``); while waiting,
        blocks after bucket ``after`` are compiled."""
        exchange = self.exchange
        if exchange is None or not exchange.active:
            return lowered.compile(options)
        while True:
            if exchange.compiled(what):
                return lowered.compile(options)  # a cache hit
            if exchange.claim(what):
                compiled = lowered.compile(options)
                exchange.mark_compiled(what)
                return compiled
            if not waiting:
                return None
            if not self._compile_unclaimed(after=after):
                time.sleep(0.02)

    def compile_if_unclaimed(self, bucket: int) -> None:
        """With an active exchange, obtain bucket ``bucket``'s block now unless another worker
        has claimed it and not compiled it yet (then ``block`` waits for it later)."""
        if self.exchange is None or not self.exchange.active or bucket in self._compiled:
            return
        start = time.perf_counter()
        compiled, _ = self._compile(bucket, waiting=False)
        if compiled is not None:
            self._compiled[bucket] = compiled
        self.compile_seconds += time.perf_counter() - start

    def _compile_unclaimed(self, after: int) -> bool:
        """Compile the first block after bucket ``after`` that no worker has claimed and this
        one has not compiled or queued; False if there is none."""
        for later in range(after + 1, len(self.sizes)):
            if later in self._compiled or later in self._pending \
                    or self.exchange.claimed(later):
                continue
            with jax.enable_x64(True):
                compiled = self._obtain(later, self.lower(later), False, after=later)
            if compiled is not None:
                self._compiled[later] = compiled
                return True
        return False

    def initial_state(self):
        """``init()``'s lane state. With an ``exchange`` its compile is coordinated like a
        block's: the shards of one run have equal sizes, and seeds and hyperparameters are
        arguments, so theirs is one executable; a worker that finds it claimed compiles the
        first blocks meanwhile."""
        if not isinstance(self.init, functools.partial):
            return self.init()
        jitted, args = self.init.func, self.init.args
        with jax.enable_x64(True):
            return self._obtain("init", jitted.lower(*args), True, after=-1,
                                options=INIT_COMPILER_OPTIONS)(*args)

    def prefetch(self, bucket: int) -> None:
        """Start compiling bucket ``bucket``'s block in a background thread, unless it is
        compiled, under way, or past the last bucket."""
        if 0 <= bucket < len(self.sizes) and bucket not in self._compiled \
                and bucket not in self._pending:
            self._pending[bucket] = _background().submit(self._compile, bucket, False)

    def block(self, bucket: int):
        """The compiled block of bucket ``bucket``, compiled once, here or by ``prefetch``.
        ``compile_seconds`` adds the time the caller waited for it (nothing if a background
        compile had finished), ``background_compile_seconds`` the background compiles' own
        time (overlapping the run)."""
        if bucket not in self._compiled:
            start = time.perf_counter()
            pending = self._pending.pop(bucket, None)
            compiled = None
            if pending is not None:
                compiled, seconds = pending.result()
                self.background_compile_seconds += seconds
            if compiled is None:  # not queued, or another worker's claim: wait for it here
                compiled, _ = self._compile(bucket)
            self._compiled[bucket] = compiled
            self.compile_seconds += time.perf_counter() - start
        return self._compiled[bucket]


class BlockExchange:
    """Who compiles which block, among the worker processes of one run, through a directory of
    the run's. The workers build the same programs, so their chunks' blocks (and the initial
    state's program) are the same executables: a worker claims one (creates a file
    exclusively) before compiling it and marks it compiled after, so the persistent
    compilation cache holds it; the others then compile it as a cache hit instead of
    compiling it again at the same time, and a worker that needs one another has claimed
    compiles a later unclaimed block while it waits. Only used with the persistent cache on.
    (Passing the executables themselves, serialized, was tried: a loaded executable sometimes
    lacked a kernel, "Function broadcast_multiply_fusion.1 not found", when it ran.)
    ``name`` tells the run's programs apart; a worker whose program differs under the same
    name only misses the cache."""

    def __init__(self, directory, name: str):
        import pathlib

        self.directory, self.name = pathlib.Path(directory), name

    def _path(self, what, suffix: str):
        return self.directory / f"{self.name}-{what}.{suffix}"

    @property
    def active(self) -> bool:
        """Whether compiles are coordinated: the persistent compilation cache is on (without
        it another worker's compile saves this one nothing)."""
        return bool(jax.config.jax_enable_compilation_cache
                    and jax.config.jax_compilation_cache_dir)

    def claimed(self, what) -> bool:
        return self._path(what, "claim").exists()

    def claim(self, what) -> bool:
        import os
        try:
            os.close(os.open(self._path(what, "claim"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return False
        return True

    def mark_compiled(self, what) -> None:
        self._path(what, "compiled").touch()

    def compiled(self, what) -> bool:
        """Whether the worker that claimed ``what`` has compiled it (into the cache)."""
        return self._path(what, "compiled").exists()


class LaneTransfers:
    """Live lanes moved between the worker processes of one run, through the directory of its
    ``BlockExchange``, so that a worker whose lanes have all finished takes over half of a
    busy worker's instead of waiting for it (a sweep's few trapped lanes often sit in one
    worker). A worker with nothing left to run marks itself idle; a busy one seeing that
    offers half its live lanes (their state, sink rows and the block they are at) and runs on
    with the rest; the idle one takes the offer, runs those lanes to their end with its own
    program of the same static options (the same blocks, so the same random stream and the
    same bits), writing their metrics into the run's shared metrics file, and returns their
    final state; the offering worker takes it back before it returns. Files: ``idle-W``,
    ``NAME-W-K.offer`` (renamed ``.taken`` by the worker that takes it), ``NAME-W-K.back``,
    ``finished-W``."""

    def __init__(self, directory, worker: int, workers: int):
        import pathlib

        self.directory, self.worker, self.workers = pathlib.Path(directory), worker, workers
        self.outstanding: list = []  # (ids, path of the return) of this worker's offers
        self.count = 0
        self._checked = 0.0

    def someone_idle(self) -> bool:
        """Whether another worker waits for work (looked up at most every 0.1 s)."""
        now = time.monotonic()
        if now - self._checked < 0.1:
            return False
        self._checked = now
        return any(self.directory.glob("idle-*"))

    def awaiting(self) -> bool:
        """Whether an offer of this worker's is still being run elsewhere."""
        return any(not back.exists() for _, back in self.outstanding)

    def offer(self, name: str, ids, leaves, sink_rows, block_index: int) -> None:
        import os

        stem = f"{name}-{self.worker}-{self.count}"
        self.count += 1
        temporary = self.directory / f"{stem}.tmp"
        with open(temporary, "wb") as handle:
            np.savez(handle, sink_rows=sink_rows, block_index=np.int64(block_index),
                     **{f"leaf_{i}": leaf for i, leaf in enumerate(leaves)})
        os.replace(temporary, self.directory / f"{stem}.offer")
        self.outstanding.append((ids, self.directory / f"{stem}.back"))

    def returned(self):
        """Wait for every offer's return: [(ids, leaves, useful steps, executed lane steps)]."""
        out = []
        for ids, path in self.outstanding:
            while not path.exists():
                time.sleep(0.01)
            with np.load(path) as data:
                leaves = [data[f"leaf_{i}"] for i in range(len(data.files) - 2)]
                out.append((ids, leaves, int(data["useful"]), int(data["executed"])))
        self.outstanding = []
        return out

    def serve(self, programs: dict, sink: np.ndarray) -> None:
        """Take other workers' offers and run them (``programs``: name -> Program) until every
        other worker has finished."""
        import os

        idle = self.directory / f"idle-{self.worker}"
        others = [self.directory / f"finished-{w}" for w in range(self.workers)
                  if w != self.worker]
        idle.touch()
        while not all(path.exists() for path in others):
            taken = None
            for offer in sorted(self.directory.glob("*.offer")):
                if offer.name.rsplit("-", 2)[0] not in programs:
                    continue  # a program this worker does not have: another worker's to take
                claim = offer.with_suffix(f".taken{self.worker}")
                try:
                    os.rename(offer, claim)
                except OSError:  # another worker took it
                    continue
                taken = claim
                break
            if taken is None:
                time.sleep(0.01)
                continue
            idle.unlink()
            name = taken.name.rsplit("-", 2)[0]
            self._run_offer(programs[name], taken, sink)
            idle.touch()
        idle.unlink()

    def _run_offer(self, program: "Program", path, sink: np.ndarray) -> None:
        import os

        with np.load(path) as data:
            sink_rows, block_index = data["sink_rows"], int(data["block_index"])
            leaves = [data[f"leaf_{i}"] for i in range(len(data.files) - 2)]
        state = jax.tree.unflatten(jax.tree.structure(program.state_shape()), leaves)
        state = state._replace(lane=np.arange(len(sink_rows), dtype=state.lane.dtype))
        lanes = _Chunks(program, state, Position(), False)
        useful = executed = 0
        while not lanes.done():
            _, their_useful, their_executed, blocks = _step(lanes, block_index, sink, sink_rows,
                                                            len(sink_rows))
            useful, executed = useful + their_useful, executed + their_executed
            block_index += blocks
        final = jax.tree.leaves(lanes.lane_state())
        back = path.with_suffix(".back")
        temporary = path.with_suffix(".backtmp")
        with open(temporary, "wb") as handle:
            np.savez(handle, useful=np.int64(useful), executed=np.int64(executed),
                     **{f"leaf_{i}": leaf for i, leaf in enumerate(final)})
        os.replace(temporary, back)

    def finished(self) -> None:
        (self.directory / f"finished-{self.worker}").touch()


@functools.cache
def _background():
    import concurrent.futures
    return concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="twoobserve-compile")


def next_to_compile(bucket: int, n_buckets: int, share: tuple[int, int] = (0, 1)) -> int:
    """The bucket a process running ``bucket`` compiles ahead: the next one below it of its
    ``share`` (index, count) of buckets 1, 2, ... (bucket b is process (b - 1) % count's),
    or -1. Processes that run the same program (a run's worker processes, each with its shard
    of equal size) compile the same executables: each compiles its share once, ahead of
    need, and takes the others' from the shared persistent compilation cache."""
    index, count = share
    for later in range(bucket + 1, n_buckets):
        if (later - 1) % count == index:
            return later
    return -1


def to_host(x) -> np.ndarray:
    """A (possibly multi-process, sharded) array as one NumPy array on every process."""
    if jax.process_count() > 1 and not getattr(x, "is_fully_addressable", True):
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def check_x64() -> None:
    """The runner's counters are 64-bit: it must run with 64-bit JAX types enabled."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError("the runner needs 64-bit JAX types: build and execute programs "
                           "inside `with jax.enable_x64(True):` (api.run_experiment does this "
                           "itself, and restores the setting afterwards)")


def make_program(learner: Learner, tables: environment.EnvTables, hp: HParams, seeds: np.ndarray,
                 episodes: int, max_steps: int | None = DEFAULT_MAX_STEPS,
                 init_learner: Any = None, devices: Sequence[Any] | None = None,
                 chunks: Sequence[int] | None = None) -> Program:
    """Build the program for lanes with per-lane hyperparameters ``hp`` ([N] leaves) and seeds
    ``seeds`` ([N] ints). ``max_steps``: the per-episode step cap, None for unbounded episodes.
    ``init_learner``, if given, replaces the learner's initial state (a pytree with leading
    axis N). With several ``devices`` the lane axis is split over them (``shard_map``): each
    device runs its own lanes and compaction. ``chunks``: one device's chunk sizes, largest
    first, the last a serial chunk's (default ``chunk_sizes``). Call it, and ``execute``, inside
    ``jax.enable_x64(True)``."""
    check_x64()
    rows_per_block = episode_rows_per_block(tables, max_steps)
    tables = environment.EnvTables(*map(jnp.asarray, tables))
    n_lanes = int(np.asarray(seeds).shape[0])
    n_agents = tables.n_agents
    devices = list(devices) if devices else [jax.devices()[0]]
    n_devices = len(devices)
    per_device = -(-n_lanes // n_devices)
    padded = per_device * n_devices
    chunked = n_devices == 1
    if chunks is not None and (not chunked or not chunks or min(chunks) < 1
                               or list(chunks) != sorted(set(chunks), reverse=True)):
        raise ValueError(f"chunk sizes {chunks} must be distinct positive sizes, largest "
                         f"first, on one device")
    sizes = (tuple(chunks) if chunks is not None
             else chunk_sizes(per_device, devices[0].platform)) if chunked \
        else bucket_sizes(per_device)
    n_metrics = len(METRIC_NAMES) + n_agents
    serial_blocks = serial_blocks_per_call(
        learner.n_values * jnp.dtype(jax.tree.leaves(hp)[0].dtype).itemsize)

    def pad(x):
        x = jnp.asarray(x)
        return jnp.concatenate([x, jnp.repeat(x[-1:], padded - n_lanes, 0)]) \
            if padded > n_lanes else x

    def init_from(lane_seeds, lane_hp, lane_init):
        stream, init_keys = rng.split_lane_keys(pad(lane_seeds))
        lane_hp = jax.tree.map(pad, lane_hp)
        learner_state = (learner.init(init_keys, tables, lane_hp) if lane_init is None
                         else jax.tree.map(pad, lane_init))
        start = environment.reset(tables, (padded,))
        learner_state = learner.sync(learner_state, tables, start)
        # Padding lanes start with every episode done: they never act or write.
        episode = jnp.where(jnp.arange(padded) < n_lanes, 0, episodes).astype(jnp.int32)
        local_lane = jnp.tile(jnp.arange(per_device, dtype=jnp.int32), n_devices)
        # Block 0's first step, chosen from that step's words (block_words(key, 0, 1)[0]).
        actions, decision = learner.act(learner_state, tables, start,
                                        rng.block_words(stream, 0, 1, learner.n_words)[0],
                                        lane_hp)
        return LaneState(lane=local_lane, key=stream, hp=lane_hp,
                         learner=learner_state, env=start, episode=episode,
                         counters=jnp.zeros((padded, 4 + n_agents), COUNTER_DTYPE),
                         choice=encode_choice(actions, decision), extra=decision.extra)

    def encode_choice(actions, decision):
        return jnp.concatenate([actions, decision.coordinated.astype(jnp.int32)[:, None]], -1)

    # Inside a block, positions, active flags, the episode index and the next step's chosen
    # actions and coordination flag travel as one int32 array [B, 3n + 2] (one carried array:
    # one kernel to update instead of five).
    def pack(state):
        ints = jnp.concatenate([state.env.pos, state.env.active.astype(jnp.int32),
                                state.episode[:, None], state.choice], -1)
        return state._replace(env=None, episode=None, choice=None, extra=None), ints, state.extra

    def unpack(state, ints, extra):
        n = n_agents
        return state._replace(env=environment.EnvState(pos=ints[:, :n],
                                                       active=ints[:, n:2 * n] != 0),
                              episode=ints[:, 2 * n], choice=ints[:, 2 * n + 1:], extra=extra)

    def lane_step(first, limits, carry, next_words):
        """One step of every lane. The step's actions were chosen at the end of the step before
        (carried): XLA:CPU otherwise fuses the choice into each of its consumers and computes
        it again in each, per element of their outputs (2observe's three times, at 1024 lanes
        half the step)."""
        state, ints, extra, rows = carry
        state = unpack(state, ints, extra)
        actions = state.choice[:, :n_agents]
        decision = Decision(state.choice[:, n_agents] != 0, state.extra)
        live = state.episode < limits[0]
        next_env, result = environment.step(tables, state.env, actions)
        bumps = sum(result.bumped[:, i].astype(COUNTER_DTYPE) for i in range(n_agents))
        counters = state.counters + jnp.concatenate(
            [jnp.stack([jnp.ones_like(bumps), result.collisions.astype(COUNTER_DTYPE), bumps,
                        decision.coordinated.astype(COUNTER_DTYPE)], -1),
             result.reward.astype(COUNTER_DTYPE)], -1)
        steps = counters[:, STEPS]
        truncated = (jnp.zeros_like(result.done) if max_steps is None
                     else ~result.done & (steps >= limits[1]))
        ended = (result.done | truncated) & live
        learner_state = learner.update(state.learner, tables, state.env, actions, decision,
                                       next_env, result, state.hp, live, ended)
        row = jnp.concatenate([counters[:, :4], truncated.astype(COUNTER_DTYPE)[:, None],
                               counters[:, 4:]], -1)
        # Lanes whose episode goes on write the spare row past the call's rows.
        slot = jnp.where(ended, state.episode - first, rows.shape[1] - 1)
        rows = writes.set_rows(rows, slot, row)
        keep = ~ended
        fresh = environment.reset(tables, ended.shape)
        env_state = environment.EnvState(pos=jnp.where(ended[:, None], fresh.pos, next_env.pos),
                                         active=jnp.where(ended[:, None], fresh.active,
                                                          next_env.active))
        next_actions, next_decision = learner.act(learner_state, tables, env_state, next_words,
                                                  state.hp)
        state = state._replace(learner=learner_state, env=env_state,
                               episode=state.episode + ended, counters=counters * keep[:, None],
                               choice=encode_choice(next_actions, next_decision),
                               extra=next_decision.extra)
        return (*pack(state), rows), None

    def block_steps(part, rows, first, block_index, limits):
        """Block ``block_index``'s BLOCK_STEPS steps of the lanes ``part``, the episodes they
        end written into ``rows`` (a lane's episode e at row e - first)."""
        # Step t chooses step t + 1's actions from that step's words; the last step chooses the
        # next block's first from its words (block_words(key, b + 1, 1)[0]).
        next_words = jnp.concatenate(
            [rng.block_words(part.key, block_index, BLOCK_STEPS - 1, learner.n_words,
                             first_step=1),
             rng.block_words(part.key, block_index + 1, 1, learner.n_words)], 0)
        step = functools.partial(lane_step, first, limits)
        (part, ints, extra, rows), _ = jax.lax.scan(step, (*pack(part), rows), next_words)
        return unpack(part, ints, extra), rows

    def chunk_blocks(part, block_index, limits, blocks, capacity):
        """Blocks ``block_index``, ... of the lanes ``part`` (at most ``blocks``, at most
        ``capacity``; none after one that leaves no lane live): (part, rows [B, capacity *
        rows_per_block + 1, M], blocks run, episodes at the start)."""
        first = part.episode
        # Built from a lane array, so that under shard_map it varies over devices as the lanes do.
        rows = jnp.broadcast_to(jnp.zeros_like(first, COUNTER_DTYPE)[:, None, None],
                                (first.shape[0], capacity * rows_per_block + 1, n_metrics))
        none = jnp.zeros_like(first[0])  # a device's own count (under shard_map)
        if capacity == 1:
            part, rows = block_steps(part, rows, first, block_index, limits)
            return part, rows, none + 1, first

        def more(carry):
            ran, part, _ = carry
            return (ran < blocks) & (part.episode < limits[0]).any()

        def one_block(carry):
            ran, part, rows = carry
            return (ran + 1, *block_steps(part, rows, first, block_index + ran, limits))

        ran, part, rows = jax.lax.while_loop(more, one_block, (none, part, rows))
        return part, rows, ran, first

    def block_output(state, part, rows, first, limits, blocks):
        """The BlockOutput of the lanes ``part`` of ``state`` (the whole device's lanes)."""
        running = state.episode < limits[0]
        longest = jnp.where(running, state.steps, 0).max()
        return BlockOutput(rows=rows[:, :-1], lane=part.lane, first=first,
                           ended=part.episode - first, live=running.sum()[None],
                           episodes_done=state.episode.sum()[None], longest=longest[None],
                           blocks=blocks)

    def device_block(size, state, block_index, limits, blocks):
        """One device's blocks ``block_index``, ... (at most ``blocks`` of them, at most
        ``blocks_per_call(size)``; none after one that leaves no lane live) over its first
        ``size`` lanes (``limits``: see ``Program``)."""
        part = jax.tree.map(lambda x: x[:size], state)
        part, rows, ran, first = chunk_blocks(part, block_index, limits, blocks,
                                              blocks_per_call(size))
        state = jax.tree.map(lambda full, p: jax.lax.dynamic_update_slice_in_dim(full, p, 0, 0),
                             state, part)
        return state, block_output(state, part, rows, first, limits, ran[None])

    def serial_block(size, state, block_index, limits, blocks):
        """A serial chunk's blocks: its ``size`` lanes one after another, each a one-lane
        chunk's blocks ``block_index``, ... (at most ``blocks``, at most ``serial_blocks``,
        none after its last live one); ``BlockOutput.blocks`` [size] per lane."""
        first = state.episode
        rows = jnp.zeros((size, serial_blocks * rows_per_block + 1, n_metrics), COUNTER_DTYPE)
        ran = jnp.zeros((size,), jnp.int32)

        def run_lane(i, carry):
            state, rows, ran = carry
            lane = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, i, 1), state)
            lane, lane_rows, lane_ran, _ = chunk_blocks(lane, block_index, limits, blocks,
                                                        serial_blocks)
            state = jax.tree.map(lambda full, p: jax.lax.dynamic_update_slice_in_dim(full, p, i, 0),
                                 state, lane)
            return (state, jax.lax.dynamic_update_slice_in_dim(rows, lane_rows, i, 0),
                    jax.lax.dynamic_update_slice_in_dim(ran, lane_ran[None], i, 0))

        def one_lane(i, carry):
            # A finished lane is not copied out and back (a trapped lane's chunk is mostly those).
            return jax.lax.cond(carry[0].episode[i] < limits[0], run_lane, lambda i, c: c, i,
                                carry)

        state, rows, ran = jax.lax.fori_loop(0, size, one_lane, (state, rows, ran))
        return state, block_output(state, state, rows, first, limits, ran)

    def live_first(state, limits):
        order = jnp.argsort(state.episode >= limits[0], stable=True)
        return jax.tree.map(lambda x: x[order], state)

    lane_sharding = None
    if n_devices == 1:
        per_bucket = lambda size: functools.partial(  # noqa: E731
            serial_block if size == sizes[-1] else device_block, size)
        compact = live_first
        # Seeds and hyperparameters are arguments, not constants: runs of equal lane counts
        # share the executable (a run's workers, the persistent cache).
        init_fn = functools.partial(jax.jit(init_from), np.asarray(seeds, np.uint32), hp,
                                    init_learner)
    else:
        lanes = jax.sharding.PartitionSpec("lanes")
        mesh = jax.sharding.Mesh(np.asarray(devices), ("lanes",))
        lane_sharding = jax.sharding.NamedSharding(mesh, lanes)
        per_bucket = lambda size: jax.shard_map(  # noqa: E731
            functools.partial(device_block, size), mesh=mesh,
            in_specs=(lanes, jax.sharding.PartitionSpec(), jax.sharding.PartitionSpec(),
                      jax.sharding.PartitionSpec()),
            out_specs=(lanes, lanes))
        compact = jax.shard_map(live_first, mesh=mesh,
                                in_specs=(lanes, jax.sharding.PartitionSpec()), out_specs=lanes)
        # Each process builds only its own devices' lanes.
        init_fn = functools.partial(jax.jit(init_from, out_shardings=lane_sharding),
                                    np.asarray(seeds, np.uint32), hp, init_learner)
    # Donated: the lane state is updated in place, not copied per block.
    return Program(learner=learner, tables=tables, n_lanes=n_lanes, episodes=episodes,
                   max_steps=max_steps, sizes=sizes, rows_per_block=rows_per_block,
                   init=init_fn, compact=jax.jit(compact, donate_argnums=0),
                   bucket_block=lambda bucket: jax.jit(per_bucket(sizes[bucket]),
                                                       donate_argnums=0),
                   n_devices=n_devices, lanes_per_device=per_device, chunked=chunked,
                   serial_blocks=serial_blocks,
                   limits=np.asarray([episodes, max_steps or 0], np.int64))


class RunStats(NamedTuple):
    """compile_seconds: the time the run waited for tracing and compiling (its chunks' or
    buckets' blocks, the initial state, the lane state's shapes); first_compile_seconds: up to
    the first block's, the wait before the first step;
    background_compile_seconds: the blocks compiled ahead in a background thread (their own
    time, which overlaps the run's)."""

    wall_seconds: float
    compile_seconds: float
    useful_steps: int
    executed_lane_steps: int
    blocks: int
    first_compile_seconds: float = 0.0
    background_compile_seconds: float = 0.0
    lanes_handed_off: int = 0

    @property
    def utilisation(self) -> float:
        return self.useful_steps / max(self.executed_lane_steps, 1)


class Progress(NamedTuple):
    """What the driver reports after each block (elapsed: seconds since compiling ended).

    longest_episode: the most steps any live lane's current episode has taken so far;
    sequential_steps: steps every live lane has advanced (blocks x BLOCK_STEPS), the
    distance a lane in one long episode has covered."""

    episodes_done: int
    episodes_total: int
    executed_lane_steps: int
    live_lanes: int
    elapsed: float
    longest_episode: int = 0
    sequential_steps: int = 0


class Position(NamedTuple):
    """Where a run stands between blocks: enough, with the lane state, to go on from there.

    A checkpoint saves this and the state; a run resumed from it continues the same random
    stream (block b's words depend on the lane keys and b alone)."""

    block_index: int = 0
    executed_lane_steps: int = 0
    useful_steps: int = 0
    bucket: int = 0
    elapsed: float = 0.0


def write_rows(sink: np.ndarray, lane_rows: np.ndarray, offsets: np.ndarray, out: BlockOutput,
               n_lanes: int) -> int:
    """Copy one block's ended episodes into ``sink`` ([R, E, M]; program lane j is sink row
    ``lane_rows[j]``). ``offsets``: [B] the first global lane of each row's device. Returns
    the useful steps they add."""
    ended = to_host(out.ended)
    if not ended.any():
        return 0
    position, k = np.nonzero(np.arange(out.rows.shape[1]) < ended[:, None])
    lane = to_host(out.lane)[position] + offsets[position]
    real = (lane >= 0) & (lane < n_lanes)  # padding lanes never end an episode; a guard
    position, k, lane = position[real], k[real], lane[real]
    rows = to_host(out.rows)[position, k]
    sink[lane_rows[lane], to_host(out.first)[position] + k] = rows
    return int(rows[:, 0].sum(dtype=np.int64))


def _step(lanes, block_index: int, sink: np.ndarray, lane_rows: np.ndarray, n_lanes: int):
    """The blocks from ``block_index`` on that ``lanes`` (``_Buckets`` or ``_Chunks``) run in
    one call each of their executables, their ended episodes written into ``sink``: (outputs,
    useful steps, executed lane steps, blocks advanced)."""
    outs, blocks = lanes.run_block(block_index)
    useful = sum(write_rows(sink, lane_rows, offsets, out, n_lanes) for out, offsets in outs)
    executed = sum(int((to_host(out.blocks) * (len(offsets) // len(out.blocks))).sum())
                   for out, offsets in outs)
    return outs, useful, executed * BLOCK_STEPS, blocks


class _Buckets:
    """A multi-device program's lanes: one state, each device's live lanes moved to the front
    (``Program.compact``) when they fit a smaller bucket, whose block then runs."""

    def __init__(self, program: Program, state, position: Position, restored: bool):
        self.program, self.state, self.bucket = program, state, position.bucket
        self.live = None  # lanes still running per device, known after a block
        self.last_out = None  # the last call's output
        if restored:
            self.live = (to_host(state.episode).reshape(program.n_devices, -1)
                         < program.episodes).sum(1)

    def first_bucket(self) -> int:
        return self.bucket

    def done(self) -> bool:
        return self.live is not None and self.live.sum() == 0

    def live_lanes(self) -> int:
        return int(self.live.sum())

    def episodes_done(self) -> int:
        """Episodes done after the last call (padding lanes' not counted)."""
        padding = self.program.n_devices * self.program.lanes_per_device - self.program.n_lanes
        return (int(to_host(self.last_out.episodes_done).sum())
                - padding * self.program.episodes)

    def run_block(self, block_index: int):
        """Blocks of the live lanes from ``block_index`` on, in one call: ([(output, offsets)],
        blocks advanced)."""
        program = self.program
        if self.live is not None:
            # One bucket for every device: the block lasts as long as its largest one anyway.
            wanted = min(bucket_for(max(int(n), 1), program.sizes) for n in self.live)
            if wanted != self.bucket:
                self.state = program.compact(self.state, program.limits)
                self.bucket = wanted
        compiled = program.block(self.bucket)
        size = program.sizes[self.bucket]
        blocks = blocks_per_call(size)
        # NumPy scalars: making JAX ones costs a dispatch (0.2 ms) a block.
        self.state, out = compiled(self.state, np.int32(block_index), program.limits,
                                   np.int32(blocks))
        self.live, self.last_out = to_host(out.live), out
        offsets = np.repeat(np.arange(program.n_devices) * program.lanes_per_device, size)
        return [(out, offsets)], blocks

    def lane_state(self):
        """The whole lane state as it stands (device arrays, in the order the lanes run)."""
        return self.state


class _Chunks:
    """A one-device program's lanes: every lane's state on the host in lane order, the live
    ones also in device chunks of ``Program.sizes`` (``plan_chunks``), each chunk's block its
    size's executable. When the live lanes fit a cheaper plan, the chunks come back to the
    host and the live lanes are dealt into new ones; finished lanes stay on the host. A chunk
    is filled up with padding lanes (lane id -1, every episode done), which never act or
    write."""

    def __init__(self, program: Program, state, position: Position, restored: bool):
        del position, restored
        self.program = program
        host = jax.tree.map(lambda leaf: np.array(to_host(leaf)), state)
        # A checkpoint of a multi-device run may hold its lanes permuted; here lane id = row.
        order = np.argsort(host.lane, kind="stable")
        self.host = jax.tree.map(lambda leaf: leaf[order], host)
        self.chunks: list = []  # device chunk states
        self.last_outs: list = []  # each chunk's last output
        self.lane_ids: list[np.ndarray] = []  # each chunk's lane ids (-1: padding)
        self.layout: tuple[int, ...] = ()
        self.away = np.zeros(len(order), bool)  # lanes another worker runs (``hand_off``)
        self.live = int((self.host.episode < program.episodes).sum())

    bucket = 0  # a checkpoint's Position.bucket: the chunks are planned anew on resuming

    def first_bucket(self) -> int:
        plan = plan_chunks(self.live, self.program.sizes)
        return self.program.sizes.index(plan[0]) if plan else 0

    def done(self) -> bool:
        return self.live == 0

    def live_lanes(self) -> int:
        return self.live

    def _to_host(self) -> None:
        """Copy every chunk's real lanes into the host state."""
        for chunk, ids in zip(self.chunks, self.lane_ids):
            real = ids >= 0
            for whole, part in zip(jax.tree.leaves(self.host), jax.tree.leaves(chunk)):
                whole[ids[real]] = to_host(part)[real]

    def _deal(self, layout: tuple[int, ...]) -> None:
        self._to_host()
        live = np.flatnonzero((self.host.episode < self.program.episodes) & ~self.away)
        ids = np.full(sum(layout), -1, np.int64)
        ids[:len(live)] = live
        self.lane_ids = np.split(ids, np.cumsum(layout)[:-1])
        self.chunks = [jax.device_put(self._chunk(ids)) for ids in self.lane_ids]
        self.layout = layout

    def _chunk(self, ids: np.ndarray):
        padding = ids < 0
        part = jax.tree.map(lambda leaf: leaf[np.where(padding, 0, ids)], self.host)
        return part._replace(lane=np.where(padding, -1, part.lane).astype(part.lane.dtype),
                             episode=np.where(padding, self.program.episodes,
                                              part.episode).astype(part.episode.dtype))

    def run_block(self, block_index: int):
        program = self.program
        plan = plan_chunks(self.live, program.sizes)
        if plan != self.layout:
            self._deal(plan)
        outs, self.last_outs = [], []
        # Every chunk advances alike, as many blocks as the smallest chunk runs in a call: a
        # larger one is called once a block. (One block a round, single lanes beside a wide
        # chunk paid the host's cost of a call each block: on the 1000-lane sweeps that cost
        # more than the wide chunk's re-deals coming 16 blocks apart instead of one.)
        blocks = program.blocks_per_call(min(self.layout))
        for i, size in enumerate(self.layout):  # dispatched one after another, run async
            compiled = program.block(program.sizes.index(size))
            per_call = min(blocks, program.blocks_per_call(size))
            for first in range(0, blocks, per_call):
                self.chunks[i], out = compiled(self.chunks[i], np.int32(block_index + first),
                                               program.limits, np.int32(per_call))
                outs.append((out, np.zeros(size, np.int64)))
            self.last_outs.append(out)
        self.live = sum(int(to_host(out.live).sum()) for out in self.last_outs)
        return outs, blocks

    def hand_off(self, count: int):
        """Take ``count`` live lanes out of this run for another worker: (lane ids, their
        state as NumPy leaves). They are dealt no more; ``take_back`` returns them."""
        self._to_host()
        # Every lane is on the host now: the next block deals new chunks without copying these.
        self.chunks, self.lane_ids, self.layout = [], [], None
        live = np.flatnonzero((self.host.episode < self.program.episodes) & ~self.away)
        ids = live[1::2][:count]  # every other one: the two halves alike
        self.away[ids] = True
        self.live -= len(ids)
        return ids, [leaf[ids] for leaf in jax.tree.leaves(self.host)]

    def take_back(self, ids: np.ndarray, leaves: list) -> None:
        """The final state of lanes handed off, run to their end elsewhere."""
        for whole, part in zip(jax.tree.leaves(self.host), leaves):
            whole[ids] = part
        self.away[ids] = False

    def episodes_done(self) -> int:
        """The chunks' episodes done after their last calls (their padding lanes' not
        counted) and the finished lanes' on the host (lanes run elsewhere count as
        finished)."""
        in_chunks = sum(int((ids >= 0).sum()) for ids in self.lane_ids)
        padding = sum(self.layout) - in_chunks
        return (sum(int(to_host(out.episodes_done).sum()) for out in self.last_outs)
                + (self.program.n_lanes - in_chunks - padding) * self.program.episodes)

    def lane_state(self):
        self._to_host()
        return self.host


def execute(program: Program, progress: Callable[[Progress], None] | None = None,
            sink: np.ndarray | None = None, lane_rows: np.ndarray | None = None,
            checkpoint: Any = None, compile_share: tuple[int, int] = (0, 1),
            exchange: BlockExchange | None = None, transfers: LaneTransfers | None = None):
    """Run a program to the end, streaming each block's ended episodes into ``sink``
    ([R, E, M], a NumPy array or a memory map; default: a new [N, E, M] array), program lane j
    into row ``lane_rows[j]`` (default j). While a bucket runs, the later buckets of this
    process's ``compile_share`` compile one after another in a background thread
    (``next_to_compile``); with an ``exchange`` (the worker processes of one run) every
    later bucket is tried, and the workers' claims decide who compiles it. With
    ``transfers`` (a chunked program, no checkpoint), half the live lanes go to a worker that
    has run out of work (``LaneTransfers``).
    ``checkpoint``, if given, has ``restore(state)``
    (None, or the (state, Position) to go on from), ``due()`` and ``save(state, Position)``.
    Returns (final LaneState in lane order, sink, RunStats). KeyboardInterrupt propagates after
    the current block."""
    start = time.perf_counter()
    traced = program.compile_seconds  # before the run: its state traced for the memory estimate
    n_metrics = len(METRIC_NAMES) + program.tables.n_agents
    if sink is None:
        sink = np.zeros((program.n_lanes, program.episodes, n_metrics), np.int64)
    lane_rows = np.arange(program.n_lanes) if lane_rows is None else np.asarray(lane_rows)
    program.exchange = exchange
    if checkpoint is None and program.chunked:
        # The first chunk's block is the longest compile a run waits for: a worker that finds
        # it unclaimed takes it first, and one that finds it claimed the initial state's.
        program.compile_if_unclaimed(program.sizes.index(
            plan_chunks(program.n_lanes, program.sizes)[0]))
    state = program.initial_state()
    position = Position()
    restored = checkpoint.restore(state) if checkpoint is not None else None
    if restored is not None:
        state, position = restored
    lanes = (_Chunks if program.chunked else _Buckets)(program, state, position,
                                                       restored is not None)
    first = lanes.first_bucket()
    if exchange is not None and exchange.active:
        compile_share = (0, 1)
    program.block(first)
    first_compile = program.compile_seconds
    init_seconds = time.perf_counter() - start - (program.compile_seconds - traced)
    # Buckets only shrink, so this process's later ones are queued once, in the order needed.
    later = next_to_compile(first, len(program.sizes), compile_share)
    while later != -1:
        program.prefetch(later)
        later = next_to_compile(later, len(program.sizes), compile_share)
    running = time.perf_counter()
    total = program.n_lanes * program.episodes
    executed, block_index = position.executed_lane_steps, position.block_index
    useful = position.useful_steps
    elapsed = position.elapsed

    def where() -> Position:
        return Position(block_index, executed, useful, lanes.bucket, elapsed)

    while not lanes.done():
        outs, block_useful, block_executed, blocks = _step(lanes, block_index, sink, lane_rows,
                                                           program.n_lanes)
        useful, executed = useful + block_useful, executed + block_executed
        block_index += blocks
        elapsed = position.elapsed + time.perf_counter() - running
        if progress is not None:
            progress(Progress(lanes.episodes_done(), total, executed, lanes.live_lanes(),
                              elapsed, max(int(to_host(out.longest).max()) for out, _ in outs),
                              block_index * BLOCK_STEPS))
        if checkpoint is not None and checkpoint.due():
            checkpoint.save(lanes.lane_state(), where())
        if transfers is not None and lanes.live >= 2 and transfers.someone_idle() \
                and not transfers.awaiting():
            ids, leaves = lanes.hand_off(lanes.live // 2)
            transfers.offer(exchange.name, ids, leaves, lane_rows[ids], block_index)
    for pending in program._pending.values():  # compiled ahead for a bucket the run never reached
        pending.cancel()
    handed_off = 0
    if transfers is not None:
        for ids, leaves, their_useful, their_executed in transfers.returned():
            lanes.take_back(ids, leaves)
            useful, executed = useful + their_useful, executed + their_executed
            handed_off += len(ids)
    state = lanes.lane_state()
    if checkpoint is not None:  # finished: a resume of a later program skips this one's work
        checkpoint.save(state, where())
    # The lane ids are per device; back to global lane order.
    offsets = np.repeat(np.arange(program.n_devices) * program.lanes_per_device,
                        program.lanes_per_device)
    order = np.argsort(to_host(state.lane) + offsets)[:program.n_lanes]
    state = jax.tree.map(lambda x: to_host(x)[order], state)
    stats = RunStats(wall_seconds=time.perf_counter() - start,
                     compile_seconds=program.compile_seconds + max(init_seconds, 0.0),
                     useful_steps=useful, executed_lane_steps=executed, blocks=block_index,
                     first_compile_seconds=first_compile,
                     background_compile_seconds=program.background_compile_seconds,
                     lanes_handed_off=handed_off)
    return state, sink, stats


# Instructions of a compiled loop body that launch no kernel of their own.
_FREE_OPS = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant"}


def _computations(text: str) -> dict[str, list[str]]:
    """A compiled HLO text's computations: name -> instruction lines."""
    import re

    bodies, name, lines = {}, None, []
    for line in text.splitlines():
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) \(.*\{$", line)
        if head:
            name, lines = head.group(1), []
        elif line.startswith("}"):
            if name:
                bodies[name] = lines
            name = None
        elif name:
            lines.append(line)
    return bodies


def _scan_loops(text: str) -> list[str]:
    """The bodies of the scan over a block's steps: the while loops of BLOCK_STEPS trips (the
    random words' generator may have short loops of its own)."""
    import re

    loops = re.findall(r"while\(.*?body=%?([\w.\-]+).*?"
                       r"\"known_trip_count\":\{\"n\":\"(\d+)\"", text)
    return [body for body, trips in loops if int(trips) == BLOCK_STEPS] \
        or re.findall(r"while\(.*?body=%?([\w.\-]+)", text)


def _one_kernel(text: str, bodies: dict[str, list[str]], scans: set[str]) -> bool:
    """Whether a compiled block's scan (``scans``, its loop bodies; ``bodies``: the text's
    computations) sits inside a "small call" (one function)."""
    import re

    hoisted = set(re.findall(r"to_apply=%?([\w.\-]+)[^\n]*xla_cpu_small_call=\"true\"", text))
    return any(any(f"body=%{scan}" in line or f"body={scan}" in line
                   for line in bodies.get(call, []) for scan in scans) for call in hoisted)


def block_in_one_kernel(program: Program, bucket: int = 0) -> bool:
    """Whether XLA:CPU compiled bucket ``bucket``'s scan into one function (a "small call",
    :mod:`twoobserve_jax.backend`): the block then launches one kernel, not a few per step."""
    text = program.block(bucket).as_text()
    return _one_kernel(text, _computations(text), set(_scan_loops(text)))


def step_kernels(program: Program, bucket: int = 0) -> dict[str, int]:
    """The kernels one step of bucket ``bucket`` launches, by kind ({"fusion": 20, "copy": 10,
    ...}), read from the compiled text: the body of the scan over a block's steps. On the
    thunk runtime each costs about 0.1 us whatever the batch, so at small batches their count
    is the step's cost; a block in one kernel (``block_in_one_kernel``) launches none per step
    ({}). Deterministic: a measure for tests, where a time is not."""
    import re
    from collections import Counter

    text = program.block(bucket).as_text()  # compiled once, shared with the program's runs
    bodies, scans = _computations(text), set(_scan_loops(text))
    if _one_kernel(text, bodies, scans):
        return {}
    best: Counter = Counter()
    for body in scans:
        ops = Counter(m.group(1) for m in (
            re.match(r"\s*(?:ROOT )?%?[\w.\-]+ = .*? ([a-z][\w\-]*)\(", line)
            for line in bodies.get(body, [])) if m and m.group(1) not in _FREE_OPS)
        if sum(ops.values()) > sum(best.values()):
            best = ops
    return dict(best)
