"""Figures from per-episode metrics (matplotlib, headless).

Figures take plain arrays: curves[map][learner][metric] = [S, E] and never run anything.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twoobserve_jax.analysis import mean_and_band, moving_average  # noqa: E402

LEARNER_STYLE = {"il": ("tab:blue", "il (independent)"), "js": ("tab:orange", "js (joint state)"),
                 "mmdp": ("tab:green", "mmdp (joint action)"), "2observe": ("tab:red", "2observe")}
ROWS = (("steps", "steps per episode"), ("collisions", "collisions per episode"),
        ("coordinations", "coordinations per episode"))
MAX_POINTS = 600


def _thin(x: np.ndarray, log: bool = False):
    """At most about MAX_POINTS indices of x: evenly spaced, or evenly on a log axis."""
    if log:
        return np.unique(np.geomspace(1, len(x), MAX_POINTS).astype(int)) - 1
    return slice(None, None, max(1, len(x) // MAX_POINTS))


def comparison_figure(panels: dict, styles: dict, window: int, title: str, paths: list[Path],
                      optima: dict | None = None, height: float = 9.5,
                      log_episodes: bool = False) -> None:
    """Columns = maps, rows = steps, collisions, coordinations; one line per run: the moving
    average of the seed mean, with the 95% interval over seeds as a band.

    panels[map][run][metric] = [S, E]; styles[run] = (color, legend label[, line style]);
    optima[map]: the joint optimum, drawn on the steps axis. ``log_episodes``: a log episode
    axis, which gives the first episodes, where runs differ most, room."""
    maps = list(panels)
    fig, axes = plt.subplots(len(ROWS), len(maps), figsize=(5.2 * len(maps), height),
                             squeeze=False, sharex=True)
    for col, name in enumerate(maps):
        for row, (metric, label) in enumerate(ROWS):
            ax = axes[row, col]
            for run, per_metric in panels[name].items():
                color, legend, *dashes = styles.get(run, ("black", run))
                smoothed = moving_average(per_metric[metric], window)
                mean, low, high = mean_and_band(smoothed)
                episode = np.arange(1, smoothed.shape[-1] + 1)
                thin = _thin(episode, log_episodes)
                ax.plot(episode[thin], mean[thin], color=color, lw=1.4, label=legend,
                        ls=dashes[0] if dashes else "-")
                # Steps are >= 1; on the log axis a band reaching below that says nothing.
                floor = 1.0 if metric == "steps" else 0.0
                ax.fill_between(episode[thin], np.maximum(low[thin], floor), high[thin],
                                color=color, alpha=0.18, lw=0)
            if metric == "steps":
                ax.set_yscale("log")
                if optima is not None:
                    ax.axhline(optima[name], color="black", ls="--", lw=1,
                               label=f"joint optimum ({optima[name]})")
                ax.set_title(name)
            if log_episodes:
                ax.set_xscale("log")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3, which="both")
            if row == len(ROWS) - 1:
                ax.set_xlabel("episode")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97 if height >= 9 else 0.94))
    for path in paths:
        fig.savefig(path, dpi=110)
    plt.close(fig)


def figure3(curves: dict, optima: dict, window: int, seeds: int, episodes: int,
            paths: list[Path]) -> None:
    """Figure 3: curves[map][learner][metric] = [S, E], one line per learner."""
    comparison_figure(curves, LEARNER_STYLE, window,
                      f"Figure 3 reproduced: mean over {seeds} seeds (band: 95% interval over "
                      f"seeds), moving average over {window} episodes", paths, optima=optima)


def gla_distance(panels: dict, paths: list[Path]) -> None:
    """Per map: the learned probability of coordinating at each Manhattan distance, per agent
    and feature map (mean over seeds, band min-max), beside the fraction of in-sight cell
    pairs at that distance from which a collision is possible.

    panels[map] = {"distances": [D], "danger": [D], "curves": {label: [S, n, D]}}"""
    maps = list(panels)
    fig, axes = plt.subplots(1, len(maps), figsize=(5.2 * len(maps), 4.2), squeeze=False)
    for col, name in enumerate(maps):
        ax = axes[0, col]
        panel = panels[name]
        d = panel["distances"]
        ax.bar(d, panel["danger"], color="0.85", label="in sight: collision possible (fraction)")
        for label, p in panel["curves"].items():
            for agent in range(p.shape[1]):
                style = "-" if agent == 0 else "--"
                color = "tab:red" if "distance" in label else "tab:purple"
                ax.plot(d, p[:, agent].mean(0), style, color=color, marker="o", ms=3,
                        label=f"{label}, agent {agent + 1}")
                ax.fill_between(d, p[:, agent].min(0), p[:, agent].max(0), color=color, alpha=0.1)
        ax.set_title(name)
        ax.set_xlabel("Manhattan distance between the agents")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if col == 0:
            ax.set_ylabel("p(coordinate)")
            ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("What 2observe learned to observe: p(coordinate | distance) after training",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    for path in paths:
        fig.savefig(path, dpi=110)
    plt.close(fig)


def transfer_figure(panels: dict, window: int, source: str, paths: list[Path]) -> None:
    """Columns = target maps; rows = steps, collisions, coordinations over the first episodes;
    2observe from scratch vs started from the GLAs trained on ``source``.

    panels[map] = {"scratch": {metric: [S, E]}, "transfer": {metric: [S, E]}}"""
    styles = {"scratch": ("tab:gray", "from scratch"),
              "transfer": ("tab:red", f"GLA from {source}")}
    comparison_figure(panels, styles, window,
                      f"Transfer: 2observe started from GLA parameters learned on {source}\n"
                      f"(mean over seeds, 95% band, moving average over {window} episodes)",
                      paths, height=8.5)
