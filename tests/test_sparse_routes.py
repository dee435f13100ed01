"""cq and loc through every route: workers, a checkpoint and its resume, sweeps, report."""

import numpy as np
import pytest

from twoobserve_jax.analysis.report import sweep_curves, sweep_table
from twoobserve_jax.api import Checkpointing, run_experiment
from twoobserve_jax.cli.parser import main

RUN = dict(seeds=3, episodes=30000, save_tables=True)


def same(a, b):
    assert a.keys() == b.keys()
    for name in a:
        assert np.array_equal(a[name], b[name]), name


@pytest.mark.parametrize("learner", ["cq", "loc"])
def test_workers_and_a_resumed_checkpoint_give_the_one_process_run(tmp_path, learner):
    reference = run_experiment("tunnel_to_goal", learner, **RUN)
    split = run_experiment("tunnel_to_goal", learner, workers=2, **RUN)
    same(reference.metrics, split.metrics)
    same(reference.evaluation, split.evaluation)
    same(reference.learned, split.learned)

    calls = []

    def interrupt(program, programs, static, progress):
        calls.append(progress)
        if len(calls) == 2:
            raise KeyboardInterrupt

    directory = tmp_path / "checkpoint"
    with pytest.raises(KeyboardInterrupt):
        run_experiment("tunnel_to_goal", learner, progress=interrupt,
                       checkpoint=Checkpointing(directory, every_seconds=1e-6), **RUN)
    assert calls[-1].episodes_done < 3 * RUN["episodes"]  # stopped part-way
    resumed = run_experiment("tunnel_to_goal", learner,
                             checkpoint=Checkpointing(directory, resume=True), **RUN)
    same(reference.metrics, resumed.metrics)
    same(reference.evaluation, resumed.evaluation)
    same(reference.learned, resumed.learned)


def test_a_cq_sweep_and_its_report(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["run", "--map", "isr", "--learner", "cq", "--seeds", "2", "--episodes", "300",
                 "--grid", "gamma=0.8,0.9", "--grid", "alpha=0.05,0.2", "--quiet", "--out",
                 str(out)]) == 0
    rows = sweep_table(out, tail=100)
    assert [(r["gamma"], r["alpha"]) for r in rows] == [(0.8, 0.05), (0.8, 0.2), (0.9, 0.05),
                                                        (0.9, 0.2)]
    for r in rows:
        assert r["augmented_end"] >= 0 and 0 <= r["greedy_arrived"] <= 1
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "augmented per agent" in text and "greedy own steps" in text
    # A per-agent metric's curves run over the episodes (the mean over agents).
    lines, _ = sweep_curves(out, metric="augmented", window=10)
    assert len(lines) == 4 and all(line[1][0].shape == (300,) for line in lines)
    assert main(["plot", str(out), "--metric", "augmented", "--out",
                 str(tmp_path / "augmented.png")]) == 0
    # Each gamma is its own program (its prior), the alphas share one.
    import json
    config = json.loads((out / "config.json").read_text())
    assert sorted(p["static"]["gamma"] for p in config["programs"]) == [0.8, 0.9]


def test_wide_chunks_give_the_serial_chunks_results(monkeypatch):
    """A GPU's wide chunks (gathers and one scatter a table) against the CPU's serial ones
    (one-lane slices and updates), forced on the CPU: bit for bit. cq reads and writes both
    entries and rows through ``learners.qlearning``; loc's accesses differ only in how
    many axes they index."""
    learner = "cq"
    from twoobserve_jax.engine import program

    kwargs = dict(seeds=20, episodes=150, save_tables=True)
    serial = run_experiment("isr", learner, **kwargs)
    # 17 lanes: past writes.SEQUENTIAL_MAX_LANES, the gather and scatter path a GPU takes
    monkeypatch.setattr(program, "CHUNK_SIZES", {"cpu": (17, 1)})
    wide = run_experiment("isr", learner, **kwargs)
    assert wide.programs[0].executed_lane_steps != serial.programs[0].executed_lane_steps
    same(serial.metrics, wide.metrics)
    same(serial.evaluation, wide.evaluation)
    same(serial.learned, wide.learned)
