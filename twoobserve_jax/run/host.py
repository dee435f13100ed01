"""The one-process host loop: deal a program's live lanes into chunks, call their blocks,
stream each call's ended episodes into the metrics array, report progress, save checkpoints.

Every lane's state lives on the host in lane order; the live ones also in device chunks of
the program's sizes (``engine.plan_chunks``). When the live lanes fit a cheaper plan, the
chunks come back to the host and the live lanes are dealt into new ones; finished lanes stay
on the host. A chunk is filled up with padding lanes (lane id -1, every episode done), which
never act or write. The device never holds the [lanes, E] metrics: each call returns the
rows of the episodes it ended, and they are copied into the host's array (memory or a
memory map).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, NamedTuple

import jax
import numpy as np

from twoobserve_jax.engine import (BLOCK_STEPS, METRIC_NAMES, BlockOutput, Position, Program,
                                   plan_chunks)


@dataclasses.dataclass
class ProgramStats:
    """How one program ran: its static options and lanes, its times and its steps.

    compile_seconds: the time it waited for tracing and compiling; first_compile_seconds: up
    to its first call's executable, the wait before the first step; useful_steps: the steps
    of its episodes; executed_lane_steps: the lane-steps its calls ran (padding and finished
    lanes of a wide chunk included); lanes_handed_off: live lanes another worker ran to their
    end (``processes.handoff``)."""

    static: dict
    lanes: int
    wall_seconds: float
    compile_seconds: float
    useful_steps: int
    executed_lane_steps: int
    blocks: int
    first_compile_seconds: float = 0.0
    lanes_handed_off: int = 0

    @property
    def utilisation(self) -> float:
        return self.useful_steps / max(self.executed_lane_steps, 1)


class Progress(NamedTuple):
    """What the loop reports after each round of calls (elapsed: seconds since the first
    executable was ready).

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


class TimeBudgetSpent(Exception):
    """A program stopped because it had run its time budget (``ProgramRun``'s
    ``time_budget``), its checkpoint saved if it has one, so that a resume goes on from there.
    ``progress``: where it stood; ``longest_ended``: the most steps of an episode it ended."""

    def __init__(self, progress: Progress, longest_ended: int, time_budget: float):
        super().__init__(f"the time budget of {time_budget:g} s was spent with "
                         f"{progress.episodes_done:,} of {progress.episodes_total:,} episodes "
                         f"done and {progress.live_lanes} lane(s) still running")
        self.progress, self.longest_ended, self.time_budget = progress, longest_ended, time_budget


def write_rows(sink: np.ndarray, sink_lanes: np.ndarray, out: BlockOutput) -> int:
    """Copy one call's ended episodes into ``sink`` ([R, E, M]; lane j of the call's lane set
    is sink row ``sink_lanes[j]``). Returns the useful steps they add."""
    ended = np.asarray(out.ended)
    if not ended.any():
        return 0
    position, k = np.nonzero(np.arange(out.rows.shape[1]) < ended[:, None])
    lane = np.asarray(out.lane)[position]
    real = (lane >= 0) & (lane < len(sink_lanes))  # padding never ends an episode; a guard
    position, k, lane = position[real], k[real], lane[real]
    rows = np.asarray(out.rows)[position, k]
    sink[sink_lanes[lane], np.asarray(out.first)[position] + k] = rows
    return int(rows[:, 0].sum(dtype=np.int64))


