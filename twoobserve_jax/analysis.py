"""Seed statistics of per-episode metrics: moving averages, 95% bands, settling, summaries.

Everything takes arrays [S, E] (seeds x episodes) as the runner returns them per grid point.
"""

from __future__ import annotations

import math

import numpy as np

# Two-sided 97.5% Student-t quantiles for 1..30 degrees of freedom (beyond: normal).
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def t975(dof: int) -> float:
    return _T975[dof - 1] if 1 <= dof <= len(_T975) else 1.960


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over the last axis; the first window-1 points average what
    there is so far."""
    x = np.asarray(x, np.float64)
    csum = np.cumsum(x, axis=-1)
    out = np.empty_like(csum)
    out[..., :window] = csum[..., :window] / np.arange(1, min(window, x.shape[-1]) + 1)
    out[..., window:] = (csum[..., window:] - csum[..., :-window]) / window
    return out


def mean_and_band(per_seed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its 95% t-interval (lower, upper)."""
    mean = per_seed.mean(0)
    seeds = per_seed.shape[0]
    if seeds < 2:
        return mean, mean, mean
    half = t975(seeds - 1) * per_seed.std(0, ddof=1) / math.sqrt(seeds)
    return mean, mean - half, mean + half


def settle_episode(steps: np.ndarray, window: int, tail: int, tolerance: float = 0.1) -> int:
    """The first episode from which the seed-mean moving average of steps stays within
    ``tolerance`` of its final value (the mean of the last ``tail`` episodes)."""
    curve = moving_average(np.asarray(steps, np.float64).mean(0), window)
    final = curve[-tail:].mean()
    outside = np.abs(curve - final) > tolerance * max(final, 1e-9)
    if not outside.any():
        return 0
    last_outside = int(np.nonzero(outside)[0][-1])
    return last_outside + 1 if last_outside + 1 < len(curve) else len(curve)


def summarise(metrics: dict[str, np.ndarray], tail: int, window: int) -> dict:
    """Summary of one configuration's metrics ([S, E] arrays): over the last ``tail`` episodes
    the mean and min-max over seeds of steps, collisions, coordinations; the settle episode;
    the fraction of truncated episodes; useful steps."""
    row = {}
    for name in ("steps", "collisions", "coordinations"):
        per_seed = metrics[name][:, -tail:].astype(np.float64).mean(1)
        row[name] = float(per_seed.mean())
        row[f"{name}_min"] = float(per_seed.min())
        row[f"{name}_max"] = float(per_seed.max())
    row["settle_episode"] = settle_episode(metrics["steps"], window, tail)
    row["truncated_fraction"] = float(metrics["truncated"].mean())
    row["useful_steps"] = int(metrics["steps"].astype(np.int64).sum())
    return row
