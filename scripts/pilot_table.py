#!/usr/bin/env python
"""The table of scripts/n_agent_pilots.sh's pilots: per program, whether it finished in its
300 s, and if not how far it got (episodes done, the longest episode reached, the step rate),
read from each run's last progress line.

    python scripts/pilot_table.py DIR [--json OUT.json]   # prints the markdown table
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

PROGRESS = re.compile(r"episodes ([\d,]+)/([\d,]+) .*?longest current episode ([\d,]+) steps"
                      r".*?\(([\d.]+)M lane-steps/s\)")
WROTE = re.compile(r"wrote .*?: ([\d,]+) steps in ([\d.]+)s")


def number(text: str) -> int:
    return int(text.replace(",", ""))


def read_pilots(directory: Path) -> list[dict]:
    """One dict per line of summary.txt ("MAP TAG rc=RC wall=SECONDS")."""
    pilots = []
    for line in (directory / "summary.txt").read_text().splitlines():
        map_name, tag, rc, wall = line.split()
        log = (directory / f"log_{map_name}_{tag}.txt").read_text().replace("\r", "\n")
        progress = PROGRESS.findall(log)
        row = {"map": map_name, "program": tag, "finished": rc == "rc=0",
               "wall_seconds": float(wall.split("=")[1])}
        if progress:
            done, total, longest, rate = progress[-1]
            row.update(episodes_done=number(done), episodes=number(total),
                       lane_steps_per_second=float(rate) * 1e6)
            if not row["finished"]:
                row["longest_episode"] = number(longest)
        wrote = WROTE.findall(log)
        if wrote:
            row["steps"] = number(wrote[-1][0])
        pilots.append(row)
    return pilots


def markdown(pilots: list[dict], maps=None) -> str:
    """The table, by map (in the order of ``maps``, default as the pilots were listed), then
    program as the pilots were listed."""
    maps = list(maps or dict.fromkeys(p["map"] for p in pilots))
    pilots = sorted(pilots, key=lambda p: maps.index(p["map"]))
    lines = ["| map | program | pilot (300 s, unbounded) | longest episode reached | "
             "lane-steps a second |", "|---|---|---|---|---|"]
    for p in pilots:
        if p["finished"]:
            status, longest = f"finished in {p['wall_seconds']:.0f} s", ""
        else:
            status = f"{p['episodes_done']:,} of {p['episodes']:,} episodes"
            longest = f"{p['longest_episode']:,} steps"
        lines.append(f"| {p['map']} | {p['program']} | {status} | {longest} | "
                     f"{p['lane_steps_per_second'] / 1e6:.1f}M |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    pilots = read_pilots(args.directory)
    print(markdown(pilots))
    if args.json:
        args.json.write_text(json.dumps(pilots, indent=1) + "\n")


if __name__ == "__main__":
    main()
