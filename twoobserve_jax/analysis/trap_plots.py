"""The figure of a lane that stays trapped: where its agents go, what they have learned there,
and how the lanes that escaped escaped. Plain arrays in, no JAX (``scripts/trap_figures.py``
makes the arrays from a pilot's checkpoint).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twoobserve_jax.analysis.plots import plt, save
from twoobserve_jax.world.gridmap import GridMap

# Arrow offsets (dx, dy) of the four moves on a plot whose y axis points down, in the
# rules' action order (docs/rules.md): up, right, down, left.
ARROWS = ((0, -0.3), (0.3, 0), (0, 0.3), (-0.3, 0))


def cell_image(grid: GridMap, per_cell: np.ndarray) -> np.ndarray:
    """[H, W] float: ``per_cell`` [F] laid out over the map, NaN on blocked cells."""
    image = np.full(grid.blocked.shape, np.nan)
    rows, cols = np.nonzero(~grid.blocked)
    image[rows, cols] = per_cell
    return image


def draw_walls(ax, grid: GridMap) -> None:
    """The map's walls and outer border as black lines (cell (r, c) spans [c, c+1] x [r, r+1]
    around its centre)."""
    height, width = grid.blocked.shape
    for r, c in zip(*np.nonzero(grid.wall_east)):
        ax.plot([c + 0.5, c + 0.5], [r - 0.5, r + 0.5], color="black", lw=1.6)
    for r, c in zip(*np.nonzero(grid.wall_south)):
        ax.plot([c - 0.5, c + 0.5], [r + 0.5, r + 0.5], color="black", lw=1.6)
    ax.plot([-0.5, width - 0.5, width - 0.5, -0.5, -0.5],
            [-0.5, -0.5, height - 0.5, height - 0.5, -0.5], color="black", lw=1.6)
    ax.set_xticks([])
    ax.set_yticks([])


def _mark(ax, grid: GridMap, agent: int) -> None:
    (sr, sc), (gr, gc) = grid.starts[agent], grid.goals[agent]
    ax.text(sc, sr, "S", ha="center", va="center", color="white", weight="bold", fontsize=9)
    ax.text(gc, gr, "G", ha="center", va="center", color="white", weight="bold", fontsize=9)


def trap_figure(grid: GridMap, visits: np.ndarray, q: np.ndarray, lengths: np.ndarray,
                trapped_steps: list[int], title: str, path: Path,
                gla: np.ndarray | None = None) -> None:
    """One trapped lane: per agent (columns) the share of the traced steps spent in each cell
    (log colour) and the greedy value max_a Q with the greedy move's arrow at the cells it
    visited; below, the distribution of every lane's ended episode lengths (the share at
    least as long, log-log) with the trapped lanes' current lengths, and for 2observe
    p(coordinate) by distance.

    visits [n, F] steps per cell; q [n, F, A]; lengths: ended episodes' steps (any lane);
    gla: [n, D] p(coordinate) at distances 1..D, or None."""
    n = visits.shape[0]
    fig, axes = plt.subplots(3, max(n, 2), figsize=(3.6 * max(n, 2), 10), squeeze=False)
    for agent in range(n):
        share = visits[agent] / max(visits[agent].sum(), 1)
        ax = axes[0, agent]
        image = cell_image(grid, np.where(share > 0, share, np.nan))
        shown = ax.imshow(np.log10(image), cmap="magma", vmin=-6, vmax=0)
        draw_walls(ax, grid)
        _mark(ax, grid, agent)
        ax.set_title(f"agent {agent + 1}: where it is (log10 share of steps)", fontsize=8)
        fig.colorbar(shown, ax=ax, fraction=0.046)
        ax = axes[1, agent]
        value = q[agent].max(-1)
        shown = ax.imshow(cell_image(grid, value), cmap="coolwarm_r",
                          vmin=-np.abs(value).max() - 1e-9, vmax=np.abs(value).max() + 1e-9)
        draw_walls(ax, grid)
        _mark(ax, grid, agent)
        for (r, c), cell_q, seen in zip(grid.free_cells, q[agent], visits[agent]):
            action = int(np.argmax(cell_q))
            if seen and action < len(ARROWS):
                dx, dy = ARROWS[action]
                ax.arrow(c - dx / 2, r - dy / 2, dx, dy, head_width=0.15, color="black", lw=0.6)
        ax.set_title(f"agent {agent + 1}: max_a Q, greedy move where it went", fontsize=8)
        fig.colorbar(shown, ax=ax, fraction=0.046)
    for agent in range(n, axes.shape[1]):
        axes[0, agent].axis("off")
        axes[1, agent].axis("off")
    _escapes(axes[2, 0], lengths, trapped_steps)
    ax = axes[2, 1]
    if gla is None:
        ax.axis("off")
    else:
        for agent in range(gla.shape[0]):
            ax.plot(np.arange(1, gla.shape[1] + 1), gla[agent], marker="o", ms=3,
                    label=f"agent {agent + 1}")
        ax.set_xlabel("Manhattan distance to the other agent")
        ax.set_ylabel("p(coordinate)")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7)
        ax.set_title("the GLAs of the trapped lane", fontsize=8)
    for extra in range(2, axes.shape[1]):
        axes[2, extra].axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    save(fig, [path])
    plt.close(fig)


def _escapes(ax, lengths: np.ndarray, trapped_steps: list[int]) -> None:
    """The share of ended episodes at least L steps long against L, and the trapped lanes'
    current episodes as vertical lines."""
    ordered = np.sort(np.asarray(lengths, np.float64))
    if ordered.size:
        share = 1.0 - np.arange(ordered.size) / ordered.size
        ax.loglog(ordered, share, color="tab:blue", label="ended episodes, every lane")
    for k, steps in enumerate(trapped_steps):
        ax.axvline(steps, color="tab:red", ls="--",
                   label="trapped lanes' current episodes" if k == 0 else None)
    ax.set_xlabel("episode length L (steps)")
    ax.set_ylabel("share of episodes >= L")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("how the others escaped: episode lengths", fontsize=8)
