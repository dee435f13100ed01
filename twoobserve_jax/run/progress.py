"""A terminal progress line for runs.

What a user needs when one lane runs a 10^8-step episode: the live lanes, the longest current
episode, how fast lanes advance, and an ETA only while it means something. Episodes are
unbounded by default and their lengths are heavy-tailed, so once a lane's current episode is
far longer than the run's typical one, the line says the ETA is unknown instead of
extrapolating.
"""

from __future__ import annotations

import shutil
import sys
import time

# An ETA from the episode rate is shown only while the longest running episode is shorter than
# this many steps; past it one lane's tail decides, and no rate predicts it.
ETA_TRUSTED_EPISODE = 100_000


def eta_text(progress) -> str:
    """'ETA 12s', or why there is none."""
    fraction = progress.episodes_done / max(progress.episodes_total, 1)
    if progress.live_lanes == 0:
        return f"done in {progress.elapsed:.1f}s"
    if progress.longest_episode >= ETA_TRUSTED_EPISODE:
        return (f"ETA unknown (a lane is in a long episode, over {ETA_TRUSTED_EPISODE:,} "
                f"steps: a heavy tail; --max-steps N caps episodes)")
    if fraction <= 0:
        return "ETA unknown"
    return f"ETA ~{progress.elapsed * (1 - fraction) / fraction:.0f}s"


def progress_line(label: str, number: int, count: int, static: dict, progress,
                  since=None) -> str:
    """The line for ``progress``; rates over the time since ``since`` (an earlier Progress of
    the same program), else since the start."""
    fraction = progress.episodes_done / max(progress.episodes_total, 1)
    elapsed = max(progress.elapsed - (since.elapsed if since else 0.0), 1e-9)
    sequential = progress.sequential_steps - (since.sequential_steps if since else 0)
    executed = progress.executed_lane_steps - (since.executed_lane_steps if since else 0)
    options = " ".join(f"{k}={v}" for k, v in static.items())
    # The most important first: a terminal line is cut at the terminal's width.
    return (f"{label} [{number + 1}/{count}] "
            f"episodes {progress.episodes_done:,}/{progress.episodes_total:,} "
            f"({100 * fraction:.0f}%)  {eta_text(progress)}  live lanes {progress.live_lanes}  "
            f"longest current episode {progress.longest_episode:,} steps  "
            f"{sequential / elapsed / 1e6:.2f}M steps/s per lane "
            f"({executed / elapsed / 1e6:.1f}M lane-steps/s)"
            f"{'  ' + options if options else ''}")


class ProgressPrinter:
    """Call with (program index, program count, static options, host.Progress).

    On a terminal the line is redrawn in place, cut to the terminal's width (the full line is
    written when the program ends); otherwise (a log file, or ``tty=False`` when several
    worker processes share the terminal) a full line is written every 30 s."""

    def __init__(self, label: str, stream=None, min_interval: float = 0.5,
                 tty: bool | None = None):
        self.label, self.stream = label, stream or sys.stderr
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None \
            else tty
        self.min_interval = min_interval if self.tty else 30.0
        self.last = float("-inf")  # the first block's line comes at once
        self.previous = None  # (program number, Progress) of the last line

    def __call__(self, number, count, static, progress) -> None:
        now = time.perf_counter()
        finished = progress.live_lanes == 0
        if not finished and now - self.last < self.min_interval:
            return
        self.last = now
        since = self.previous[1] if self.previous and self.previous[0] == number else None
        self.previous = (number, progress)
        line = progress_line(self.label, number, count, static, progress,
                             None if finished else since)
        if self.tty:  # redrawn in place: one terminal line, the full one when it ends
            width = shutil.get_terminal_size((120, 24)).columns
            shown = line if finished else line[:max(width - 1, 20)]
            self.stream.write("\r\033[K" + shown + ("\n" if finished else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
