"""The result scripts run end to end on tiny settings (their full runs make results/)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from twoobserve_jax.analysis.statistics import summarise
from twoobserve_jax.api import run_experiment

ROOT = Path(__file__).resolve().parents[1]


def script(name, *args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / name), *args],
                          capture_output=True, text=True, timeout=600)


def test_gla_variants_writes_its_table_and_figure(tmp_path):
    done = script("gla_variants.py", "--seeds", "2", "--episodes", "40", "--max-steps", "500",
                  "--variants", "danger,return", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    record = json.loads((tmp_path / "gla_variants.json").read_text())
    assert [(r["map"], r["variant"]) for r in record["rows"]] == [
        (m, v) for m in ("tunnel_to_goal", "two_robot", "isr") for v in ("danger", "return")]
    assert (tmp_path / "gla_variants.png").stat().st_size > 10_000
    table = (tmp_path / "gla_variants.md").read_text()
    assert table.count("| isr (6) |") == 2
    # The danger row is the plain 2observe run's summary.
    plain = run_experiment("isr", "2observe", seeds=2, episodes=40, max_steps=500)
    expected = summarise({k: v[0] for k, v in plain.metrics.items()}, record["tail"], 4)
    row = next(r for r in record["rows"] if r["map"] == "isr" and r["variant"] == "danger")
    np.testing.assert_allclose(row["steps"], expected["steps"])
    assert row["collisions"] == expected["collisions"]


def test_gla_variants_refuses_an_unknown_variant(tmp_path):
    done = script("gla_variants.py", "--variants", "danger,psychic", "--out", str(tmp_path))
    assert done.returncode == 2 and "psychic" in done.stderr
    assert not (tmp_path / "gla_variants.json").exists()


def test_the_pilot_table_reads_each_pilots_last_progress_and_its_end(tmp_path):
    """scripts/pilot_table.py: a finished pilot by its exit status and wall time, a stopped
    one by its last progress line (episodes done, longest episode, lane-steps a second)."""
    (tmp_path / "summary.txt").write_text("isr il rc=124 wall=300.5\nisr cq rc=0 wall=12.2\n")
    line = ("il on isr [1/1] episodes {done}/100,000 (5%)  ETA unknown  live lanes 9  longest "
            "current episode {longest} steps  0.21M steps/s per lane ({rate}M lane-steps/s)")
    (tmp_path / "log_isr_il.txt").write_text(
        line.format(done="1,000", longest="77", rate="9.9") + "\r"
        + line.format(done="5,123", longest="4,567,890", rate="1.8") + "\n\ntwoobserve: "
        "interrupted; nothing was written\n")
    (tmp_path / "log_isr_cq.txt").write_text(
        line.format(done="100,000", longest="0", rate="0.5")
        + "\nwrote /tmp/x: 1,612,953 steps in 13.7s (compile 9.7s, utilisation 1.00)\n")
    done = script("pilot_table.py", str(tmp_path), "--json", str(tmp_path / "p.json"))
    assert done.returncode == 0, done.stderr
    il, cq = json.loads((tmp_path / "p.json").read_text())
    assert il == {"map": "isr", "program": "il", "finished": False, "wall_seconds": 300.5,
                  "episodes_done": 5123, "episodes": 100_000,
                  "lane_steps_per_second": 1.8e6, "longest_episode": 4_567_890}
    assert cq["finished"] and cq["steps"] == 1_612_953 and "longest_episode" not in cq
    assert "| isr | il | 5,123 of 100,000 episodes | 4,567,890 steps | 1.8M |" in done.stdout
    assert "| isr | cq | finished in 12 s |  | 0.5M |" in done.stdout


def test_the_benchmark_is_a_table_of_parts_and_runs_one():
    done = script("benchmark.py", "--parts", "listing", "--json", "/dev/stdout")
    assert done.returncode == 0, done.stderr
    assert "twoobserve maps:" in done.stdout and '"maps_seconds"' in done.stdout
    refused = script("benchmark.py", "--parts", "listing,nonsense")
    assert refused.returncode == 2 and "unknown nonsense" in refused.stderr
    assert "loops" in refused.stderr  # the parts are listed


def test_the_lowered_programs_check_prints_a_hash_per_call():
    first = script("lowered_programs.py", "--first", "1")
    assert first.returncode == 0, first.stderr
    lines = [line.split() for line in first.stdout.splitlines()]
    assert [line[4] for line in lines] == ["init", "chunk32", "chunk8"]
    assert all(line[:2] == ["il", "tunnel_to_goal"] and len(line[5]) == 16 for line in lines)
    assert script("lowered_programs.py", "--first", "1").stdout == first.stdout  # deterministic
