"""The suite's pilots decide its caps: a program without a cap runs unbounded within its
pilot's seconds; one that finishes keeps that result, one that does not runs again capped
and keeps its pilot's checkpoint, which a longer pilot resumes to the same bits."""

import json

import pytest

from twoobserve_jax.analysis.statistics import summarise
from twoobserve_jax.api import run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.protocols import suite

IL, JS = ("il", "il", {}), ("js", "js", {})


def rows_of(out):
    return {(r["map"], r["learner"]): r for r in json.loads((out / "suite.json").read_text())["rows"]}


def pilots_of(out):
    data = json.loads((out / "pilots.json").read_text())
    return data, {(p["map"], p["learner"]): p for p in data["programs"]}


@pytest.fixture(scope="module")
def piloted(tmp_path_factory):
    """il on tunnel_to_goal finishes within its 1-s pilot (it needs milliseconds); il on cmu,
    whose first episodes take millions of steps, does not and runs again capped."""
    out = tmp_path_factory.mktemp("pilots") / "suite"
    patch = pytest.MonkeyPatch()
    patch.setattr(suite, "JOBS_PER_MAP", [IL])
    try:
        suite.run_suite(out, maps=("tunnel_to_goal", "cmu"), seeds=2, episodes=20, pilot=1.0,
                        pilot_cap=500, evaluation=0, workers=1, quiet=True)
    finally:
        patch.undo()
    return out


def test_a_finished_pilot_is_the_unbounded_result(piloted):
    rows = rows_of(piloted)
    data, pilots = pilots_of(piloted)
    row, pilot = rows[("tunnel_to_goal", "il")], pilots[("tunnel_to_goal", "il")]
    assert pilot["finished"] and pilot["lanes_running"] == 0 and pilot["suite_cap"] is None
    assert row["max_steps"] is None and row["cap_from"] is None
    alone = run_experiment("tunnel_to_goal", "il", seeds=2, episodes=20, evaluation_episodes=0)
    proto = json.loads((piloted / "suite.json").read_text())["protocol"]
    expected = summarise({k: v[0] for k, v in alone.metrics.items()}, proto["tail"],
                         proto["window"])
    assert {k: row[k] for k in expected} == pytest.approx(expected)
    assert pilot["longest_episode"] == int(alone.metrics["steps"].max())
    # one job each: the finished pilot was not run again
    jobs = json.loads((piloted / "suite_run.json").read_text())["jobs"]
    assert sorted((j["map"], j["learner"]) for j in jobs) == [("cmu", "il"),
                                                              ("tunnel_to_goal", "il")]


def test_an_unfinished_pilot_runs_again_capped_and_both_are_named(piloted):
    rows = rows_of(piloted)
    data, pilots = pilots_of(piloted)
    row, pilot = rows[("cmu", "il")], pilots[("cmu", "il")]
    assert data["pilot_seconds"] == 1.0 and data["pilot_cap"] == 500
    assert not pilot["finished"] and pilot["lanes_running"] >= 1
    assert pilot["episodes_done"] < pilot["episodes_total"] == 40
    assert pilot["longest_episode"] > 500 and pilot["seconds"] >= 1.0
    assert pilot["suite_cap"] == 500 and row["max_steps"] == 500 and row["cap_from"] == "pilot"
    assert row["longest_episode"] <= 500
    assert "| cmu | 133 | 2 | il | 500 (pilot) |" in (piloted / "suite.md").read_text()
    # its checkpoint stays, for a longer pilot to go on from; nothing else does
    kept = list((piloted / ".jobs").iterdir())
    assert len(kept) == 1 and kept[0].name.startswith("cmu-il-")


def test_a_pilot_resumed_gives_the_uninterrupted_result(tmp_path, monkeypatch):
    """js on cmu stops in a 0.05-s pilot; the same suite with no limit goes on from its
    checkpoint, and its rows equal a suite run without a pilot, value for value."""
    monkeypatch.setattr(suite, "JOBS_PER_MAP", [JS])
    common = dict(maps=("cmu",), seeds=2, episodes=3000, evaluation=2, workers=1, quiet=True)
    out, fresh = tmp_path / "resumed", tmp_path / "fresh"
    suite.run_suite(out, pilot=0.05, **common)
    assert not pilots_of(out)[1][("cmu", "js")]["finished"]
    suite.run_suite(out, pilot=float("inf"), force=True, **common)
    suite.run_suite(fresh, pilot=None, **common)
    assert rows_of(out) == rows_of(fresh)
    assert pilots_of(out)[0]["programs"] == [] and not (out / ".jobs").exists()


@pytest.mark.parametrize("flags, message", [
    (["--pilot", "0"], "--pilot 0.0: a pilot's seconds are a number > 0"),
    (["--pilot", "nan"], "--pilot nan"),
    (["--pilot-cap", "0"], "--pilot-cap 0: the cap after a pilot"),
])
def test_bad_pilot_flags_are_refused_before_anything_runs(tmp_path, capsys, flags, message):
    assert main(["suite", "--maps", "isr", *flags, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
