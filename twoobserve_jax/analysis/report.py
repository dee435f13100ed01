"""Reading a sweep: one row per grid point (or per value of one axis), and its curves.

    rows = sweep_table("runs/sweep", tail=500, by="alpha", sort="steps")
    curves = sweep_curves("runs/sweep", metric="steps", window=100)

A result directory (a run, or merged shards) holds metrics [G, S, E] and the grid in
config.json. Each row's numbers come from the runs of its grid points: per seed, the mean of
a metric over the last ``tail`` episodes; over seeds, the chosen statistic (default the
interquartile mean with a 95% stratified bootstrap interval, ``statistics.aggregate``). With
``by`` the runs of every grid point that shares that axis's value are pooled, each point a
stratum of the bootstrap. Curves are moving averages over ``window`` episodes
(``statistics.moving_average``); a table and a heatmap read the same last ``tail`` episodes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from twoobserve_jax.analysis.statistics import (DEFAULT_STATISTIC, STATISTIC_TEXT, aggregate,
                                                check_statistic, curve_aggregate, moving_average,
                                                greedy_summary, greedy_text, point_estimate,
                                                settle_episode, settle_text)
from twoobserve_jax.files.results import load_evaluation, load_result
from twoobserve_jax.options import (DEFAULT_DEEP_TAIL, DEFAULT_DEEP_WINDOW, DEFAULT_TAIL,
                                    DEFAULT_WINDOW, ConfigError, episode_metrics)

REPORTED = ("steps", "collisions", "coordinations")
# The moving average a settle episode is read from: 100 episodes, or a tenth of a short run.
SETTLE_SMOOTHING = 100


class Sweep:
    """A result directory's metrics [G, S, E] and grid, and the groups of its grid points."""

    def __init__(self, directory):
        directory = Path(directory)
        if not (directory / "config.json").exists():
            raise ConfigError(f"{directory} is not a result directory (no config.json)")
        self.metrics, self.config = load_result(directory)
        self.evaluation = load_evaluation(directory)
        if self.config.get("shard") is not None:
            raise ConfigError(f"{directory} is a partial result (shard "
                              f"{'/'.join(map(str, self.config['shard']))}): merge the shards "
                              f"first (twoobserve merge)")
        self.directory = directory
        self.points = self.config["points"]
        self.axes = list(self.config["grid"])
        self.episodes = int(self.config["episodes"])
        # A deep learner's result: its "episodes" are the learning curve's checkpoints.
        self.deep = is_deep(self.config)
        self.unit = unit_of(self.config)
        self.default_window = DEFAULT_DEEP_WINDOW if self.deep else DEFAULT_WINDOW

    def x_values(self) -> tuple[np.ndarray, str]:
        """A curve's x axis: the episode, or a deep result's environment steps a seed."""
        if self.deep:
            return np.asarray(self.config["env_steps"]), "environment steps a seed"
        return np.arange(1, self.episodes + 1), "episode"

    def useful_steps(self, points: list[int]) -> int:
        """The environment steps the runs of these points took: every training episode's,
        or a deep result's training steps."""
        if self.deep:
            return int(self.config["env_steps"][-1]) * self.config["seeds"] * len(points)
        steps, _ = self.runs("steps", points)
        return int(steps.sum(dtype=np.int64))

    def groups(self, by: str | None = None) -> list[tuple[dict, list[int]]]:
        """[(the row's hyperparameters, its grid point indices)]: every point, or one row per
        value of axis ``by`` (in the grid's order) pooling the points that share it."""
        if by is None:
            return [({axis: p[axis] for axis in self.axes}, [g]) for g, p in enumerate(self.points)]
        if by not in self.axes:
            raise ConfigError(f"--by {by}: not an axis of this grid "
                              f"({', '.join(self.axes) or 'it has none'})")
        values = self.config["grid"][by]
        return [({by: v}, [g for g, p in enumerate(self.points) if p[by] == v]) for v in values]

    def runs(self, name: str, points: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """([R, E] the metric of every seed of these points, [R] the point of each row); a
        per-agent metric ([G, S, E, n]: returns, cq's augmented states) as the mean over
        agents."""
        if name not in self.metrics:
            raise ConfigError(f"unknown metric {name!r}; this result has "
                              f"{', '.join(sorted(self.metrics))}")
        values = self.metrics[name][points]
        if values.ndim == 4:
            values = values.mean(-1)
        return (values.reshape(-1, values.shape[-1]),
                np.repeat(np.asarray(points), values.shape[1]))


def sweep_table(directory, tail: int | None = None, by: str | None = None,
                statistic: str = DEFAULT_STATISTIC, sort: str | None = None,
                descending: bool = False) -> list[dict]:
    """One dict per grid point (or per value of ``by``): its hyperparameters, then for each
    of steps, collisions and coordinations over the last ``tail`` episodes the statistic
    and its interval (``steps``, ``steps_low``, ``steps_high``), the settle episode (None: it
    never settled), the truncated fraction, useful steps, and the runs pooled. Sorted by
    ``sort`` (a column). ``tail`` None: 500 episodes, a deep result's last checkpoint."""
    check_statistic(statistic)
    if tail is not None and tail < 1:
        raise ConfigError(f"--tail {tail}: must be >= 1")
    sweep = Sweep(directory)
    tail = read_tail(sweep.config, tail)
    rows = []
    for params, points in sweep.groups(by):
        row = dict(params)
        for name in REPORTED:
            runs, strata = sweep.runs(name, points)
            last = runs[:, -tail:].astype(np.float64).mean(1)
            estimate, low, high = aggregate(last, statistic, strata=strata)
            row.update({name: float(estimate), f"{name}_low": float(low),
                        f"{name}_high": float(high)})
        steps, _ = sweep.runs("steps", points)
        truncated, _ = sweep.runs("truncated", points)
        row["settle_episode"] = settle_episode(steps, min(SETTLE_SMOOTHING,
                                                          max(1, sweep.episodes // 10)),
                                               tail, statistic=statistic)
        row["truncated_fraction"] = float(truncated.mean())
        row["useful_steps"] = sweep.useful_steps(points)
        row["runs"] = int(steps.shape[0])
        for name in episode_metrics(sweep.config["learner"]):  # per agent, at the last episode
            row[f"{name}_end"] = float(sweep.metrics[name][points][:, :, -1].mean())
        if sweep.evaluation is not None:
            row.update(greedy_summary({k: v[points].reshape(-1, *v.shape[2:])
                                       for k, v in sweep.evaluation.items()}))
        rows.append(row)
    if sort is not None and rows:
        key = SORT_NAMES.get(sort, sort.replace(" ", "_"))
        if key not in rows[0]:
            names = [k for k in rows[0] if not k.endswith(("_low", "_high"))]
            raise ConfigError(f"--sort {sort}: not a column; use a column's header "
                              f"({', '.join(SORT_NAMES)}) or one of {', '.join(names)}")
        rows.sort(key=lambda r: r[key], reverse=descending)
    return rows


# The Markdown table's headers that name a row field of another name (``--sort`` takes both).
SORT_NAMES = {"settles": "settle_episode", "truncated": "truncated_fraction",
              "useful steps": "useful_steps", "greedy own steps": "greedy_own_steps",
              "greedy collisions": "greedy_collisions"}


def is_deep(config: dict) -> bool:
    """Whether a result's config.json is a deep learner's (``twoobserve deep``)."""
    return config.get("kind") == "deep"


def unit_of(config: dict) -> str:
    """What a result's "episodes" axis counts: episodes, or a deep result's checkpoints."""
    return "checkpoint" if is_deep(config) else "episode"


def read_tail(config: dict, tail: int | None) -> int:
    """The episodes (a deep result: checkpoints) a table reads: ``tail`` (None: 500, a deep
    result's last checkpoint), at most all."""
    default = DEFAULT_DEEP_TAIL if is_deep(config) else DEFAULT_TAIL
    return min(default if tail is None else tail, int(config["episodes"]))


def sweep_curves(directory, metric: str = "steps", window: int | None = None,
                 by: str | None = None,
                 statistic: str = DEFAULT_STATISTIC) -> tuple[list[tuple[dict, tuple]], Sweep]:
    """[(the line's hyperparameters, (estimate, low, high) [E] each)] of the ``window``-episode
    moving average (None: 100 episodes, a deep result's every checkpoint), one line per grid
    point or per value of ``by``; and the sweep."""
    check_statistic(statistic)
    if window is not None and window < 1:
        raise ConfigError(f"--window {window}: must be >= 1")
    sweep = Sweep(directory)
    window = sweep.default_window if window is None else window
    lines = []
    for params, points in sweep.groups(by):
        runs, strata = sweep.runs(metric, points)
        lines.append((params, curve_aggregate(moving_average(runs, window), statistic,
                                              strata)))
    return lines, sweep


def heatmap_values(directory, axes: tuple[str, str], metric: str = "steps",
                   tail: int | None = None, statistic: str = DEFAULT_STATISTIC):
    """(values [len(A), len(B)] of the statistic over the last ``tail`` episodes, pooling the
    other axes, A's values, B's values): the numbers ``sweep_table`` gives those points."""
    check_statistic(statistic)
    sweep = Sweep(directory)
    a, b = axes
    for axis in axes:
        if axis not in sweep.axes:
            raise ConfigError(f"--heatmap {a},{b}: {axis} is not an axis of this grid "
                              f"({', '.join(sweep.axes) or 'it has none'})")
    if a == b:
        raise ConfigError(f"--heatmap {a},{b}: name two different axes")
    tail = read_tail(sweep.config, tail)
    values_a, values_b = sweep.config["grid"][a], sweep.config["grid"][b]
    grid = np.full((len(values_a), len(values_b)), np.nan)
    for i, va in enumerate(values_a):
        for j, vb in enumerate(values_b):
            points = [g for g, p in enumerate(sweep.points) if p[a] == va and p[b] == vb]
            runs, _ = sweep.runs(metric, points)
            grid[i, j] = float(point_estimate(runs[:, -tail:].astype(np.float64).mean(1),
                                              statistic))
    return grid, values_a, values_b, sweep.config


def intro(statistic: str, tail: int, unit: str, greedy: bool) -> str:
    """What a table's columns read, for a tabular result (``unit`` "episode") or a deep
    learner's (``unit`` "checkpoint": its learning curve's greedy evaluations)."""
    if unit == "checkpoint":
        return (f"The last {tail} checkpoint(s) of each seed's learning curve (its greedy "
                f"evaluations during training; config.json's env_steps); "
                f"{STATISTIC_TEXT[statistic]}. steps, collisions: of a greedy episode; "
                f"'settles': the checkpoint from which the seeds' steps stay within 10% of "
                f"their final value ('no': never); 'truncated': the share of greedy "
                f"evaluations in which some agent never arrived; 'useful steps': the "
                f"environment steps of training. Greedy: the last checkpoint's evaluation "
                f"episodes: the mean over agents of their own steps to the goal (the cap for "
                f"one that never arrives), mean over seeds [95% bootstrap interval], with the "
                f"share of episodes in which every agent arrived.")
    return (f"Last {tail} episodes per seed; {STATISTIC_TEXT[statistic]}. 'settles': the "
            f"episode from which the seeds' smoothed steps stay within 10% of their final "
            f"value ('no': never); 'useful steps': the environment steps of every episode "
            f"(the work the run had to do)."
            + (" Greedy: the evaluation episodes after training (epsilon 0, nothing "
               "learns): the mean over agents of their own steps to the goal (the cap for "
               "one that never arrives), mean over seeds [95% bootstrap interval], with the "
               "share of episodes in which every agent arrived." if greedy else ""))


def markdown(rows: list[dict], statistic: str = DEFAULT_STATISTIC, tail: int | None = None,
             title: str | None = None, unit: str = "episode") -> str:
    """The table as Markdown: each reported metric as 'estimate [low, high]'."""
    if not rows:
        return ""
    params = [k for k in rows[0] if k not in _COLUMNS and not k.endswith(("_low", "_high",
                                                                          "_end"))
              and k not in REPORTED and not k.startswith("greedy_")]
    ends = [k for k in rows[0] if k.endswith("_end")]
    greedy = "greedy_arrived" in rows[0]
    head = (params + list(REPORTED) + [f"{k[:-4]} per agent (last episode)" for k in ends]
            + (["greedy own steps (arrived)", "greedy collisions"] if greedy else [])
            + ["settles", "truncated", "useful steps", "runs"])
    lines = []
    if title:
        lines += [f"# {title}", ""]
    lines += [intro(statistic, tail, unit, greedy), ""] if tail else []
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r[k]) for k in params]
        cells += [f"{r[m]:.3g} [{r[m + '_low']:.3g}, {r[m + '_high']:.3g}]" for m in REPORTED]
        cells += [f"{r[k]:.3g}" for k in ends]
        if greedy:
            cells += [greedy_text(r), f"{r['greedy_collisions']:.3g}"]
        cells += [settle_text(r["settle_episode"]), f"{100 * r['truncated_fraction']:.2f}%",
                  f"{r['useful_steps']:,}", str(r["runs"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_COLUMNS = {"settle_episode", "truncated_fraction", "useful_steps", "runs"}


def to_json(rows: list[dict], **meta) -> str:
    return json.dumps({**meta, "rows": rows}, indent=2)
