"""`twoobserve suite --quick` end to end: every file, every learner on three maps (a paper
map, a map capped per program and one capped per map), sane numbers."""

import csv
import json
import math

import pytest

from twoobserve_jax.cli.parser import main
from twoobserve_jax.options import ConfigError
from twoobserve_jax.protocols.common import RUN_KEYS
from twoobserve_jax.protocols.suite import OUTPUT_FILES, JOBS_PER_MAP, parse_caps
MAPS = ("isr", "mit", "cmu")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    assert main(["suite", "--quick", "--quiet", "--cap", "cmu=1500", "--cap", "mit:il=1000",
                 "--maps", ",".join(MAPS), "--out", str(out)]) == 0
    return out


def test_every_file_is_written(quick):
    for name in OUTPUT_FILES:
        assert (quick / name).stat().st_size > 0, name
    assert [p.name for p in quick.iterdir() if p.name.startswith(".")] == []  # no leftovers
    assert (quick / "suite.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_numbers_are_finite_and_in_range(quick):
    summary = json.loads((quick / "suite.json").read_text())
    rows = summary["rows"]
    assert {(r["map"], r["learner"]) for r in rows} == {
        (m, label) for m in MAPS for label, _, _ in JOBS_PER_MAP}
    for r in rows:
        cap = {"cmu": 1500}.get(r["map"], 1000 if (r["map"], r["learner"]) == ("mit", "il")
                                else 2000)
        assert r["max_steps"] == cap
        for name in ("steps", "collisions", "coordinations"):
            for key in (f"{name}_iqm", f"{name}_iqm_low", f"{name}_iqm_high", name):
                assert math.isfinite(r[key]) and r[key] >= 0, (r["map"], r["learner"], key)
            assert r[f"{name}_iqm_low"] <= r[f"{name}_iqm"] <= r[f"{name}_iqm_high"]
        assert r["joint_optimum"] <= r["steps_iqm"] <= cap
        assert r["longest_episode"] <= cap and r["useful_steps"] > 0
        assert r["settle_episode"] is None or \
            0 <= r["settle_episode"] <= summary["protocol"]["episodes"]
        if r["learner"] in ("il", "js", "mmdp"):
            assert r["coordinations"] == 0  # they have no coordination mechanism
        assert 0 <= r["greedy_arrived"] <= 1 and r["greedy_own_steps_low"] <= \
            r["greedy_own_steps"] <= r["greedy_own_steps_high"] <= 1000
    with open(quick / "suite.csv") as handle:
        assert len(list(csv.DictReader(handle))) == len(rows)
    text = (quick / "suite.md").read_text()
    assert "cmu (cap 1,500)" in text and text.count("\n| cmu |") == len(JOBS_PER_MAP)
    record = json.loads((quick / "suite_run.json").read_text())
    assert {(j["map"], j["learner"]) for j in record["jobs"]} == {
        (r["map"], r["learner"]) for r in rows}
    assert all(j["wall_seconds"] > 0 and 0 < j["utilisation"] <= 1 for j in record["jobs"])
    assert record["command"].startswith("twoobserve suite") and "instruction_set" in \
        record["versions"]
    assert not set(RUN_KEYS) & set(rows[0])  # the metrics hold nothing of how the run went


def test_refuses_existing_files_and_bad_caps(quick, capsys):
    assert main(["suite", "--quick", "--quiet", "--out", str(quick)]) == 2
    assert "--force" in capsys.readouterr().err
    assert parse_caps(["mit:onehot=5", "cmu=7"]) == {"mit:2observe (features=onehot)": 5,
                                                     "cmu": 7}
    for bad in (["nowhere=10"], ["mit=ten"], ["mit=0"], ["mit"], ["mit:nope=3"]):
        with pytest.raises(ConfigError):
            parse_caps(bad)


def test_three_agents_and_a_job_refused_by_its_memory_estimate(tmp_path, monkeypatch, capsys):
    """On tunnel_to_goal_3 with 300 MB available: mmdp's two lanes (55^3 states x 64 joint
    actions, 8 bytes, four copies: 681 MB) are refused and say so; the others run."""
    from twoobserve_jax.run import memory

    monkeypatch.setattr(memory, "available_host_bytes", lambda: 300_000_000)
    out = tmp_path / "suite"
    assert main(["suite", "--quick", "--quiet", "--maps", "tunnel_to_goal_3", "--episodes", "20",
                 "--workers", "1", "--out", str(out)]) == 0
    rows = {r["learner"]: r for r in json.loads((out / "suite.json").read_text())["rows"]}
    assert set(rows) == {label for label, _, _ in JOBS_PER_MAP}
    assert rows["mmdp"]["refused"] == "681.5 MB" and "steps_iqm" not in rows["mmdp"]
    for label, r in rows.items():
        assert r["agents"] == 3
        if label != "mmdp":
            assert r["refused"] is None and math.isfinite(r["steps_iqm"]), label
    assert "| tunnel_to_goal_3 | 55 | 3 | mmdp | - | refused: 681.5 MB (12) |" in \
        (out / "suite.md").read_text()
    capsys.readouterr()
    assert main(["suite", "--quick", "--maps", "tunnel_to_goal_5", "--out",
                 str(tmp_path / "x")]) == 2
    assert "--maps 'tunnel_to_goal_5'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
