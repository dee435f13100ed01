"""The `run` command and run_experiment: determinism, seed independence, grid order, result
files, bad input, learning, lane independence."""

import json
import subprocess
import sys

import numpy as np
import pytest

from helpers import td
from twoobserve_jax import load_map
from twoobserve_jax.api import run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.engine import METRIC_NAMES
from twoobserve_jax.files.results import load_result

E = 1  # action East


def metrics_equal(a, b):
    return all(np.array_equal(a[k], b[k]) for k in a)


def test_same_command_gives_identical_metrics_and_seeds_are_independent():
    kwargs = dict(episodes=60, max_steps=5_000)
    ten = run_experiment("tunnel_to_goal", "2observe", seeds=10, **kwargs)
    again = run_experiment("tunnel_to_goal", "2observe", seeds=10, **kwargs)
    assert metrics_equal(ten.metrics, again.metrics)
    alone = run_experiment("tunnel_to_goal", "2observe", seeds=[3], **kwargs)
    grid = run_experiment("tunnel_to_goal", "2observe", seeds=[1, 3], grid={"alpha": [0.05, 0.2]},
                          **kwargs)
    for name in ten.metrics:
        assert np.array_equal(alone.metrics[name][0, 0], ten.metrics[name][0, 3]), name
        assert np.array_equal(grid.metrics[name][0, 1], ten.metrics[name][0, 3]), name
    # The other grid point really is different.
    assert not np.array_equal(grid.metrics["steps"][1, 1], ten.metrics["steps"][0, 3])


def test_grid_order_and_config(tmp_path):
    out = tmp_path / "run"
    code = main(["run", "--map", "isr", "--learner", "2observe", "--seeds", "2", "--episodes", "20",
                 "--grid", "epsilon=0.05,0.2", "--grid", "danger=possible,imminent",
                 "--set", "lam=0.02", "--quiet", "--no-cache", "--out", str(out)])
    assert code == 0
    metrics, config = load_result(out)
    for name in METRIC_NAMES:
        assert metrics[name].shape == (4, 2, 20), name
    assert metrics["returns"].shape == (4, 2, 20, 2)
    points = [(p["epsilon"], p["danger"]) for p in config["points"]]
    assert points == [(0.05, "possible"), (0.05, "imminent"), (0.2, "possible"), (0.2, "imminent")]
    assert all(p["lam"] == 0.02 and p["alpha"] == 0.05 for p in config["points"])
    for key in ["seeds", "episodes", "wall_seconds", "compile_seconds", "useful_steps",
                "executed_lane_steps", "utilisation", "versions", "max_steps", "grid"]:
        assert key in config, key
    assert config["map"]["name"] == "isr" and config["map"]["text"] == load_map("isr").text
    assert {"twoobserve_jax", "jax", "python"} <= set(config["versions"])
    assert config["useful_steps"] == int(metrics["steps"].sum())
    assert 0 < config["utilisation"] <= 1
    assert config["seeds"] == [0, 1] and config["episodes"] == 20
    # Each grid point equals the same point run on its own.
    single = run_experiment("isr", "2observe", seeds=2, episodes=20,
                            params={"epsilon": 0.2, "danger": "imminent", "lam": 0.02})
    assert np.array_equal(single.metrics["steps"][0], metrics["steps"][3])


