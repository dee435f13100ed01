"""The API refuses arguments of the wrong type or value in its own names (``seeds=``), the
command line in its flags; a damaged file a command reads gets exit 2 naming it."""

import json
import shutil

import pytest

from twoobserve_jax.api import run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.options import ConfigError


@pytest.mark.parametrize("arguments, message", [
    ({"seeds": "10"}, "seeds='10': give a count"),
    ({"seeds": "3"}, "seeds='3': give a count"),
    ({"seeds": 2.5}, "seeds=2.5: give a count"),
    ({"seeds": True}, "seeds=True: give a count"),
    ({"seeds": [0, "1"]}, "seeds=[0, '1']"),
    ({"seeds": 0}, "seeds=0: the number of seeds"),
    ({"episodes": 2.5}, "episodes=2.5:"),
    ({"episodes": 0}, "episodes=0:"),
    ({"max_steps": 1.5}, "max_steps=1.5:"),
    ({"grid": {"alpha": 0.1}}, "grid={'alpha': 0.1}: an axis is a list of values"),
    ({"grid": [("alpha", [0.1])]}, "grid=[('alpha', [0.1])]: a dict"),
    ({"params": "alpha=0.1"}, "params='alpha=0.1': a dict"),
    ({"dtype": "float16"}, "dtype='float16'"),
    ({"workers": "many"}, "workers='many'"),
    ({"evaluation_episodes": -1}, "evaluation_episodes=-1"),
    ({"shard": (4, 4)}, "shard=(4, 4)"),
])
def test_the_api_refuses_bad_arguments_in_its_own_names(arguments, message):
    with pytest.raises(ConfigError) as info:
        run_experiment("isr", "il", **{"seeds": 1, "episodes": 1, **arguments})
    assert message in str(info.value)
    assert "--" not in str(info.value).split(":")[0]


def test_the_command_line_names_its_flags(tmp_path, capsys):
    for flags, message in [(["--episodes", "0"], "--episodes 0:"), (["--eval", "-1"], "--eval -1:"),
                           (["--dtype", "float32", "--seeds", "0"], "--seeds 0:"),
                           (["--shard", "4/4"], "--shard 4/4:")]:
        assert main(["run", "--map", "isr", "--learner", "il", *flags, "--out",
                     str(tmp_path / "o")]) == 2
        assert message in capsys.readouterr().err


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("result") / "run"
    assert main(["run", "--map", "isr", "--learner", "il", "--seeds", "2", "--episodes", "4",
                 "--shard", "0/1", "--eval", "2", "--save-tables", "--quiet", "--out",
                 str(out)]) == 0
    return out


def _damage(result, tmp_path, name, how):
    copy = tmp_path / "damaged"
    shutil.copytree(result, copy)
    path = copy / name
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    elif how == "garbage":
        path.write_text("{not json")
    else:  # a config.json without its keys
        config = json.loads(path.read_text())
        del config["points"]
        path.write_text(json.dumps(config))
    return copy


@pytest.mark.parametrize("name, how", [("metrics.npz", "truncated"),
                                       ("evaluation.npz", "truncated"),
                                       ("tables.npz", "truncated"),
                                       ("config.json", "garbage"), ("config.json", "keys")])
def test_a_damaged_file_gets_exit_2_and_its_name(result, tmp_path, capsys, name, how):
    damaged = _damage(result, tmp_path, name, how)
    commands = [["merge", str(damaged), "--out", str(tmp_path / "merged")]]
    if name != "tables.npz":  # report and plot read a whole result, not shards' tables
        merged = tmp_path / "whole"
        shutil.copytree(damaged, merged)
        config = json.loads((merged / "config.json").read_text()) if how != "garbage" else None
        if config is not None:
            config["shard"] = None
            (merged / "config.json").write_text(json.dumps(config))
        commands += [["report", str(merged)], ["plot", str(merged), "--out",
                                                str(tmp_path / "c.png")]]
    for command in commands:
        assert main(command) == 2, command
        err = capsys.readouterr().err
        assert f"{name} is damaged or incomplete" in err, (command, err)
        assert "Traceback" not in err
    assert not (tmp_path / "merged").exists() and not (tmp_path / "c.png").exists()
