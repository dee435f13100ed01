"""Figures from per-episode metrics (matplotlib, headless).

Figures take plain arrays: curves[map][learner][metric] = [S, E] and never run anything.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
# SVG element ids from a fixed salt instead of random ones: the same figure, the same bytes.
matplotlib.rcParams["svg.hashsalt"] = "twoobserve-jax"
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twoobserve_jax.analysis.statistics import (DEFAULT_STATISTIC, STATISTIC_TEXT,  # noqa: E402
                                                curve_aggregate, moving_average, window_text)

LEARNER_STYLE = {"il": ("tab:blue", "il (independent)"), "js": ("tab:orange", "js (joint state)"),
                 "mmdp": ("tab:green", "mmdp (joint action)"), "2observe": ("tab:red", "2observe")}
ROWS = (("steps", "steps per episode"), ("collisions", "collisions per episode"),
        ("coordinations", "coordinations per episode"))
MAX_POINTS = 600


def save(fig, paths) -> None:
    """Write ``fig`` to each path, its format by the suffix, with no date in the file: the
    same figure gives the same bytes (an SVG's ids are salted above)."""
    for path in paths:
        metadata = {"Date": None} if str(path).endswith(".svg") else None
        fig.savefig(path, dpi=110, metadata=metadata)


def _thin(x: np.ndarray, log: bool = False):
    """At most about MAX_POINTS indices of x: evenly spaced, or evenly on a log axis."""
    if log:
        return np.unique(np.geomspace(1, len(x), MAX_POINTS).astype(int)) - 1
    return slice(None, None, max(1, len(x) // MAX_POINTS))


def comparison_figure(panels: dict, styles: dict, window: int, title: str, paths: list[Path],
                      optima: dict | None = None, height: float = 9.5,
                      log_episodes: bool = False,
                      statistic: str = DEFAULT_STATISTIC, column_width: float = 5.2) -> None:
    """Columns = maps, rows = steps, collisions, coordinations; one line per run: the
    ``statistic`` over seeds of their moving averages (default the interquartile mean), with
    its 95% bootstrap interval (minmax: the range) as a band.

    panels[map][run][metric] = [S, E]; styles[run] = (color, legend label[, line style]);
    optima[map]: the joint optimum, drawn on the steps axis. ``log_episodes``: a log episode
    axis, which gives the first episodes, where runs differ most, room."""
    maps = list(panels)
    fig, axes = plt.subplots(len(ROWS), len(maps), figsize=(column_width * len(maps), height),
                             squeeze=False, sharex=True)
    for col, name in enumerate(maps):
        for row, (metric, label) in enumerate(ROWS):
            ax = axes[row, col]
            silent, top = [], 0.0
            for run, per_metric in panels[name].items():
                color, legend, *dashes = styles.get(run, ("black", run))
                if metric != "steps" and not np.any(per_metric[metric]):
                    silent.append(legend.split(" (")[0])  # all zero: named, not drawn over
                    continue
                smoothed = moving_average(per_metric[metric], window)
                mean, low, high = curve_aggregate(smoothed, statistic)
                episode = np.arange(1, smoothed.shape[-1] + 1)
                thin = _thin(episode, log_episodes)
                ax.plot(episode[thin], mean[thin], color=color, lw=1.4, label=legend,
                        ls=dashes[0] if dashes else "-")
                top = max(top, float(np.nanmax(mean)))
                # Steps are >= 1; on the log axis a band reaching below that says nothing.
                floor = 1.0 if metric == "steps" else 0.0
                ax.fill_between(episode[thin], np.maximum(low[thin], floor), high[thin],
                                color=color, alpha=0.18, lw=0)
            if silent:
                ax.text(0.98, 0.95, f"{', '.join(silent)}: 0 in every episode", fontsize=7,
                        ha="right", va="top", transform=ax.transAxes, color="0.3")
            if metric == "steps":
                ax.set_yscale("log")
                if optima is not None:
                    ax.axhline(optima[name], color="black", ls="--", lw=1,
                               label=f"joint optimum ({optima[name]})")
                ax.set_title(name)
            elif top > 0:  # the lines decide the range; a wide band is cut at the top
                ax.set_ylim(0, 1.15 * top)
            if log_episodes:
                ax.set_xscale("log")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3, which="both")
            if row == len(ROWS) - 1:
                ax.set_xlabel("episode")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97 if height >= 9 else 0.94))
    save(fig, paths)
    plt.close(fig)


def figure3(curves: dict, optima: dict, window: int, seeds: int, episodes: int,
            paths: list[Path], statistic: str = DEFAULT_STATISTIC) -> None:
    """Figure 3: curves[map][learner][metric] = [S, E], one line per learner."""
    comparison_figure(curves, LEARNER_STYLE, window,
                      f"Figure 3 reproduced: {seeds} seeds, {window_text(window)}; "
                      f"{STATISTIC_TEXT[statistic]}", paths, optima=optima,
                      statistic=statistic)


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
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=min(len(labels), 5))
    fig.suptitle("What 2observe learned to observe: p(coordinate | distance) after training",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0.08, 1, 0.94))
    save(fig, paths)
    plt.close(fig)