class LaneSet:
    """A program's lanes: all of them on the host in lane order, the live ones also in device
    chunks (see the module docstring)."""

    def __init__(self, program: Program, state):
        self.program = program
        self.host = jax.tree.map(lambda leaf: np.array(leaf), state)
        self.chunks: list = []  # device chunk states
        self.last_outs: list = []  # each chunk's last output
        self.lane_ids: list[np.ndarray] = []  # each chunk's lane ids (-1: padding)
        self.layout: tuple[int, ...] | None = ()
        self.away = np.zeros(len(self.host.lane), bool)  # lanes run elsewhere for now
        self.live = int((self.host.episode < program.episodes).sum())

    def done(self) -> bool:
        return self.live == 0

    def _to_host(self) -> None:
        """Copy every chunk's real lanes into the host state."""
        for chunk, ids in zip(self.chunks, self.lane_ids):
            real = ids >= 0
            for whole, part in zip(jax.tree.leaves(self.host), jax.tree.leaves(chunk)):
                whole[ids[real]] = np.asarray(part)[real]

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

    def first_size(self) -> int:
        """The size of the first chunk the live lanes are dealt into."""
        plan = plan_chunks(self.live, self.program.sizes)
        return plan[0] if plan else self.program.sizes[-1]

    def run_calls(self, block_index: int) -> tuple[list[BlockOutput], int]:
        """Every chunk's calls from block ``block_index`` on: (their outputs, blocks advanced).
        Every chunk advances alike, as many blocks as the smallest chunk runs in a call; a
        larger one is called once a block."""
        program = self.program
        plan = plan_chunks(self.live, program.sizes)
        if plan != self.layout:
            self._deal(plan)
        outs, self.last_outs = [], []
        blocks = program.blocks_per_call(min(self.layout))
        for i, size in enumerate(self.layout):  # dispatched one after another, run async
            compiled = program.executable(size)
            per_call = min(blocks, program.blocks_per_call(size))
            for first in range(0, blocks, per_call):
                self.chunks[i], out = compiled(self.chunks[i], np.int32(block_index + first),
                                               program.limits, np.int32(per_call))
                outs.append(out)
            self.last_outs.append(out)
        self.live = sum(int(np.asarray(out.live).sum()) for out in self.last_outs)
        return outs, blocks

    def release(self, count: int):
        """Take ``count`` live lanes out of this set (to run elsewhere): (lane ids, their state
        as NumPy leaves). They are dealt no more until ``take_back`` returns them."""
        self._to_host()
        # Every lane is on the host now: the next call deals new chunks without copying these.
        self.chunks, self.lane_ids, self.layout = [], [], None
        live = np.flatnonzero((self.host.episode < self.program.episodes) & ~self.away)
        ids = live[1::2][:count]  # every other one: the two halves alike
        self.away[ids] = True
        self.live -= len(ids)
        return ids, [leaf[ids] for leaf in jax.tree.leaves(self.host)]

    def take_back(self, ids: np.ndarray, leaves: list) -> None:
        """The final state of released lanes, run to their end elsewhere."""
        for whole, part in zip(jax.tree.leaves(self.host), leaves):
            whole[ids] = part
        self.away[ids] = False

    def episodes_done(self) -> int:
        """The chunks' episodes done after their last calls (padding lanes' not counted) and
        the other lanes' on the host (released lanes count as finished)."""
        in_chunks = sum(int((ids >= 0).sum()) for ids in self.lane_ids)
        padding = sum(self.layout or ()) - in_chunks
        return (sum(int(np.asarray(out.episodes_done).sum()) for out in self.last_outs)
                + (self.program.n_lanes - in_chunks - padding) * self.program.episodes)

    def lane_state(self):
        self._to_host()
        return self.host


