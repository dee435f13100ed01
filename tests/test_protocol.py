"""The paper's protocol: unbounded episodes by default, 64-bit counters, float64 arithmetic,
and what the user sees of a long run."""

import json

import jax
import numpy as np
import pytest

from twoobserve_jax import load_map
from twoobserve_jax.api import run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.files.results import load_result
from twoobserve_jax.learners import make_learner
from twoobserve_jax.run.host import Progress
from twoobserve_jax.run.progress import ETA_TRUSTED_EPISODE, eta_text
from twoobserve_jax.world.dynamics import motion
from twoobserve_jax.world.gridmap import ACTION_OFFSETS
from twoobserve_jax.world.search import shortest_paths
from twoobserve_jax.world.tables import build_tables

S = 2  # action South
TRAP = -1e-30  # a doorway value that float arithmetic never brings back to an exact tie with 0


def trap_tables():
    """Q tables on TunnelToGoal that trap agent 1 in its start room (rows 0-1): the room's one
    exit, South from cell 9, holds a tiny negative value and every other action exactly 0, so
    the greedy policy cycles inside; only exploration leaves. Agent 2 walks straight to its goal
    (its progress actions hold 1) and is soon out of the way."""
    grid = load_map("tunnel_to_goal")
    tables = build_tables(grid)
    q = np.zeros((2, grid.n_free, 4))
    q[0, grid.cell_number((1, 4)), S] = TRAP
    path = [(4, 0), (4, 1), (4, 2), (4, 3), (4, 4), (3, 4), (2, 4), (2, 3), (2, 2), (2, 1),
            (2, 0)]
    for here, there in zip(path, path[1:]):
        action = ACTION_OFFSETS.index((there[0] - here[0], there[1] - here[1]))
        q[1, grid.cell_number(here), action] = 1.0
    assert int(np.asarray(tables.goal)[1]) == grid.cell_number(path[-1])
    return grid, q


def test_trapped_agent_escapes_in_one_unbounded_episode():
    grid, q = trap_tables()
    unbounded = run_experiment(grid, "il", seeds=1, episodes=1, init_state={"q": q})
    steps = int(unbounded.metrics["steps"][0, 0, 0])
    assert unbounded.max_steps is None
    assert unbounded.metrics["truncated"][0, 0, 0] == 0
    # Agent 1 reached its goal (the +20) in this one episode, after a long trap.
    assert unbounded.metrics["returns"][0, 0, 0, 0] >= 20 - steps
    assert steps > 5 * shortest_paths(motion(grid))[0]
    # A cap below that length sends it back to its start instead: truncated, no goal.
    capped = run_experiment(grid, "il", seeds=1, episodes=1, init_state={"q": q},
                            max_steps=steps // 2)
    assert capped.metrics["truncated"][0, 0, 0] == 1
    assert capped.metrics["steps"][0, 0, 0] == steps // 2


def test_epsilon_zero_needs_a_cap(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "1", "--episodes",
            "3", "--set", "epsilon=0", "--quiet", "--no-cache", "--out", str(out)]
    assert main(argv) == 2
    assert "epsilon=0 with unbounded episodes" in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []
    assert main([*argv, "--max-steps", "200"]) == 0
    metrics, config = load_result(out)
    assert config["max_steps"] == 200 and metrics["truncated"].any()
    # A grid with one greedy point is refused as a whole, before anything runs.
    assert main(["run", "--map", "isr", "--learner", "2observe", "--grid", "epsilon=0.1,0",
                 "--quiet", "--no-cache", "--out", str(tmp_path / "grid")]) == 2


def test_config_says_episodes_are_unbounded(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--map", "isr", "--learner", "js", "--seeds", "2", "--episodes", "5",
                 "--quiet", "--no-cache", "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["max_steps"] is None
    assert config["step_cap"] == "none: episodes are unbounded"
    assert config["dtype"] == "float64"


def test_counters_are_64_bit_and_float64_is_the_default():
    result = run_experiment("isr", "2observe", seeds=2, episodes=5, save_tables=True)
    assert all(v.dtype == np.int64 for v in result.metrics.values())
    assert result.learned["q"].dtype == np.float64
    assert result.learned["u"].dtype == np.float64
    single = run_experiment("isr", "2observe", seeds=2, episodes=5, save_tables=True,
                            dtype="float32")
    assert single.learned["q"].dtype == np.float32
    # Both arithmetics start from the same GLA parameters.
    first = run_experiment("isr", "2observe", seeds=2, episodes=1, save_tables=True,
                           max_steps=1)
    first32 = run_experiment("isr", "2observe", seeds=2, episodes=1, save_tables=True,
                             max_steps=1, dtype="float32")
    np.testing.assert_allclose(first.learned["u"], first32.learned["u"], atol=1e-6)


def test_64_bit_mode_is_not_left_switched_on():
    before = jax.config.jax_enable_x64
    run_experiment("isr", "il", seeds=1, episodes=2)
    assert jax.config.jax_enable_x64 == before
    if not before:
        with pytest.raises(ValueError, match="enable_x64"):
            make_learner("il", build_tables(load_map("isr")), dtype="float64")


def test_bad_dtype_is_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match="dtype"):
        run_experiment("isr", "il", seeds=1, episodes=2, dtype="float16")
    with pytest.raises(SystemExit):
        main(["run", "--map", "isr", "--learner", "il", "--dtype", "half",
              "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()


def test_eta_does_not_pretend_to_know_a_tail():
    common = dict(episodes_done=500, episodes_total=1000, executed_lane_steps=10**6,
                  live_lanes=3, elapsed=10.0)
    assert eta_text(Progress(**common, longest_episode=50)) == "ETA ~10s"
    long = eta_text(Progress(**common, longest_episode=ETA_TRUSTED_EPISODE))
    assert "unknown" in long and "long episode" in long
    assert eta_text(Progress(**{**common, "live_lanes": 0})).startswith("done")
