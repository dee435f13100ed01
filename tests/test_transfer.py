"""Saving and loading GLA parameters, and runs started from them (--init-gla)."""

import numpy as np
import pytest

from twoobserve_jax.api import load_gla, run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.options import ConfigError


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "run"
    assert main(["run", "--map", "isr", "--learner", "2observe", "--seeds", "3", "--episodes",
                 "50", "--save-tables", "--quiet", "--no-cache", "--out", str(out)]) == 0
    return out


def test_saved_parameters_round_trip(trained):
    u = load_gla(trained)
    assert u.shape == (3, 2, 2, 2)
    again = load_gla(trained / "tables.npz")
    assert np.array_equal(u, again)
    direct = run_experiment("isr", "2observe", seeds=3, episodes=50, save_tables=True)
    assert np.array_equal(direct.learned["u"][0], u)


def test_a_run_starts_from_the_saved_parameters(trained):
    u = load_gla(trained)
    # TunnelToGoal's agents start out of each other's sight, so one capped step leaves the
    # GLAs untouched: the final parameters are the initial ones.
    start = run_experiment("tunnel_to_goal", "2observe", seeds=3, episodes=1, max_steps=1,
                           save_tables=True, init_state={"u": u})
    assert np.array_equal(start.learned["u"][0], u)
    fresh = run_experiment("tunnel_to_goal", "2observe", seeds=3, episodes=1, max_steps=1,
                           save_tables=True)
    assert not np.array_equal(fresh.learned["u"][0], u)
    one = run_experiment("tunnel_to_goal", "2observe", seeds=3, episodes=1, max_steps=1,
                         save_tables=True, init_state={"u": u[1]})  # one lane's: broadcast
    assert all(np.array_equal(one.learned["u"][0, k], u[1]) for k in range(3))


def test_init_gla_from_the_cli(trained, tmp_path):
    out = tmp_path / "t"
    assert main(["run", "--map", "two_robot", "--learner", "2observe", "--seeds", "3",
                 "--episodes", "20", "--init-gla", str(trained), "--quiet", "--no-cache",
                 "--out", str(out)]) == 0
    assert (out / "metrics.npz").exists()


def test_mismatched_parameters_are_refused(trained, tmp_path, capsys):
    with pytest.raises(ConfigError, match="shape"):
        run_experiment("isr", "2observe", seeds=2, episodes=2,
                       init_state={"u": load_gla(trained)})
    assert main(["run", "--map", "isr", "--learner", "2observe", "--set", "features=onehot",
                 "--seeds", "3", "--episodes", "2", "--init-gla", str(trained), "--quiet",
                 "--no-cache", "--out", str(tmp_path / "x")]) == 2
    assert "shape" in capsys.readouterr().err
    assert main(["run", "--map", "isr", "--learner", "il", "--init-gla", str(trained),
                 "--out", str(tmp_path / "y")]) == 2