@pytest.mark.parametrize("args, message", [
    (["--learner", "nope"], "invalid choice"),
    (["--set", "epsilon=1.5"], "epsilon"),
    (["--set", "epsilon=-0.1"], "epsilon"),
    (["--set", "alpha=0"], "alpha"),
    (["--set", "lam=-1"], "lam"),
    (["--set", "gamma=2"], "gamma"),
    (["--set", "bogus=1"], "learner il has no parameter 'bogus'"),
    (["--set", "lam=0.5"], "learner il has no parameter 'lam' (a parameter of 2observe)"),
    (["--set", "K=3"], "its parameters are alpha, epsilon, gamma"),
    (["--grid", "alpha=0.1,0.1"], "--grid alpha: the value 0.1 is given twice"),
    (["--first-seed", "-1"], "--first-seed -1 --seeds 10"),
    (["--set", "alpha=2"], "alpha=2 is out of range: Q learning rate must be in (0, 1]"),
    (["--set", "danger=sometimes"], "danger"),
    (["--grid", "alpha="], "empty"),
    (["--grid", "alpha=0.1,x"], "alpha"),
    (["--seeds", "0"], "--seeds 0"),
    (["--episodes", "0"], "--episodes 0"),
    (["--max-steps", "0"], "--max-steps 0"),
    (["--map", "missing_map"], "no map"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    # A later --map or --learner overrides the default ones (argparse keeps the last).
    argv = ["run", "--map", "tunnel_to_goal", "--learner", "il", *args, "--quiet", "--no-cache",
            "--out", str(out)]
    if args[0] == "--learner":  # argparse's own choice check
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
    else:
        assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_malformed_map_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("+---+---+\n| 1   a |\n+---+\n")
    assert main(["show", str(bad)]) == 2
    assert "bad.txt:3:" in capsys.readouterr().err
    assert main(["run", "--map", str(bad), "--learner", "il", "--out", str(tmp_path / "o")]) == 2


def test_existing_output_is_refused_unless_forced(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    argv = ["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "1", "--episodes", "2",
            "--quiet", "--no-cache", "--out", str(out)]
    for force in ([], ["--force"]):  # a user's file is never replaced
        assert main(argv + force) == 2 and "keep.txt" in capsys.readouterr().err
        assert (out / "keep.txt").exists()
    (out / "keep.txt").unlink()
    assert main(argv) == 0  # an empty directory takes the result
    assert main(argv) == 2 and "an earlier result" in capsys.readouterr().err
    assert main(argv + ["--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "evaluation.npz",
                                                     "metrics.npz"]
    assert main(argv + ["--force", "--eval", "0"]) == 0  # nothing stale is left
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metrics.npz"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary left behind


def test_cli_entry_point_runs_as_module(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "twoobserve_jax", "run", "--map", "isr",
                           "--learner", "il", "--set", "epsilon=7", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "epsilon" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "twoobserve_jax", "maps", "--format", "json"],
                          capture_output=True, text=True)
    rows = json.loads(proc.stdout)
    # The paper's maps first (every map's figures: tests/test_maps.py)
    assert [(r["name"], r["free_cells"], r["joint_optimum"], r["shortest_paths"])
            for r in rows][:3] == [("tunnel_to_goal", 25, 11, [10, 10]),
                                   ("two_robot", 36, 10, [10, 10]), ("isr", 43, 6, [4, 4])]
    assert [r["agents"] for r in rows] == [2] * 8 + [3, 4, 4]  # the n-agent maps last


def test_short_training_run_learns():
    # A cap keeps a rare trapped seed from making this test slow; it does not change learning.
    il = run_experiment("tunnel_to_goal", "il", seeds=4, episodes=1000, max_steps=20_000)
    two = run_experiment("tunnel_to_goal", "2observe", seeds=4, episodes=1000, max_steps=20_000)
    for result in (il, two):
        steps = result.metrics["steps"][0]
        assert steps[:, -200:].mean() < 0.25 * steps[:, :200].mean()
    assert two.metrics["collisions"][0][:, -200:].mean() < il.metrics["collisions"][0][:, -200:].mean()
    assert two.metrics["coordinations"][0][:, -200:].mean() > 0
    assert il.metrics["coordinations"].sum() == 0


def test_capped_lanes_do_not_change_other_lanes():
    kwargs = dict(seeds=2, episodes=40, max_steps=150)
    both = run_experiment("tunnel_to_goal", "il", grid={"epsilon": [0.1, 1.0]}, **kwargs)
    assert both.metrics["truncated"][1].mean() > 0.5  # the random walkers hit the cap
    alone = run_experiment("tunnel_to_goal", "il", params={"epsilon": 0.1}, **kwargs)
    assert metrics_equal({k: v[0] for k, v in both.metrics.items()},
                         {k: v[0] for k, v in alone.metrics.items()})
    assert (both.metrics["steps"] <= 150).all()


def test_truncated_step_bootstraps():
    grid = load_map("tunnel_to_goal")
    s, nxt = grid.cell_number((0, 0)), grid.cell_number((0, 1))
    q = np.zeros((2, 25, 4), np.float32)
    q[0, s] = [0.0, 5.0, 0.0, 0.0]       # agent 1 greedily moves E
    q[0, nxt] = [1.0, 2.0, 3.0, 4.0]
    result = run_experiment(grid, "il", seeds=1, episodes=1, max_steps=1, save_tables=True,
                            params={"epsilon": 0.0}, init_state={"q": q}, dtype="float32")
    assert result.metrics["truncated"][0, 0, 0] == 1 and result.metrics["steps"][0, 0, 0] == 1
    final = result.learned["q"][0, 0]
    assert final[0, s, E] == td(5.0, 0, 4.0, terminal=False)
