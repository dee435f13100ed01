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


def test_the_pilot_table_reads_a_suites_pilots(tmp_path):
    """scripts/pilot_table.py: a stopped pilot by how far it got, a finished one by its
    seconds, a short finished one left out with --min-seconds."""
    pilot = {"lanes_running": 0, "lane_steps_per_second": 1.8e6, "episodes_total": 100_000}
    (tmp_path / "pilots.json").write_text(json.dumps({"pilot_seconds": 300.0, "pilot_cap": 10_000,
                                                      "programs": [
        {**pilot, "map": "isr", "learner": "il", "finished": False, "seconds": 300.2,
         "episodes_done": 5123, "lanes_running": 2, "longest_episode": 4_567_890,
         "suite_cap": 10_000},
        {**pilot, "map": "isr", "learner": "cq", "finished": True, "seconds": 12.2,
         "episodes_done": 100_000, "longest_episode": 977, "suite_cap": None},
        {**pilot, "map": "isr", "learner": "js", "finished": True, "seconds": 0.4,
         "episodes_done": 100_000, "longest_episode": 50, "suite_cap": None}]}))
    done = script("pilot_table.py", str(tmp_path), "--min-seconds", "1")
    assert done.returncode == 0, done.stderr
    assert ("| isr | il | 5,123 of 100,000 episodes | 2 | 4,567,890 steps | 1.8M | cap 10,000 |"
            in done.stdout)
    assert "| isr | cq | finished in 12 s |  | 977 steps | 1.8M | unbounded |" in done.stdout
    assert "| js |" not in done.stdout and "pilot (300 s, unbounded)" in done.stdout


def test_the_benchmark_is_a_table_of_parts_and_runs_one():
    done = script("benchmark.py", "--parts", "listing", "--json", "/dev/stdout")
    assert done.returncode == 0, done.stderr
    assert "twoobserve maps:" in done.stdout and '"maps_seconds"' in done.stdout
    refused = script("benchmark.py", "--parts", "listing,nonsense")
    assert refused.returncode == 2 and "unknown nonsense" in refused.stderr
    assert "loops" in refused.stderr  # the parts are listed


def test_the_gpu_part_measures_a_sweep_of_lanes_and_its_script_parses():
    done = script("benchmark.py", "--_part", "lanes", "--_learner", "il:12")
    assert done.returncode == 0, done.stderr
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert row["lanes"] == 12 and row["useful_steps"] > 0 and row["useful_steps_per_second"] > 0
    assert "device_peak_bytes" in row and row["device"]
    assert subprocess.run(["bash", "-n", str(ROOT / "scripts" / "gpu_check.sh")]).returncode == 0


def test_the_lowered_programs_check_prints_a_hash_per_call():
    first = script("lowered_programs.py", "--first", "1")
    assert first.returncode == 0, first.stderr
    lines = [line.split() for line in first.stdout.splitlines()]
    assert [line[4] for line in lines] == ["init", "chunk32", "chunk8"]
    assert all(line[:2] == ["il", "tunnel_to_goal"] and len(line[5]) == 16 for line in lines)
    assert script("lowered_programs.py", "--first", "1").stdout == first.stdout  # deterministic