def transfer_figure(panels: dict, window: int, source: str, paths: list[Path]) -> None:
    """Columns = target maps; rows = steps, collisions, coordinations over the first episodes;
    2observe from scratch vs started from the GLAs trained on ``source``.

    panels[map] = {"scratch": {metric: [S, E]}, "transfer": {metric: [S, E]}}"""
    styles = {"scratch": ("tab:gray", "from scratch"),
              "transfer": ("tab:red", f"GLA from {source}")}
    comparison_figure(panels, styles, window,
                      f"Transfer: 2observe started from GLA parameters learned on {source}\n"
                      f"({STATISTIC_TEXT[DEFAULT_STATISTIC]}; {window_text(window)})",
                      paths, height=8.5)


# Up to this many lines get a legend entry each; beyond it lines are coloured by value.
LEGEND_LINES = 12


def _spans_decades(values: np.ndarray) -> bool:
    """A log axis pays: every value is positive (a zero would vanish from it, and a curve at
    zero is often the best one) and they span more than a decade and a half."""
    finite = values[np.isfinite(values)]
    return finite.size > 0 and finite.min() > 0 and finite.max() / finite.min() >= 30


def _line_label(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items()) or "all runs"


def sweep_figure(lines: list, metric: str, title: str, path: Path, x=None,
                 x_label: str = "episode") -> None:
    """Learning curves of a sweep: lines = [(params, (estimate, low, high) [E])], one per grid
    point or group, over ``x`` [E] (default: episodes 1..E). A log y axis where the curves
    span decades; with more than LEGEND_LINES lines, colour follows the line's order in the
    grid (a colour bar names the first axis's values) instead of a legend entry each."""
    fig, ax = plt.subplots(figsize=(8.5, 5.2))
    many = len(lines) > LEGEND_LINES
    cmap = plt.get_cmap("viridis")
    episode = np.asarray(x) if x is not None else \
        np.arange(1, len(lines[0][1][0]) + 1) if lines else np.arange(1)
    everything = np.concatenate([np.ravel(band) for _, bands in lines for band in bands])
    log_y = _spans_decades(everything)
    for k, (params, (estimate, low, high)) in enumerate(lines):
        color = cmap(k / max(1, len(lines) - 1)) if many else f"C{k % 10}"
        thin = _thin(episode)
        ax.plot(episode[thin], estimate[thin], color=color, lw=1.0 if many else 1.4,
                label=None if many else _line_label(params))
        if not many:
            floor = low[thin] if not log_y else np.maximum(low[thin], estimate[thin].min() / 10)
            ax.fill_between(episode[thin], floor, high[thin], color=color, alpha=0.15, lw=0)
    if log_y:
        ax.set_yscale("log")
    if len(episode) > 1 and episode[0] > 0 and episode[-1] / episode[0] >= 1000:
        ax.set_xscale("log")
    if many:
        first_axis = list(lines[0][0])[:1]
        mappable = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, len(lines) - 1))
        bar = fig.colorbar(mappable, ax=ax)
        bar.set_label("grid point, in the grid's order" + (
            f" ({first_axis[0]} varies slowest)" if first_axis else ""))
        ticks = np.linspace(0, len(lines) - 1, min(6, len(lines))).round().astype(int)
        bar.set_ticks(ticks)
        bar.set_ticklabels([_line_label(lines[t][0]) for t in ticks], fontsize=7)
    else:
        ax.legend(fontsize=8)
    ax.set_xlabel(x_label)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3, which="both")
    ax.set_title("\n".join(textwrap.wrap(title, 95)), fontsize=9)
    fig.tight_layout()
    save(fig, [path])
    plt.close(fig)


def heatmap_figure(values: np.ndarray, axis_a: str, values_a: list, axis_b: str, values_b: list,
                   metric: str, title: str, path: Path) -> None:
    """The final metric over the A x B plane, one cell per pair, each cell labelled; a log
    colour scale where the values span decades."""
    from matplotlib.colors import LogNorm

    fig, ax = plt.subplots(figsize=(max(6.0, 3.0 + 0.75 * len(values_b)),
                                    max(4.0, 2.0 + 0.6 * len(values_a))))
    norm = LogNorm() if _spans_decades(values) and (values > 0).all() else None
    image = ax.imshow(values, cmap="viridis_r", norm=norm, aspect="auto")
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            ax.text(j, i, f"{values[i, j]:.3g}", ha="center", va="center", fontsize=7,
                    color="white" if image.norm(values[i, j]) > 0.5 else "black")
    ax.set_xticks(range(len(values_b)), [str(v) for v in values_b], fontsize=8, rotation=45)
    ax.set_yticks(range(len(values_a)), [str(v) for v in values_a], fontsize=8)
    ax.set_xlabel(axis_b)
    ax.set_ylabel(axis_a)
    fig.colorbar(image, ax=ax).set_label(metric)
    ax.set_title("\n".join(textwrap.wrap(title, 60)), fontsize=9)
    fig.tight_layout()
    save(fig, [path])
    plt.close(fig)
