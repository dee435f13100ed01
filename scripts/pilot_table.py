#!/usr/bin/env python
"""The table of a suite's pilots, from the pilots.json that `twoobserve suite` writes beside
suite.json: per program, whether its unbounded pilot finished within its seconds, and if not
how far it got (episodes done, lanes still running, the longest episode reached), its rate
and what the suite then ran.

    python scripts/pilot_table.py SUITE_DIR [--min-seconds S]   # prints the markdown table
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def markdown(pilots: dict, maps=None, min_seconds: float = 0.0) -> str:
    """The table of ``pilots`` (pilots.json's contents), by map in the order of ``maps``
    (default as listed), then program as listed; a finished pilot shorter than
    ``min_seconds`` is left out."""
    programs = [p for p in pilots["programs"]
                if not p["finished"] or p["seconds"] >= min_seconds]
    maps = list(maps or dict.fromkeys(p["map"] for p in programs))
    programs = sorted(programs, key=lambda p: maps.index(p["map"]))
    lines = [f"| map | program | pilot ({pilots['pilot_seconds']:g} s, unbounded) | lanes still "
             f"running | longest episode reached | lane-steps a second | in the suite |",
             "|---|---|---|---|---|---|---|"]
    for p in programs:
        if p["finished"]:
            status, running = f"finished in {p['seconds']:.0f} s", ""
        else:
            status = f"{p['episodes_done']:,} of {p['episodes_total']:,} episodes"
            running = str(p["lanes_running"])
        then = "unbounded" if p["suite_cap"] is None else f"cap {p['suite_cap']:,}"
        lines.append(f"| {p['map']} | {p['learner']} | {status} | {running} | "
                     f"{p['longest_episode']:,} steps | "
                     f"{p['lane_steps_per_second'] / 1e6:.1f}M | {then} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("suite", type=Path, help="a `twoobserve suite` output directory")
    parser.add_argument("--min-seconds", type=float, default=0.0,
                        help="leave out finished pilots shorter than this")
    args = parser.parse_args()
    print(markdown(json.loads((args.suite / "pilots.json").read_text()),
                   min_seconds=args.min_seconds))


if __name__ == "__main__":
    main()
