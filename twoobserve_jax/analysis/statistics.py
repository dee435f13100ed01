"""Seed statistics of per-episode metrics: moving averages, robust intervals, settling,
summaries.

Everything takes arrays [S, E] (seeds x episodes) as the runner returns them per grid point.

Heavy tails are the rule here (one trapped seed can take 100x the steps of the others), so
the default statistic is the interquartile mean (IQM) with a 95% percentile bootstrap
interval over seeds, stratified by configuration when several are pooled: what Agarwal et
al. (2021, "Deep RL at the edge of the statistical precipice") recommend and ``rliable``
implements. It is written here in NumPy with a fixed bootstrap seed, so that the same
metrics always give the same interval (rliable draws from NumPy's global generator, and its
dependencies, arch, statsmodels, pandas and seaborn, are large for this one job). The
mean, the median and the min-max range stay available.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

STATISTICS = ("iqm", "mean", "median", "minmax")
DEFAULT_STATISTIC = "iqm"
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95
STATISTIC_TEXT = {
    "iqm": "interquartile mean over seeds (band: 95% stratified bootstrap interval)",
    "mean": "mean over seeds (band: 95% bootstrap interval)",
    "median": "median over seeds (band: 95% bootstrap interval)",
    "minmax": "mean over seeds (band: min-max over seeds)"}

def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over the last axis whose window grows with the episode:
    point t averages the last min(window, t // 2 + 1) episodes. A plain trailing window keeps
    the first, very long episodes in every point until episode ``window`` and then drops
    them all at once, a cliff that reads as a learning event; this window lets each go by
    episode 2t + 1 at the latest, so early points are less smoothed instead."""
    x = np.asarray(x, np.float64)
    csum = np.concatenate([np.zeros((*x.shape[:-1], 1)), np.cumsum(x, axis=-1)], -1)
    t = np.arange(x.shape[-1])
    width = np.minimum(window, t // 2 + 1)
    return (csum[..., t + 1] - csum[..., t + 1 - width]) / width


def window_text(window: int, unit: str = "episode") -> str:
    """How an axis label names ``moving_average``'s window (of episodes or checkpoints)."""
    if window == 1:
        return f"every {unit}"
    return f"moving average over min({window}, t/2 + 1) {unit}s"


def settle_episode(steps: np.ndarray, window: int, tail: int, tolerance: float = 0.1,
                   statistic: str = "mean") -> int | None:
    """The first episode from which the moving average of steps, aggregated over seeds by
    ``statistic`` (the seed mean, or 'iqm' / 'median' of the seeds' moving averages), stays
    within ``tolerance`` of its final value (the mean of the last ``tail`` episodes); None
    if the last episode is still outside (it never settled)."""
    steps = np.asarray(steps, np.float64)
    if statistic in ("mean", "minmax"):
        curve = moving_average(steps.mean(0), window)
    else:
        curve = point_estimate(moving_average(steps, window), statistic)
    final = curve[-tail:].mean()
    outside = np.abs(curve - final) > tolerance * max(final, 1e-9)
    if not outside.any():
        return 0
    last_outside = int(np.nonzero(outside)[0][-1])
    return last_outside + 1 if last_outside + 1 < len(curve) else None


def settle_text(episode: int | None) -> str:
    """A settle episode for a table: the episode, or 'no' for a run that never settled."""
    return "no" if episode is None else f"{episode:,}"


def summarise(metrics: dict[str, np.ndarray], tail: int, window: int) -> dict:
    """Summary of one configuration's metrics ([S, E] arrays): over the last ``tail`` episodes
    of each seed, for steps, collisions, coordinations: the IQM over seeds and its 95%
    bootstrap interval (``steps_iqm``, ``_iqm_low``, ``_iqm_high``), the mean (``steps``) and
    the min-max; the settle episode of the IQM curve; the fraction of truncated episodes;
    useful steps."""
    row = {}
    for name in ("steps", "collisions", "coordinations"):
        per_seed = metrics[name][:, -tail:].astype(np.float64).mean(1)
        row[name] = float(per_seed.mean())
        row[f"{name}_min"] = float(per_seed.min())
        row[f"{name}_max"] = float(per_seed.max())
        estimate, low, high = aggregate(per_seed, "iqm")
        row[f"{name}_iqm"], row[f"{name}_iqm_low"], row[f"{name}_iqm_high"] = (
            float(estimate), float(low), float(high))
    row["settle_episode"] = settle_episode(metrics["steps"], window, tail, statistic="iqm")
    row["truncated_fraction"] = float(metrics["truncated"].mean())
    row["useful_steps"] = int(metrics["steps"].astype(np.int64).sum())
    return row


def greedy_summary(evaluation: dict[str, np.ndarray]) -> dict:
    """Summary of one configuration's greedy evaluation ([S, V] arrays, ``own_steps``
    [S, V, n]): per seed the mean over its evaluation episodes, over seeds the mean and its
    95% bootstrap interval, of ``greedy_steps`` (the slowest agent's), ``greedy_own_steps``
    (the mean over agents of their own steps; an agent that never arrives counts at the cap)
    and ``greedy_collisions``; ``greedy_arrived``, the share of episodes in which every agent
    arrived; ``greedy_own_steps_arrived``, the mean own steps over those (None if none)."""
    columns = {"greedy_steps": evaluation["steps"],
               "greedy_own_steps": evaluation["own_steps"].mean(-1),
               "greedy_collisions": evaluation["collisions"]}
    row = {}
    for name, values in columns.items():
        per_seed = values.astype(np.float64).mean(1)
        estimate, low, high = aggregate(per_seed, "mean")
        row[name], row[f"{name}_low"], row[f"{name}_high"] = (float(estimate), float(low),
                                                              float(high))
    arrived = evaluation["arrived"].astype(bool)
    row["greedy_arrived"] = float(arrived.mean())
    row["greedy_own_steps_arrived"] = (float(columns["greedy_own_steps"][arrived].mean())
                                       if arrived.any() else None)
    return row


def greedy_text(row: dict) -> str:
    """A greedy mean with its arrival share beside it: '10.50 [10.40, 10.60] (100%)'."""
    return (f"{row['greedy_own_steps']:.2f} [{row['greedy_own_steps_low']:.2f}, "
            f"{row['greedy_own_steps_high']:.2f}] ({100 * row['greedy_arrived']:.0f}%)")


def check_statistic(statistic: str) -> None:
    if statistic not in STATISTICS:
        from twoobserve_jax.options import ConfigError
        raise ConfigError(f"unknown statistic {statistic!r}; choose one of "
                          f"{', '.join(STATISTICS)}")


def iqm(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """The interquartile mean along ``axis``: the mean of the middle half, after dropping
    floor(n / 4) values from each end (scipy.stats.trim_mean(x, 0.25), rliable's IQM)."""
    x = np.sort(np.asarray(x, np.float64), axis=axis)
    n = x.shape[axis]
    cut = int(0.25 * n)
    return np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis)


def point_estimate(x: np.ndarray, statistic: str = DEFAULT_STATISTIC, axis: int = 0):
    check_statistic(statistic)
    x = np.asarray(x, np.float64)
    if statistic == "iqm":
        return iqm(x, axis)
    if statistic == "median":
        return np.median(x, axis)
    return x.mean(axis)  # mean, minmax


def bootstrap_indices(strata: np.ndarray, reps: int, seed: int) -> np.ndarray:
    """[reps, R] resampled row indices: within each stratum (rows with the same label),
    rows drawn with replacement, as many as the stratum has (a stratified bootstrap)."""
    strata = np.asarray(strata)
    rng = np.random.default_rng(seed)
    out = np.empty((reps, strata.shape[0]), np.int64)
    for label in np.unique(strata):
        rows = np.flatnonzero(strata == label)
        out[:, rows] = rows[rng.integers(0, rows.size, (reps, rows.size))]
    return out


def aggregate(per_seed: np.ndarray, statistic: str = DEFAULT_STATISTIC,
              strata: Sequence | None = None, reps: int = BOOTSTRAP_REPS,
              seed: int = BOOTSTRAP_SEED, confidence: float = CONFIDENCE):
    """(estimate, low, high) over axis 0 of ``per_seed`` ([R, ...], one row per run).

    'iqm', 'mean', 'median': the statistic and its percentile bootstrap interval, runs
    resampled within each of ``strata`` (a label per row; default: one stratum), ``reps``
    resamples drawn from ``seed``, so the interval is reproducible. 'minmax': the mean and
    the range. With one run the interval is that run."""
    check_statistic(statistic)
    x = np.asarray(per_seed, np.float64)
    estimate = point_estimate(x, statistic)
    if statistic == "minmax":
        return estimate, x.min(0), x.max(0)
    if x.shape[0] < 2:
        return estimate, estimate.copy(), estimate.copy()
    index = bootstrap_indices(np.zeros(x.shape[0]) if strata is None else strata, reps, seed)
    flat = x.reshape(x.shape[0], -1)
    samples = np.empty((reps, flat.shape[1]))
    chunk = max(1, 2**24 // (reps * x.shape[0]))  # bounds the [reps, R, chunk] resample
    for start in range(0, flat.shape[1], chunk):
        part = flat[:, start:start + chunk][index]  # [reps, R, chunk]
        samples[:, start:start + chunk] = point_estimate(part, statistic, axis=1)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(samples, [tail, 100 - tail], axis=0)
    shape = x.shape[1:]
    return estimate, low.reshape(shape), high.reshape(shape)


# Bootstrapping a curve at every episode of a 10,000-episode run costs more than a figure can
# show: the interval is computed at this many episodes at most (denser early, where curves
# move) and interpolated between them; the estimate itself is exact at every episode.
CURVE_POINTS = 400


def curve_aggregate(curves: np.ndarray, statistic: str = DEFAULT_STATISTIC, strata=None,
                    points: int = CURVE_POINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(estimate, low, high) [E] of per-run curves [R, E] (``aggregate`` along the runs)."""
    episodes = curves.shape[-1]
    at = np.unique(np.geomspace(1, episodes, points).astype(int) - 1)
    at = np.union1d(at, np.linspace(0, episodes - 1, points // 2).astype(int))
    estimate = point_estimate(curves, statistic)
    _, low, high = aggregate(curves[:, at], statistic, strata=strata)
    everywhere = np.arange(episodes)
    return estimate, np.interp(everywhere, at, low), np.interp(everywhere, at, high)

