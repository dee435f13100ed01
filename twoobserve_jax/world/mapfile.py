"""Reading a map: ``parse_map`` turns box-art text into a :class:`GridMap` (``world.gridmap``,
the data) and ``load_map`` reads a bundled map or a file. The loader also runs the
reachability search (``world.search``): a goal its agent cannot reach is refused where it
stands in the file.
"""

from __future__ import annotations

import importlib.resources
import os
import re

import numpy as np

from twoobserve_jax.world.gridmap import BUNDLED_MAPS, MAX_FREE_CELLS, GridMap, MapError, frozen
from twoobserve_jax.world.facts import map_facts


def parse_map(text: str, name: str = "map", source: str | None = None) -> GridMap:
    """Parse and validate box-art text into a :class:`GridMap`.

    Args:
      text: the file's contents.
      name: the map's name.
      source: how errors name the file (defaults to ``name``).

    Raises:
      MapError: ragged rows, unknown characters, an open outer border, a
        missing corner '+', no start or goal for an agent, two starts for one
        agent, a start or goal in a blocked cell, an unreachable goal.
    """
    return _Parser(text.removeprefix("\ufeff"), name, source or name).grid()


class _Parser:
    """One map text's parse: its grid lines read one by one into walls, blocked cells,
    starts and goals, every fault raised as a MapError at its line and column."""

    def __init__(self, text: str, name: str, source: str):
        self.text, self.name, self.source = text, name, source
        raw_lines = text.splitlines()
        self.comments = tuple(line[1:].strip() for line in raw_lines if line.startswith(";"))
        # (1-based file line number, text without trailing whitespace)
        self.lines = [(i + 1, line.rstrip()) for i, line in enumerate(raw_lines)
                      if not line.startswith(";") and line.strip()]
        self.starts: dict[int, tuple[int, int]] = {}
        self.goals: dict[int, tuple[int, int]] = {}
        self.goal_where: dict[int, tuple[int, int]] = {}  # agent -> (line, column) of its goal
        self.start_where: dict[int, tuple[int, int]] = {}
        self.shared_goals: list[tuple[tuple[int, int], tuple[int, int]]] = []

    def fail(self, line: int, column: int, message: str):
        raise MapError(self.source, line, column, message)

    def shape(self) -> tuple[int, int]:
        """(height, width) in cells, after checking the lines' lengths and count."""
        if not self.lines:
            self.fail(1, 1, "no grid lines in the map")
        first_no, first = self.lines[0]
        chars = len(first)
        if chars < 5 or (chars - 1) % 4:
            self.fail(first_no, chars,
                      f"a grid line must be 4*W+1 characters long, this one is {chars}")
        for line_no, line in self.lines:
            if len(line) < chars and line[0] == "|" and line[-1] != "|":
                # trailing blanks are dropped when the map is read: a cell line without its
                # right border is short
                self.fail(line_no, chars, f"the outer border is open here: the line ends "
                                          f"after {len(line)} characters, without the right "
                                          f"border's '|' at character {chars}")
            if len(line) != chars:
                self.fail(line_no, min(len(line), chars) + 1,
                          f"ragged row: {len(line)} characters where the first grid line has "
                          f"{chars}")
        if len(self.lines) < 3 or len(self.lines) % 2 == 0:
            self.fail(self.lines[-1][0], 1,
                      f"a map has 2*H+1 grid lines, this one has {len(self.lines)}")
        return (len(self.lines) - 1) // 2, (chars - 1) // 4

    def grid(self) -> GridMap:
        height, width = self.shape()
        self.blocked = np.zeros((height, width), bool)
        self.wall_east = np.zeros((height, width), bool)
        self.wall_south = np.zeros((height, width), bool)
        for r2, (line_no, line) in enumerate(self.lines):
            if r2 % 2 == 0:
                self.edge_line(r2, line_no, line, height, width)
            else:
                self.cell_line(r2 // 2, line_no, line, width)
        free = int((~self.blocked).sum())
        if free > MAX_FREE_CELLS:
            self.fail(self.lines[0][0], 1, f"{free:,} free cells; a map has at most "
                                           f"{MAX_FREE_CELLS:,} (cell numbers are 16-bit in "
                                           f"the step's tables)")
        n_agents = self.agents()
        grid = GridMap(name=self.name, text=self.text, blocked=frozen(self.blocked),
                       wall_east=frozen(self.wall_east), wall_south=frozen(self.wall_south),
                       starts=tuple(self.starts[k] for k in range(n_agents)),
                       goals=tuple(self.goals[k] for k in range(n_agents)),
                       comments=self.comments)
        for agent, path in enumerate(map_facts(grid).shortest_paths):
            if path < 0:
                self.fail(*self.goal_where[agent],
                          f"agent {agent + 1}'s goal is unreachable from its start")
        return grid

    def edge_line(self, r2: int, line_no: int, line: str, height: int, width: int) -> None:
        """An even line: corners and horizontal walls."""
        for c in range(width + 1):
            if line[4 * c] != "+":
                self.fail(line_no, 4 * c + 1, f"expected '+' at a corner, found {line[4 * c]!r}")
        for c in range(width):
            seg = line[4 * c + 1:4 * c + 4]
            if seg not in ("---", "   "):
                self.fail(line_no, 4 * c + 2, f"an edge is '---' or '   ', found {seg!r}")
            is_wall = seg == "---"
            if r2 in (0, 2 * height) and not is_wall:
                self.fail(line_no, 4 * c + 2, "the outer border is open here")
            if 0 < r2 < 2 * height:
                self.wall_south[r2 // 2 - 1, c] = is_wall

    def cell_line(self, r: int, line_no: int, line: str, width: int) -> None:
        """An odd line: vertical walls and the cells of row ``r``."""
        for c in range(width + 1):
            ch = line[4 * c]
            if ch not in ("|", " "):
                self.fail(line_no, 4 * c + 1, f"a cell edge is '|' or ' ', found {ch!r}")
            if c in (0, width) and ch != "|":
                self.fail(line_no, 4 * c + 1, "the outer border is open here")
            if 0 < c:
                self.wall_east[r, c - 1] = ch == "|"
        for c in range(width):
            self.cell(r, c, line_no, line[4 * c + 1:4 * c + 4])

    def cell(self, r: int, c: int, line_no: int, chars: str) -> None:
        col = 4 * c + 2
        content = chars.strip()
        if content == "###":
            self.blocked[r, c] = True
            return
        if content == ".":
            return
        if not content:
            self.fail(line_no, col,
                      "empty cell: write '.' for a free cell or '###' for a blocked one")
        if "#" in content:
            rest = content.replace("#", "")
            if rest and all(ch.isalnum() for ch in rest):
                self.fail(line_no, col, f"a start or goal in a blocked cell: {content!r}")
            self.fail(line_no, col,
                      f"unknown cell {content!r}: use '###', '.', start digits and goal letters")
        # "12" is the starts of agents 1 and 2 (refused: one cell); "10" would be a tenth agent
        number = re.search(r"[1-9]\d*0\d*", content)
        if number:
            self.fail(line_no, col + chars.index(number.group()) + 1,  # at its second digit
                      f"{number.group()!r}: agents are the digits 1-9, one digit a start")
        for offset, ch in enumerate(chars):
            if ch != " ":
                self.mark(r, c, ch, (line_no, col + offset))

    def mark(self, r: int, c: int, ch: str, where: tuple[int, int]) -> None:
        """A start digit, a goal letter or the shared goal G in cell (r, c)."""
        if ch.isdigit() and ch != "0":
            agent = int(ch) - 1
            if agent in self.starts:
                self.fail(*where, f"a second start for agent {agent + 1}")
            if (r, c) in self.starts.values():
                self.fail(*where, "two agents start in one cell")
            self.starts[agent], self.start_where[agent] = (r, c), where
        elif ch == "G":
            self.shared_goals.append(((r, c), where))
        elif "a" <= ch <= "i":
            agent = ord(ch) - ord("a")
            if agent in self.goals:
                self.fail(*where, f"a second goal for agent {agent + 1}")
            self.goals[agent], self.goal_where[agent] = (r, c), where
        else:
            self.fail(*where, f"unknown character {ch!r} in a cell")

    def agents(self) -> int:
        """The number of agents, after checking that each has one start and one goal."""
        first_cell_line = self.lines[1][0]
        if not self.starts:
            self.fail(first_cell_line, 1, "the map has no agent start (digits 1-9)")
        n_agents = max(max(self.starts, default=-1), max(self.goals, default=-1)) + 1
        if len(self.shared_goals) > 1:
            self.fail(*self.shared_goals[1][1], "a second shared goal 'G'")
        for agent in range(n_agents):
            if agent not in self.starts:
                where = self.goal_where.get(agent, (first_cell_line, 1))
                mark = chr(ord("a") + agent)
                self.fail(*where, f"agent {agent + 1} has no start (digit {agent + 1})" + (
                    f", but its goal '{mark}' is here" if agent in self.goals else ""))
            if self.shared_goals:
                if agent in self.goals:
                    self.fail(*self.goal_where[agent], f"agent {agent + 1} has both its own goal "
                                                       f"and the shared goal 'G'")
                self.goals[agent], self.goal_where[agent] = self.shared_goals[0]
            if agent not in self.goals:
                self.fail(*self.start_where[agent], f"agent {agent + 1} has no goal "
                                                    f"('{chr(ord('a') + agent)}' or 'G')")
            if self.goals[agent] == self.starts[agent]:
                self.fail(*self.goal_where[agent], f"agent {agent + 1} starts on its own goal")
        return n_agents


def bundled_map_path(name: str):
    return importlib.resources.files("twoobserve_jax.world") / "maps" / f"{name}.txt"


def load_map(name_or_path: str | os.PathLike) -> GridMap:
    """A bundled map by name (``tunnel_to_goal``, ``two_robot``, ``isr``) or a map file by path."""
    if isinstance(name_or_path, GridMap):
        return name_or_path
    key = str(name_or_path)
    if key in BUNDLED_MAPS:
        return parse_map(bundled_map_path(key).read_text(), name=key, source=f"{key}.txt")
    if not os.path.exists(key):
        raise FileNotFoundError(
            f"no map {key!r}: not a bundled map ({', '.join(BUNDLED_MAPS)}) and no such file")
    with open(key, encoding="utf-8") as handle:
        text = handle.read()
    return parse_map(text, name=os.path.splitext(os.path.basename(key))[0], source=key)