def advance(lanes: LaneSet, block_index: int, sink: np.ndarray, sink_lanes: np.ndarray):
    """One round of ``lanes``' calls from ``block_index`` on, their ended episodes written
    into ``sink``: (outputs, useful steps, executed lane steps, blocks advanced)."""
    outs, blocks = lanes.run_calls(block_index)
    useful = sum(write_rows(sink, sink_lanes, out) for out in outs)
    # A wide chunk's blocks are one count for all its lanes; a serial chunk's one per lane.
    executed = sum(int((np.asarray(out.blocks) * (len(out.lane) // len(out.blocks))).sum())
                   for out in outs)
    return outs, useful, executed * BLOCK_STEPS, blocks


class ProgramRun:
    """One program's run in this process, a round of calls at a time (``execute`` runs it to
    the end; ``processes.handoff`` acts between rounds).

    ``sink`` [R, E, M] (an array or a memory map; default a new [N, E, M] array) takes each
    call's ended episodes, program lane j into row ``sink_lanes[j]`` (default j).
    ``checkpoint``, if given, has ``restore(leaves)`` (None, or the saved (leaves, position)
    to go on from), ``due()`` and ``save(leaves, position)``. ``state`` and ``position``, if
    given, are where the lanes start instead of the program's initial state.
    ``time_budget``: the seconds of running (compiles excluded, a resumed run's earlier
    seconds included) after which ``round`` saves the checkpoint and raises
    ``TimeBudgetSpent``; None: no limit."""

    def __init__(self, program: Program, progress: Callable[[Progress], None] | None = None,
                 sink: np.ndarray | None = None, sink_lanes: np.ndarray | None = None,
                 checkpoint: Any = None, state: Any = None, position: Position = Position(),
                 time_budget: float | None = None):
        self.start = time.perf_counter()
        self.program, self.progress, self.checkpoint = program, progress, checkpoint
        self.time_budget = time_budget
        self.sink = sink if sink is not None else np.zeros(
            (program.n_lanes, program.episodes, program.n_metrics), np.int64)
        self.sink_lanes = (np.arange(program.n_lanes) if sink_lanes is None
                           else np.asarray(sink_lanes))
        if state is None:
            state = program.initial_state()
            restored = (checkpoint.restore(jax.tree.leaves(state)) if checkpoint is not None
                        else None)
            if restored is not None:
                leaves, saved_at = restored
                state = jax.tree.unflatten(jax.tree.structure(state), leaves)
                position = Position(*saved_at)
        self.lanes = LaneSet(program, state)
        program.executable(self.lanes.first_size())
        self.first_compile = program.compile_seconds
        self.running = time.perf_counter()
        self.begun = position
        self.block_index, self.executed, self.useful, self.elapsed = position
        self.handed_off = 0

    @property
    def done(self) -> bool:
        return self.lanes.done()

    def position(self) -> Position:
        return Position(self.block_index, self.executed, self.useful, self.elapsed)

    def round(self) -> None:
        """One round of calls: every chunk advanced, its ended episodes written, progress
        reported, the checkpoint saved when it is due."""
        lanes = self.lanes
        outs, useful, executed, blocks = advance(lanes, self.block_index, self.sink,
                                                 self.sink_lanes)
        self.useful, self.executed = self.useful + useful, self.executed + executed
        self.block_index += blocks
        self.elapsed = self.begun.elapsed + time.perf_counter() - self.running
        report = Progress(lanes.episodes_done(), self.program.n_lanes * self.program.episodes,
                          self.executed, lanes.live, self.elapsed,
                          max(int(np.asarray(out.longest).max()) for out in outs),
                          self.block_index * BLOCK_STEPS)
        if self.progress is not None:
            self.progress(report)
        spent = (self.time_budget is not None and self.elapsed >= self.time_budget
                 and not self.done)
        if self.checkpoint is not None and (spent or self.checkpoint.due()):
            self.checkpoint.save(host_leaves(lanes.lane_state()), self.position())
        if spent:
            steps = self.sink[self.sink_lanes, :, METRIC_NAMES.index("steps")]
            raise TimeBudgetSpent(report, int(steps.max(initial=0)), self.time_budget)

    def release(self, count: int):
        """``count`` live lanes to run elsewhere: (lane ids, their state's leaves, their sink
        rows, the block they are at)."""
        ids, leaves = self.lanes.release(count)
        return ids, leaves, self.sink_lanes[ids], self.block_index

    def take_back(self, ids, leaves, useful: int, executed: int) -> None:
        """Released lanes run to their end elsewhere, with the steps they took there."""
        self.lanes.take_back(ids, leaves)
        self.useful, self.executed = self.useful + useful, self.executed + executed
        self.handed_off += len(ids)

    def finish(self):
        """(final LaneState in lane order, sink, ProgramStats)."""
        state = self.lanes.lane_state()
        if self.checkpoint is not None:  # finished: a resume skips this program's work
            self.checkpoint.save(host_leaves(state), self.position())
        program = self.program
        stats = ProgramStats(static={}, lanes=program.n_lanes,
                             wall_seconds=time.perf_counter() - self.start,
                             compile_seconds=program.compile_seconds, useful_steps=self.useful,
                             executed_lane_steps=self.executed, blocks=self.block_index,
                             first_compile_seconds=self.first_compile,
                             lanes_handed_off=self.handed_off)
        return state, self.sink, stats


def host_leaves(state) -> list[np.ndarray]:
    """A state's leaves as host arrays, in the pytree's order (what a checkpoint and a
    hand-off save)."""
    return [np.asarray(leaf) for leaf in jax.device_get(jax.tree.leaves(state))]


def execute(program: Program, progress: Callable[[Progress], None] | None = None,
            sink: np.ndarray | None = None, sink_lanes: np.ndarray | None = None,
            checkpoint: Any = None, time_budget: float | None = None):
    """Run a program to the end (``ProgramRun``'s arguments): (final LaneState in lane order,
    sink, ProgramStats). KeyboardInterrupt propagates after the current call, and
    ``TimeBudgetSpent`` after the call that spends ``time_budget``."""
    run = ProgramRun(program, progress, sink, sink_lanes, checkpoint, time_budget=time_budget)
    while not run.done:
        run.round()
    return run.finish()
