"""engine.trace: a traced lane continues exactly as the engine runs it (the same steps, the
same random words), with every agent's cell after each step."""

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax.engine import BLOCK_STEPS, default_program
from twoobserve_jax.engine.trace import make_trace
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.tables import build_tables


def test_a_traced_lane_ends_where_the_engines_calls_end():
    with jax.enable_x64(True):
        tables = build_tables(load_map("isr"))
        program = default_program("2observe", tables, lanes=1, episodes=1000, chunks=(1,))
        start = program.initial_state()
        limits = jnp.asarray(program.limits)
        ran, _ = program.executable(1)(jax.tree.map(jnp.copy, start), jnp.int32(0), limits,
                                      jnp.int32(3))
        trace = jax.jit(make_trace(program.learner, program.tables, None), static_argnums=3)
        traced, cells = trace(start, jnp.int32(0), limits, 3)
    assert cells.shape == (3 * BLOCK_STEPS, 1, 2)
    for a, b in zip(jax.tree.leaves(traced), jax.tree.leaves(ran)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(cells[-1], traced.env.pos)
    # every cell is a free cell, and the agents move one cell (or stay) a step
    assert ((0 <= cells) & (cells < len(tables.next_cell))).all()


def test_the_trap_figures_come_from_a_short_trapped_run(tmp_path):
    """il on cmu stops in a 0.5-s budget with lanes in episodes of millions of steps; the
    script traces the longest on from its checkpoint and draws and counts what it finds."""
    import importlib.util
    import json
    from pathlib import Path

    import pytest

    from twoobserve_jax.api import Checkpointing, TimeBudgetSpent, run_experiment

    record = tmp_path / "record"
    with pytest.raises(TimeBudgetSpent):
        run_experiment("cmu", "il", seeds=2, episodes=20, evaluation_episodes=0,
                       time_budget=0.5, checkpoint=Checkpointing(record))
    path = Path(__file__).resolve().parents[1] / "scripts" / "trap_figures.py"
    spec = importlib.util.spec_from_file_location("trap_figures", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main([str(record), "--out", str(tmp_path / "out"), "--steps", "5000"]) == 0
    [program] = json.loads((tmp_path / "out" / "traps.json").read_text())["programs"]
    assert (program["map"], program["learner"]) == ("cmu", "il")
    assert program["traced_steps"] == 5120 and program["lanes_running"] >= 1
    assert program["steps_when_the_pilot_stopped"] > 10_000
    for agent in program["agents"]:
        assert 0 <= agent["share_in_zero_valued_cells"] <= 1
        assert agent["cells_holding_90_percent"] >= 1
    figure = tmp_path / "out" / program["figure"]
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 20_000
    assert "## il on cmu" in (tmp_path / "out" / "traps.md").read_text()
    # a later run keeps the programs of the maps it is told to keep, as they were
    traps = tmp_path / "out" / "traps.json"
    earlier = json.loads(traps.read_text())["programs"]
    traps.write_text(json.dumps({"programs": [{**earlier[0], "map": "four_robot"}]}))
    assert script.main([str(record), "--out", str(tmp_path / "out"), "--steps", "512",
                        "--keep-maps", "four_robot"]) == 0
    kept, new = json.loads(traps.read_text())["programs"]
    assert (kept["map"], kept["kept"], kept["traced_steps"]) == ("four_robot", True, 5120)
    assert (new["map"], new["traced_steps"]) == ("cmu", 512) and "kept" not in new
    assert "## il on four_robot (kept from an earlier run" in \
        (tmp_path / "out" / "traps.md").read_text()
    assert script.main([str(tmp_path / "nothing")]) == 2
