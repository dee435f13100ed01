"""What a user's code of the flat tree meets: each moved module and the renamed result field
is refused with its new name; partial results whose lanes do not cover the grid once each
are refused by merge."""

import numpy as np
import pytest

from twoobserve_jax import MOVED, MOVED_UNTIL, __version__


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in text.split("."))


@pytest.mark.parametrize("old", sorted(MOVED))
def test_a_moved_module_names_its_new_place(old):
    with pytest.raises(ImportError, match=rf"twoobserve_jax\.{old} moved to twoobserve_jax\..*"
                                          rf"goes in {MOVED_UNTIL}"):
        __import__(f"twoobserve_jax.{old}")
    with pytest.raises(ImportError, match="moved to"):
        exec(f"from twoobserve_jax import {old}")


def test_the_notices_go_at_their_removal_version():
    # Release MOVED_UNTIL deletes MOVED and its finder; until then they name the new places.
    assert _version(__version__) < _version(MOVED_UNTIL)


def test_the_old_statistics_module_names_its_new_place():
    with pytest.raises(ImportError, match=r"analysis\.statistics\.aggregate"):
        from twoobserve_jax.analysis import aggregate  # noqa: F401
    from twoobserve_jax.analysis import report, statistics  # noqa: F401  (still found)


def test_final_state_names_its_new_name():
    from twoobserve_jax.api import run_experiment

    result = run_experiment("isr", "il", seeds=1, episodes=2, max_steps=100, save_tables=True,
                            evaluation_episodes=0)
    assert set(result.learned) == {"q"}
    with pytest.raises(AttributeError, match="learned"):
        result.final_state


def test_merge_refuses_parts_whose_lanes_overlap(tmp_path, capsys):
    from twoobserve_jax.cli import main

    run = ["run", "--map", "isr", "--learner", "il", "--seeds", "2", "--episodes", "3",
           "--max-steps", "100", "--quiet", "--no-cache"]
    for i in range(2):
        assert main([*run, "--shard", f"{i}/2", "--out", str(tmp_path / f"p{i}")]) == 0
    metrics = dict(np.load(tmp_path / "p1" / "metrics.npz"))
    metrics["lane_index"] = np.array([0])  # as a shard of another deal would have it
    np.savez_compressed(tmp_path / "p1" / "metrics.npz", **metrics)
    assert main(["merge", str(tmp_path / "p0"), str(tmp_path / "p1"),
                 "--out", str(tmp_path / "m")]) == 2
    assert "do not cover the grid once each" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
