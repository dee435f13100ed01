"""A picture of a map with its agents where they are: an RGB array, the frame people put in
videos (PettingZoo's ``rgb_array`` render mode).

Free cells are white, blocked cells grey, walls black lines; each agent's goal is a square of
its colour, lighter, and the agent a disc of its colour.
"""

from __future__ import annotations

import numpy as np

CELL = 32  # pixels a side
COLOURS = np.array([[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189],
                    [255, 127, 14], [140, 86, 75], [227, 119, 194], [127, 127, 127],
                    [188, 189, 34]], np.uint8)


def picture(grid, agents) -> np.ndarray:
    """[height * CELL + 1, width * CELL + 1, 3] uint8 of ``grid`` (a GridMap) with each agent
    at its (row, column) in ``agents`` (None: it has left the map)."""
    height, width = grid.height * CELL + 1, grid.width * CELL + 1
    image = np.full((height, width, 3), 255, np.uint8)
    for r in range(grid.height):
        for c in range(grid.width):
            if grid.blocked[r, c]:
                image[r * CELL:(r + 1) * CELL, c * CELL:(c + 1) * CELL] = 150
    for k, (r, c) in enumerate(grid.goals):
        light = (255 - (255 - COLOURS[k % len(COLOURS)].astype(int)) // 2).astype(np.uint8)
        image[r * CELL + 4:(r + 1) * CELL - 3, c * CELL + 4:(c + 1) * CELL - 3] = light
    yy, xx = np.mgrid[0:CELL, 0:CELL]
    disc = (yy - CELL / 2) ** 2 + (xx - CELL / 2) ** 2 <= (CELL * 0.35) ** 2
    for k, cell in enumerate(agents):
        if cell is not None:
            r, c = cell
            image[r * CELL:(r + 1) * CELL, c * CELL:(c + 1) * CELL][disc] = \
                COLOURS[k % len(COLOURS)]
    _walls(image, grid)
    return image


def _walls(image, grid) -> None:
    image[0, :] = image[-1, :] = image[:, 0] = image[:, -1] = 0
    for r in range(grid.height):
        for c in range(grid.width):
            if grid.wall_east[r, c]:
                image[r * CELL:(r + 1) * CELL + 1, (c + 1) * CELL] = 0
            if r + 1 < grid.height and grid.wall_south[r, c]:
                image[(r + 1) * CELL, c * CELL:(c + 1) * CELL + 1] = 0
