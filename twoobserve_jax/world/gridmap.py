"""A gridworld map's data: the immutable, validated :class:`GridMap`, the bundled maps'
names, and :class:`MapError`. Parsing and loading a map file is ``world.mapfile``'s.

The format (docs/rules.md, "Maps")::

    +---+---+        '+' corners on even rows, every 4th column
    | 1   G |        '---' on an even row: a wall on that edge; '   ': open
    +   +---+        '|' between two cells on an odd row: a wall; ' ': open
    | 2 |###|        a cell is the 3 characters between, whitespace stripped

A cell is ``###`` (blocked), ``.`` (free) or a combination of a start digit
``k`` (agent k, 1-based), a goal letter (``a`` = agent 1's goal, ...) and
``G`` (a goal shared by every agent). Lines starting with ``;`` are comments.

``world.mapfile.parse_map`` turns the text into an immutable :class:`GridMap`;
every malformed input raises :class:`MapError` (a ``ValueError``) naming the
file, the 1-based line and the 1-based column.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

PAPER_MAPS = ("tunnel_to_goal", "two_robot", "isr")
# The sparse-interaction benchmark (Melo & Veloso 2009) floor plans, smallest first.
SUITE_MAPS = ("mit", "pentagon", "cit", "suny", "cmu")
TWO_AGENT_MAPS = PAPER_MAPS + SUITE_MAPS
# Three and four agents: the tunnel family and the 2-robot game's rooms.
N_AGENT_MAPS = ("tunnel_to_goal_3", "tunnel_to_goal_4", "four_robot")
BUNDLED_MAPS = TWO_AGENT_MAPS + N_AGENT_MAPS

# Actions N, E, S, W as (row, column) offsets.
ACTION_OFFSETS = ((-1, 0), (0, 1), (1, 0), (0, -1))
# Cell numbers are 16-bit in the step's packed move table: a map has at most this many free
# cells. Agents are the start digits 1-9.
MAX_FREE_CELLS = 0xFFFF


class MapError(ValueError):
    """A malformed map, with the file, 1-based line and column of the fault."""

    def __init__(self, source: str, line: int, column: int, message: str):
        self.source, self.line, self.column = source, line, column
        super().__init__(f"{source}:{line}:{column}: {message}")


@dataclasses.dataclass(frozen=True, eq=False)
class GridMap:
    """An immutable, validated gridworld.

    Cells are (row, column) pairs; free cells are numbered 0..F-1 row-major,
    which is the numbering every table of the environment uses.

    Attributes:
      name: the map's name (file stem).
      text: the source text, comments included.
      blocked: [H, W] bool, True for '###' cells.
      wall_east: [H, W] bool, a wall between (r, c) and (r, c+1); the last
        column's entry is the outer border.
      wall_south: [H, W] bool, a wall between (r, c) and (r+1, c).
      starts: per agent, the (row, column) of its start.
      goals: per agent, the (row, column) of its goal.
      comments: the comment lines, without the leading ';'.
    """

    name: str
    text: str
    blocked: np.ndarray
    wall_east: np.ndarray
    wall_south: np.ndarray
    starts: tuple[tuple[int, int], ...]
    goals: tuple[tuple[int, int], ...]
    comments: tuple[str, ...] = ()

    @property
    def height(self) -> int:
        return self.blocked.shape[0]

    @property
    def width(self) -> int:
        return self.blocked.shape[1]

    @property
    def n_agents(self) -> int:
        return len(self.starts)

    @functools.cached_property
    def free_cells(self) -> tuple[tuple[int, int], ...]:
        """Free cells in row-major order: index i is cell number i."""
        rows, cols = np.nonzero(~self.blocked)
        return tuple(zip(rows.tolist(), cols.tolist()))

    @functools.cached_property
    def numbers(self) -> np.ndarray:
        """[H, W] int32: each free cell's number, -1 for a blocked cell."""
        numbers = np.full(self.blocked.shape, -1, np.int32)
        numbers[~self.blocked] = np.arange(self.n_free, dtype=np.int32)
        return frozen(numbers)

    @property
    def n_free(self) -> int:
        return int((~self.blocked).sum())

    def cell_number(self, cell: tuple[int, int]) -> int:
        number = int(self.numbers[tuple(cell)])
        if number < 0:
            raise ValueError(f"{cell} is a blocked cell of {self.name}")
        return number

    @functools.cached_property
    def walls(self) -> np.ndarray:
        """[H, W, 4] bool: moving from the cell with the action crosses a wall edge or leaves
        the grid (actions N, E, S, W)."""
        height, width = self.blocked.shape
        walls = np.ones((height, width, 4), bool)
        walls[1:, :, 0] = self.wall_south[:-1, :]
        walls[:, :-1, 1] = self.wall_east[:, :-1]
        walls[:-1, :, 2] = self.wall_south[:-1, :]
        walls[:, 1:, 3] = self.wall_east[:, :-1]
        return frozen(walls)

    def is_wall(self, cell: tuple[int, int], action: int) -> bool:
        """True when moving from ``cell`` with ``action`` crosses a wall edge or leaves the grid."""
        return bool(self.walls[cell[0], cell[1], action])

    def move(self, cell: tuple[int, int], action: int) -> tuple[tuple[int, int], bool]:
        """The cell reached by one single-agent move and whether it bumped (blocked or wall)."""
        r, c = cell
        dr, dc = ACTION_OFFSETS[action]
        if self.is_wall(cell, action) or self.blocked[r + dr, c + dc]:
            return (r, c), True
        return (r + dr, c + dc), False

    def render(self, numbering: bool = True, agents=None) -> str:
        """The map as box art; with ``numbering`` each free cell shows its cell number
        instead of its start and goal marks, the cells widened to fit the largest number.
        ``agents``: per agent its (row, column) now, or None where it has left the map: the
        agents' digits stand where they are instead of at their starts."""
        width = max(3, len(str(self.n_free - 1))) if numbering else 3
        marks = {}
        for k, cell in enumerate(self.starts if agents is None else agents):
            if cell is not None:
                marks[cell] = marks.get(cell, "") + str(k + 1)
        for k, cell in enumerate(self.goals):
            marks[cell] = marks.get(cell, "") + chr(ord("a") + k)
        lines = []
        for r in range(self.height):
            top = "+"
            for c in range(self.width):
                wall = r == 0 or self.wall_south[r - 1, c]
                top += ("-" if wall else " ") * width + "+"
            lines.append(top)
            row = "|"
            for c in range(self.width):
                if self.blocked[r, c]:
                    label = "#" * width
                else:
                    label = (str(self.numbers[r, c]) if numbering
                             else marks.get((r, c), ".")[:3]).center(width)
                row += label + ("|" if self.wall_east[r, c] else " ")
            lines.append(row)
        lines.append("+" + ("-" * width + "+") * self.width)
        return "\n".join(lines)


def frozen(array: np.ndarray) -> np.ndarray:
    """``array``, made read-only: a GridMap's arrays are immutable."""
    array.setflags(write=False)
    return array
