"""`twoobserve paper --quick` end to end: every file is there and its numbers are sane."""

import csv
import json

import numpy as np
import pytest

from twoobserve_jax.analysis.statistics import aggregate, moving_average, settle_episode
from twoobserve_jax.cli.parser import main
from twoobserve_jax.protocols.common import RUN_KEYS
from twoobserve_jax.protocols.paper import OUTPUT_FILES


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--quick", "--quiet", "--no-cache", "--out", str(out)]) == 0
    return out


def test_every_file_is_written(quick):
    for name in OUTPUT_FILES:
        assert (quick / name).stat().st_size > 0, name
    assert not [p for p in quick.iterdir() if p.name.startswith(".")]  # no temporaries
    assert (quick / "figure3.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (quick / "gla_distance.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (quick / "figure3.svg").read_bytes()[:1000]


def test_summary_numbers_are_sane(quick):
    summary = json.loads((quick / "paper.json").read_text())
    proto = summary["protocol"]
    assert (proto["seeds"], proto["episodes"]) == (3, 1000)
    rows = summary["rows"]
    labels = {(r["map"], r["learner"]) for r in rows}
    for m in ("tunnel_to_goal", "two_robot", "isr"):
        for learner in ("il", "js", "mmdp", "2observe", "2observe (features=onehot)",
                        "2observe (danger=imminent)"):
            assert (m, learner) in labels
    optima = summary["joint_optima"]
    for r in rows:
        for name in ("steps", "collisions", "coordinations"):
            assert np.isfinite(r[name]) and r[f"{name}_min"] <= r[name] <= r[f"{name}_max"]
        assert r["steps"] >= optima[r["map"]]  # no learner beats the optimum
        assert r["steps"] <= proto["max_steps"] and r["collisions"] >= 0
        assert 0 <= r["truncated_fraction"] <= 1 and (r["settle_episode"] is None or 0 <= r["settle_episode"] <= proto["episodes"])
        assert r["useful_steps"] > 0 and not set(RUN_KEYS) & set(r)
        if not r["learner"].startswith("2observe"):
            assert r["coordinations"] == 0
    with open(quick / "summary.csv") as handle:
        assert len(list(csv.DictReader(handle))) == len(rows)
    text = (quick / "summary.md").read_text()
    assert text.count("\n| ") >= len(rows)
    record = json.loads((quick / "paper_run.json").read_text())
    assert len(record["jobs"]) == len(rows) and record["wall_seconds"] > 0
    assert all(0 < j["utilisation"] <= 1 for j in record["jobs"])
    space = (quick / "state_space.md").read_text()
    assert "2500 (25^2 x 4)" in space and "7396 (43^2 x 4)" in space and "5184" in space


def test_refuses_existing_files_without_force(quick, capsys):
    assert main(["paper", "--quick", "--quiet", "--out", str(quick)]) == 2
    assert "--force" in capsys.readouterr().err


def test_band_and_settle_helpers():
    x = np.array([[1.0, 2.0, 3.0, 4.0]])
    assert np.allclose(moving_average(x, 2), [[1.0, 2.0, 2.5, 3.5]])
    # One very long first episode leaves the average at once, not in a cliff at the window.
    long_first = np.array([1e6] + [10.0] * 999)
    curve = moving_average(long_first, 100)
    assert curve[0] == 1e6 and np.allclose(curve[1:], 10.0)
    per_seed = np.array([[1.0, 2.0], [3.0, 4.0]])
    mean, low, high = aggregate(per_seed, "mean")
    assert np.allclose(mean, [2.0, 3.0]) and (low <= mean).all() and (high >= mean).all()
    assert np.allclose(low, [1.0, 2.0]) and np.allclose(high, [3.0, 4.0])
    steps = np.concatenate([np.full(50, 100.0), np.full(50, 10.0)])[None]
    assert settle_episode(steps, window=1, tail=10) == 50
    never = np.concatenate([np.full(99, 10.0), [100.0]])[None]
    assert settle_episode(never, window=1, tail=1) == 99 and \
        settle_episode(never, window=1, tail=50) is None
