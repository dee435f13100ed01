"""Live lanes handed between the worker processes of one run, so that a worker whose lanes
have all finished takes over half of a busy worker's instead of waiting for it (a sweep's few
trapped lanes often sit in one worker).

A worker with nothing left to run marks itself idle; a busy one seeing that offers half its
live lanes (their state, their lanes of the metrics and the block they are at) and runs on with the
rest; the idle one takes the offer, runs those lanes to their end with its own program of the same
static options (the same executables, so the same random stream and the same bits), writing
their metrics into the run's shared metrics file, and returns their final state; the
offering worker takes it back before it returns. Files in the run's directory: ``idle-W``,
``NAME-W-K.offer`` (renamed ``.takenW`` by the worker that takes it), ``NAME-W-K.back``,
``finished-W``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax
import numpy as np

from twoobserve_jax.engine import Position
from twoobserve_jax.files.leaves import load_leaves, save_leaves
from twoobserve_jax.run.host import ProgramRun, host_leaves


class LaneHandoff:
    """Worker ``worker`` of ``workers``'s side of the hand-offs, for its program ``name``."""

    def __init__(self, directory, worker: int, workers: int, name: str = ""):
        self.directory, self.worker, self.workers = Path(directory), worker, workers
        self.name = name
        self.outstanding: list = []  # (ids, path of the return) of this worker's offers
        self.count = 0
        self._checked = 0.0

    def program(self, name: str) -> "LaneHandoff":
        """This worker's hand-offs of the program ``name`` (the same in every worker)."""
        return LaneHandoff(self.directory, self.worker, self.workers, name)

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

    def offer(self, ids, leaves, sink_lanes, block_index: int) -> None:
        stem = f"{self.name}-{self.worker}-{self.count}"
        self.count += 1
        save_leaves(self.directory / f"{stem}.offer", leaves, sink_lanes=sink_lanes,
                    block_index=np.int64(block_index))
        self.outstanding.append((ids, self.directory / f"{stem}.back"))

    def returned(self):
        """Wait for every offer's return: [(ids, leaves, useful steps, executed lane steps)]."""
        out = []
        for ids, path in self.outstanding:
            while not path.exists():
                time.sleep(0.01)
            leaves, named = load_leaves(path, ["useful", "executed"])
            out.append((ids, leaves, int(named["useful"]), int(named["executed"])))
        self.outstanding = []
        return out

    def serve(self, programs: dict, sink: np.ndarray) -> None:
        """Take other workers' offers and run them (``programs``: name -> Program) until every
        other worker has finished."""
        idle = self.directory / f"idle-{self.worker}"
        others = [self.directory / f"finished-{w}" for w in range(self.workers)
                  if w != self.worker]
        idle.touch()
        while not all(path.exists() for path in others):
            taken = self._take(programs)
            if taken is None:
                time.sleep(0.01)
                continue
            idle.unlink()
            self._run_offer(programs[taken.name.rsplit("-", 2)[0]], taken, sink)
            idle.touch()
        idle.unlink()

    def _take(self, programs: dict) -> Path | None:
        for offer in sorted(self.directory.glob("*.offer")):
            if offer.name.rsplit("-", 2)[0] not in programs:
                continue  # a program this worker does not have: another worker's to take
            claim = offer.with_suffix(f".taken{self.worker}")
            try:
                os.rename(offer, claim)
            except OSError:  # another worker took it
                continue
            return claim
        return None

    def _run_offer(self, program, path: Path, sink: np.ndarray) -> None:
        leaves, named = load_leaves(path, ["sink_lanes", "block_index"])
        sink_lanes, block_index = named["sink_lanes"], int(named["block_index"])
        state = jax.tree.unflatten(jax.tree.structure(program.state_shape()), leaves)
        state = state._replace(lane=np.arange(len(sink_lanes), dtype=state.lane.dtype))
        run = ProgramRun(program, sink=sink, sink_lanes=sink_lanes, state=state,
                         position=Position(block_index))
        while not run.done:
            run.round()
        final, _, stats = run.finish()
        save_leaves(path.with_suffix(".back"), host_leaves(final),
                    useful=np.int64(stats.useful_steps),
                    executed=np.int64(stats.executed_lane_steps))

    def finished(self) -> None:
        (self.directory / f"finished-{self.worker}").touch()


class SharingRunner:
    """How the worker of a split run runs its programs: the host loop (``run.host``), and
    between its rounds half its live lanes offered to a worker that has run out of work;
    once its own programs are done it takes other workers' offers (``finished``)."""

    def __init__(self, handoff: LaneHandoff):
        self.handoff = handoff

    def execute(self, name: str, program, progress, sink, sink_lanes, checkpoint):
        """``run.host.execute`` with hand-offs: (final state, sink, ProgramStats)."""
        handoff = self.handoff.program(name)
        run = ProgramRun(program, progress, sink, sink_lanes, checkpoint)
        while not run.done:
            run.round()
            if run.lanes.live >= 2 and handoff.someone_idle() and not handoff.awaiting():
                handoff.offer(*run.release(run.lanes.live // 2))
        for ids, leaves, useful, executed in handoff.returned():
            run.take_back(ids, leaves, useful, executed)
        return run.finish()

    def finished(self, programs: dict, sink) -> None:
        """Nothing of its own left: run other workers' offers (``programs``: name -> Program)
        until every worker has finished."""
        self.handoff.finished()
        self.handoff.serve(programs, sink)
