"""One experiment's compiled program: its chunk sizes, their executables and the initial state.

``make_program(learner, tables, hp, seeds, episodes, max_steps)`` builds a ``Program``: the
pure functions of ``engine.block`` jitted, lowered and compiled on first use, one executable
per chunk size. A chunk's executable depends on its size alone, never on the run's lane
count, so runs of other sizes or grids on the same map, learner and static options share it
through the persistent compilation cache. The host loop (``twoobserve_jax.run.host``) keeps the
live lanes in chunks of these sizes (``plan_chunks``).

Chunk sizes, by the device's platform: the last size is a serial chunk's (its lanes one
after another in one call), the others wide chunks'. On XLA:CPU a lane costs about as much
alone as in a wide batch, so the CPU runs serial chunks only; elsewhere (a GPU) a lane alone
wastes the device, so wide chunks run, and single lanes for the last few.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax.engine.block import make_blocks
from twoobserve_jax.engine.evaluation import make_evaluation
from twoobserve_jax.engine.lanes import check_x64, n_metrics
from twoobserve_jax.learners import HParams, Learner, make_learner
from twoobserve_jax.options import EVAL_STEP_CAP
from twoobserve_jax.world import env as environment

CHUNK_SIZES = {"cpu": (32,), "default": (256, 1)}
# A call has a fixed cost on the host whatever its size, so a chunk runs several blocks a
# call: a wide chunk of c lanes up to MAX_BLOCKS_PER_CALL // c, each lane of a serial chunk
# MAX_BLOCKS_PER_CALL or more (``serial_blocks_per_call``).
MAX_BLOCKS_PER_CALL = 16
# A serial chunk copies each live lane's state out and back once a call: a lane of large
# tables runs more blocks a call, one more doubling per SERIAL_BYTES_PER_BLOCK of its learned
# values per MAX_BLOCKS_PER_CALL blocks, up to SERIAL_MAX_BLOCKS.
SERIAL_BYTES_PER_BLOCK = 16 * 1024
SERIAL_MAX_BLOCKS = 128
# The initial state runs once: LLVM's optimisations would cost more than they save.
INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}
# Up to this many lane-steps (lanes x episodes x the cap) a greedy evaluation compiles without
# them too: below it LLVM's optimisations cost more compile time than they save in running
# (docs/speed.md has the figures).
EVAL_UNOPTIMISED_STEPS = 2_000_000


def chunk_sizes(n_lanes: int, platform: str = "cpu") -> tuple[int, ...]:
    """The chunk sizes of a run of ``n_lanes`` lanes, largest first, the last a serial
    chunk's: the wide sizes of ``CHUNK_SIZES[platform]`` (or ``["default"]``) up to
    ``n_lanes``, and a serial chunk of at most ``n_lanes``."""
    menu = CHUNK_SIZES[platform if platform in CHUNK_SIZES else "default"]
    wide = tuple(size for size in menu[:-1] if size <= n_lanes)
    return wide + (min(menu[-1], max(n_lanes, 1)),)


def blocks_per_call(size: int) -> int:
    """How many blocks a wide chunk of ``size`` lanes may run in one call."""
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


@dataclasses.dataclass
class Program:
    """One experiment's executables and inputs.

    ``initial_state()`` gives the first lane state; ``executable(size)`` the compiled call of a
    chunk of ``size`` lanes, ``(state, block index, limits, blocks) -> (state,
    BlockOutput)``: blocks ``block index``, ... of at most ``blocks`` (at most
    ``blocks_per_call(size)``), stopping early once no lane is live. Each compiles on first
    use, here, or through ``compiler`` if one is given: an object whose ``compile(what, build,
    spare)`` returns ``build()``'s executable and may instead have another process compile it
    (``processes.claims``: the worker processes of one run). ``spare`` maps the names of this
    program's chunk executables not compiled yet to builds that compile and keep them.
    """

    learner: Learner
    tables: environment.EnvTables
    n_lanes: int
    episodes: int
    max_steps: int | None
    sizes: tuple[int, ...]
    rows_per_block: int
    init: Callable  # a partial of the jitted init over its arguments
    calls: dict  # size -> the jitted call of a chunk of that size
    serial_blocks: int
    limits: np.ndarray
    compiler: Any = None
    compile_seconds: float = 0.0
    _compiled: dict = dataclasses.field(default_factory=dict)
    _lowered: dict = dataclasses.field(default_factory=dict)
    _state_shape: Any = None

    @property
    def n_metrics(self) -> int:
        return n_metrics(self.learner.name, self.tables.n_agents)

    def state_shape(self):
        """The lane state's shapes and dtypes (``init`` traced once, not run; the trace counts
        as compiling)."""
        if self._state_shape is None:
            begin = time.perf_counter()
            self._state_shape = jax.eval_shape(self.init)
            self.compile_seconds += time.perf_counter() - begin
        return self._state_shape

    def blocks_per_call(self, size: int) -> int:
        """How many blocks a call of size ``size``'s executable may run."""
        return self.serial_blocks if size == self.sizes[-1] else blocks_per_call(size)

    def chunk_shape(self, lanes: int):
        """The shapes of a chunk of ``lanes`` lanes of the lane state."""
        return jax.tree.map(lambda leaf: jax.ShapeDtypeStruct((lanes, *leaf.shape[1:]),
                                                              leaf.dtype), self.state_shape())

    def lower(self, size: int):
        """The call of a chunk of ``size`` lanes, lowered (not compiled), once. (A cache hit
        needs the lowered program too: its key is the program's hash.)"""
        if size not in self._lowered:
            scalar = jax.ShapeDtypeStruct((), jnp.int32)
            self._lowered[size] = self.calls[size].lower(
                self.chunk_shape(size), scalar, jax.ShapeDtypeStruct((2,), jnp.int64), scalar)
        return self._lowered[size]

    def _compile(self, what: str, lowered, options=None):
        """``lowered`` compiled as ``what`` (``init`` or ``chunkN``), here or through
        ``compiler``."""
        with jax.enable_x64(True):
            build = functools.partial(lowered.compile, options)
            if self.compiler is None:
                return build()
            return self.compiler.compile(what, build, self._spare())

    def _spare(self) -> dict:
        """{name: build} of the chunk executables not compiled yet, largest first; a build
        compiles its executable and keeps it."""
        return {f"chunk{size}": functools.partial(self._compile_and_keep, size)
                for size in self.sizes if size not in self._compiled}

    def _compile_and_keep(self, size: int) -> None:
        with jax.enable_x64(True):
            self._compiled[size] = self.lower(size).compile()

    def executable(self, size: int):
        """The compiled call of a chunk of ``size`` lanes; ``compile_seconds`` adds the wait."""
        if size not in self._compiled:
            start = time.perf_counter()
            self._compiled[size] = self._compile(f"chunk{size}", self.lower(size))
            self.compile_seconds += time.perf_counter() - start
        return self._compiled[size]

    def evaluate(self, lane_state, seeds: np.ndarray, episodes: int,
                 cache: Any = None) -> np.ndarray:
        """[N, episodes, K] int64: the greedy evaluation (``engine.evaluation``) of the trained
        lanes ``lane_state`` (all N of the program, in lane order) of seeds ``seeds``.
        ``cache``: compiled evaluations by what defines one (``get`` and ``put``), kept by
        the caller so that runs repeating a configuration compile it once; None compiles."""
        start = time.perf_counter()
        args = (lane_state.learner, lane_state.hp, np.asarray(seeds, np.uint32))
        # A small evaluation runs in less time than LLVM's optimisations take.
        small = self.n_lanes * episodes * EVAL_STEP_CAP <= EVAL_UNOPTIMISED_STEPS
        key = None if cache is None else self._evaluation_key(args, episodes, small)
        with jax.enable_x64(True):
            compiled = None if key is None else cache.get(key)
            if compiled is None:
                compiled = jax.jit(make_evaluation(self.learner, self.tables, episodes)).lower(
                    *args).compile(INIT_COMPILER_OPTIONS if small else None)
                if key is not None:
                    cache.put(key, compiled)
            self.compile_seconds += time.perf_counter() - start
            return np.asarray(compiled(*args))

    def _evaluation_key(self, args, episodes: int, small: bool):
        """What defines a compiled evaluation: the learner, its static options, the map's
        tables, the episodes and the arguments' shapes; None where an option is an object
        (a user's feature map or optax rule) that its description may not tell apart."""
        if not all(isinstance(v, (str, int, float, bool)) for v in self.learner.static.values()):
            return None
        import hashlib

        digest = hashlib.sha256()
        for leaf in self.tables:
            digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
        return (self.learner.name, repr(sorted(self.learner.static.items())), digest.hexdigest(),
                episodes, small, str(jax.tree.structure(args)),
                tuple((np.shape(leaf), str(leaf.dtype)) for leaf in jax.tree.leaves(args)))

    def initial_state(self):
        """``init()``'s lane state. Seeds and hyperparameters are arguments, so processes with
        equal lane counts share one executable (through ``compiler`` like a block's)."""
        jitted, args = self.init.func, self.init.args
        start = time.perf_counter()
        compiled = self._compile("init", jitted.lower(*args), INIT_COMPILER_OPTIONS)
        self.compile_seconds += time.perf_counter() - start
        return compiled(*args)


