"""Sweep shards: --shard I/N parts merged equal the unsharded run; bad merges are refused."""

import numpy as np
import pytest

from twoobserve_jax.cli.parser import main
from twoobserve_jax.files.results import load_result

RUN = ["run", "--map", "tunnel_to_goal", "--learner", "2observe", "--seeds", "3", "--episodes",
       "30", "--grid", "alpha=0.05,0.2", "--quiet", "--no-cache"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("shards")
    assert main([*RUN, "--out", str(root / "whole")]) == 0
    for i in range(3):
        assert main([*RUN, "--shard", f"{i}/3", "--out", str(root / f"part{i}")]) == 0
    return root


def test_merged_shards_equal_the_unsharded_run(runs):
    parts = [str(runs / f"part{i}") for i in (2, 0, 1)]
    assert main(["merge", *parts, "--out", str(runs / "merged")]) == 0
    whole, whole_config = load_result(runs / "whole")
    merged, merged_config = load_result(runs / "merged")
    assert set(whole) == set(merged)
    for name in whole:
        assert np.array_equal(whole[name], merged[name]), name
    assert merged_config["useful_steps"] == whole_config["useful_steps"]
    assert merged_config["points"] == whole_config["points"]
    part, config = load_result(runs / "part1")
    assert list(part["lane_index"]) == [1, 4] and part["steps"].shape == (2, 30)


def test_missing_duplicate_and_mismatched_parts_are_refused(runs, capsys, tmp_path):
    assert main(["merge", str(runs / "part0"), str(runs / "part1"), "--out",
                 str(tmp_path / "a")]) == 2
    assert "missing shard(s) 2/3" in capsys.readouterr().err
    assert main(["merge", str(runs / "part0"), str(runs / "part0"), str(runs / "part1"),
                 str(runs / "part2"), "--out", str(tmp_path / "b")]) == 2
    assert "given twice" in capsys.readouterr().err
    assert main(["merge", str(runs / "whole"), "--out", str(tmp_path / "c")]) == 2
    assert "not a partial result" in capsys.readouterr().err
    other = tmp_path / "other"
    assert main([*RUN[:-2], "--episodes", "31", "--quiet", "--no-cache", "--shard", "2/3",
                 "--out", str(other)]) == 0
    assert main(["merge", str(runs / "part0"), str(runs / "part1"), str(other), "--out",
                 str(tmp_path / "d")]) == 2
    assert "episodes differs" in capsys.readouterr().err
    assert not any((tmp_path / x).exists() for x in "abcd")


@pytest.mark.parametrize("shard", ["3/3", "-1/2", "x/2", "2"])
def test_bad_shard_is_refused(tmp_path, capsys, shard):
    assert main([*RUN, f"--shard={shard}", "--out", str(tmp_path / "o")]) == 2
    assert "shard" in capsys.readouterr().err
