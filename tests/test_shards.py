"""Sweep shards: --shard I/N parts merged equal the unsharded run; bad merges are refused;
a split run and ``twoobserve merge`` join lanes by the one merge."""

import inspect

import numpy as np
import pytest

from twoobserve_jax.cli.parser import main
from twoobserve_jax import shards
from twoobserve_jax.files.reading import read_arrays
from twoobserve_jax.files.results import load_result

RUN = ["run", "--map", "tunnel_to_goal", "--learner", "2observe", "--seeds", "3", "--episodes",
       "30", "--grid", "alpha=0.05,0.2", "--quiet", "--no-cache", "--save-tables"]


@pytest.fixture(scope="module")
def merges():
    """The callers of ``shards.merge_lanes`` while the fixture ``runs`` runs, by module."""
    return []


@pytest.fixture(scope="module")
def runs(tmp_path_factory, merges):
    original = shards.merge_lanes

    def recorded(*args, **kwargs):
        merges.append(inspect.stack()[1].frame.f_globals["__name__"])
        return original(*args, **kwargs)

    shards.merge_lanes = recorded
    try:
        root = tmp_path_factory.mktemp("shards")
        assert main([*RUN, "--workers", "2", "--out", str(root / "whole")]) == 0
        for i in range(3):
            assert main([*RUN, "--shard", f"{i}/3", "--out", str(root / f"part{i}")]) == 0
        assert main(["merge", *(str(root / f"part{i}") for i in (2, 0, 1)),
                     "--out", str(root / "merged")]) == 0
    finally:
        shards.merge_lanes = original
    return root


def test_a_split_run_and_merge_are_one_merge_with_one_result(runs, merges):
    assert {"twoobserve_jax.processes.split", "twoobserve_jax.files.results",
            "twoobserve_jax.run.execution"} <= set(merges)
    for name in ("metrics.npz", "evaluation.npz", "tables.npz"):
        whole, merged = read_arrays(runs / "whole" / name), read_arrays(runs / "merged" / name)
        assert set(whole) == set(merged), name
        for array in whole:
            assert whole[array].tobytes() == merged[array].tobytes(), (name, array)


def test_merge_lanes_keeps_points_of_other_shapes_apart():
    pieces = [([0, 1], {"q": np.ones((2, 3))}), ([3], {"q": np.full((1, 5), 2.0)})]
    merged = shards.merge_lanes(pieces, n_points=2, n_seeds=2)["q"]
    assert [p.shape for p in merged] == [(2, 3), (2, 5)]
    assert merged[1][0].sum() == 0 and merged[1][1].sum() == 10
    whole = shards.merge_lanes([([1], {"steps": np.array([[7]])})], 2, 2, whole=True)["steps"]
    assert whole.shape == (2, 2, 1) and whole.sum() == 7 and whole[0, 1, 0] == 7


def test_merged_shards_equal_the_unsharded_run(runs):
    whole, whole_config = load_result(runs / "whole")
    merged, merged_config = load_result(runs / "merged")
    assert set(whole) == set(merged)
    for name in whole:
        assert np.array_equal(whole[name], merged[name]), name
    assert merged_config["useful_steps"] == whole_config["useful_steps"]
    assert merged_config["points"] == whole_config["points"]
    part, config = load_result(runs / "part1")
    assert list(part["lane_index"]) == [1, 3] and part["steps"].shape == (2, 30)  # (g + s) % 3 == 1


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