def default_program(learner: str, tables, lanes: int, episodes: int,
                    max_steps: int | None = None, chunks: Sequence[int] | None = None,
                    dtype: str = "float64", **static) -> Program:
    """The program of ``lanes`` lanes (seeds 0..lanes-1) of the learner named ``learner``
    with its static options ``static``, every lane on the rules' default hyperparameters:
    what the benchmark, the lowered-programs check and the tests measure. float64 needs
    ``jax.enable_x64(True)``."""
    made = make_learner(learner, tables, dtype=dtype, **static)
    return make_program(made, tables, HParams.per_lane(lanes, dtype), np.arange(lanes,
                                                                                dtype=np.uint32),
                        episodes, max_steps, chunks=chunks)


def make_program(learner: Learner, tables: environment.EnvTables, hp: HParams, seeds: np.ndarray,
                 episodes: int, max_steps: int | None = None, init_learner: Any = None,
                 chunks: Sequence[int] | None = None,
                 fewest_steps: int | None = None) -> Program:
    """The program for lanes with per-lane hyperparameters ``hp`` ([N] leaves) and seeds
    ``seeds`` ([N] ints). ``max_steps``: the per-episode step cap, None for unbounded episodes.
    ``init_learner``, if given, replaces the learner's initial state (leading axis N).
    ``chunks``: the chunk sizes, distinct, largest first, the last a serial chunk's (default
    ``chunk_sizes`` for the default device). ``fewest_steps``: the map's shortest episode
    (``world.facts``; searched from ``tables`` when not given). Call it, and run it, inside
    ``jax.enable_x64(True)``."""
    check_x64()
    tables = environment.EnvTables(*map(jnp.asarray, tables))
    n_lanes = int(np.asarray(seeds).shape[0])
    if chunks is not None and (not chunks or min(chunks) < 1
                               or list(chunks) != sorted(set(chunks), reverse=True)):
        raise ValueError(f"chunk sizes {chunks} must be distinct positive sizes, largest first")
    sizes = tuple(chunks) if chunks is not None else chunk_sizes(n_lanes,
                                                                 jax.devices()[0].platform)
    blocks = make_blocks(learner, tables, max_steps, fewest_steps)
    # Seeds and hyperparameters are arguments, not constants: equal lane counts share it.
    init = functools.partial(jax.jit(blocks.init), np.asarray(seeds, np.uint32), hp,
                             init_learner)
    learner_shape = jax.eval_shape(lambda keys: learner.init(keys, tables, hp),
                                   jax.ShapeDtypeStruct((n_lanes, 2), jnp.uint32))
    serial_blocks = serial_blocks_per_call(
        sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(learner_shape))
        // max(n_lanes, 1))

    def call(size):
        body = blocks.serial(size, serial_blocks) if size == sizes[-1] \
            else blocks.wide(size, blocks_per_call(size))
        return jax.jit(body, donate_argnums=0)  # the state is updated in place

    return Program(learner=learner, tables=tables, n_lanes=n_lanes, episodes=episodes,
                   max_steps=max_steps, sizes=sizes, rows_per_block=blocks.rows_per_block,
                   init=init, calls={size: call(size) for size in sizes},
                   serial_blocks=serial_blocks,
                   limits=np.asarray([episodes, max_steps or 0], np.int64))
