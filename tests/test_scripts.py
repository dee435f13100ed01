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


def test_the_table1_scripts_exact_search_gives_the_maps_best_mean_own_steps():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        from cq_table1 import best_mean_own_steps
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    from twoobserve_jax.world.gridmap import load_map
    # TunnelToGoal: one agent waits a step at the tunnel's mouth; CIT: the rules' 11.5.
    assert best_mean_own_steps(load_map("tunnel_to_goal")) == 10.5
    assert best_mean_own_steps(load_map("cit")) == 11.5
