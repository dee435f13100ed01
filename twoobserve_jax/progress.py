"""A terminal progress line for runs: episodes done of total, steps per second, ETA."""

from __future__ import annotations

import sys
import time


class ProgressPrinter:
    """Call with (program index, program count, static options, runner.Progress)."""

    def __init__(self, label: str, stream=None, min_interval: float = 0.5):
        self.label, self.stream = label, stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.min_interval = min_interval if self.tty else 5.0
        self.last = 0.0

    def __call__(self, number, count, static, progress) -> None:
        now = time.perf_counter()
        finished = progress.live_lanes == 0
        if not finished and now - self.last < self.min_interval:
            return
        self.last = now
        fraction = progress.episodes_done / max(progress.episodes_total, 1)
        rate = progress.executed_lane_steps / max(progress.elapsed, 1e-9)
        eta = progress.elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        options = " ".join(f"{k}={v}" for k, v in static.items())
        line = (f"{self.label} [{number + 1}/{count}{' ' + options if options else ''}] "
                f"episodes {progress.episodes_done:,}/{progress.episodes_total:,} "
                f"({100 * fraction:.0f}%)  {rate / 1e6:.2f}M lane-steps/s  "
                f"live lanes {progress.live_lanes}  "
                f"{'done in ' + format(progress.elapsed, '.1f') + 's' if finished else 'ETA ' + format(eta, '.0f') + 's'}")
        if self.tty:
            self.stream.write("\r\033[K" + line + ("\n" if finished else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
