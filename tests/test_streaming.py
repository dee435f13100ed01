"""Metrics stream out of the program block by block; memory is estimated before compiling;
a killed run resumes from its checkpoint bit for bit."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from twoobserve_jax.api import Checkpointing, run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.engine import BLOCK_STEPS, episode_rows_per_block
from twoobserve_jax.files.checkpoint import CheckpointError, RunCheckpoint
from twoobserve_jax.files.results import load_result
from twoobserve_jax.run import memory
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.tables import build_tables


def equal(a, b):
    return all(np.array_equal(a[k], b[k]) for k in a)


def test_rows_per_block_bound_the_episodes_a_lane_can_end():
    tables = build_tables(load_map("isr"))  # shortest episode: 4 steps
    assert episode_rows_per_block(tables, None) == 1 + (BLOCK_STEPS - 1) // 4
    assert episode_rows_per_block(tables, 2) == 1 + (BLOCK_STEPS - 1) // 2


def test_streamed_metrics_equal_the_in_memory_path(tmp_path, monkeypatch):
    # 2observe on ISR learns 7-9 step episodes: 600 episodes take many blocks, and each block
    # ends up to 128 episodes per lane, so rows cross many flushes.
    kwargs = dict(seeds=3, episodes=600, grid={"alpha": [0.05, 0.3]})
    plain = run_experiment("isr", "2observe", **kwargs)
    assert not plain.memory.streamed
    assert plain.programs[0].blocks > 3
    monkeypatch.setattr(memory, "HOST_SHARE", 0.0)  # every run streams to a memory map
    mapped = run_experiment("isr", "2observe", **kwargs)
    assert mapped.memory.streamed and isinstance(mapped.metrics["steps"], np.memmap)
    assert equal(plain.metrics, mapped.metrics)
    checkpointed = run_experiment("isr", "2observe", **kwargs,
                                  checkpoint=Checkpointing(tmp_path / "ck", every_seconds=0.01))
    assert equal(plain.metrics, checkpointed.metrics)
    assert plain.useful_steps == checkpointed.useful_steps == int(plain.metrics["steps"].sum())


def test_memory_estimate_counts_state_rows_and_metrics():
    result = run_experiment("tunnel_to_goal", "mmdp", seeds=2, episodes=5, max_steps=200)
    need = result.memory
    # mmdp's table: F**2 joint states x 16 joint actions, float64, per lane.
    cells = load_map("tunnel_to_goal").n_free
    assert need.device_bytes >= 2 * cells ** 2 * 16 * 8
    assert need.metrics_bytes == 2 * 5 * 7 * 8
    estimate = memory.estimate([], (10, 10, 7), False, host_available=1000)
    assert estimate.streamed and estimate.disk_bytes == 5600 and estimate.host_bytes == 0
    with pytest.raises(memory.InsufficientMemory, match="disk"):
        memory.check(estimate, _cpu(), disk_free=100, host_available=10**9)
    with pytest.raises(memory.InsufficientMemory, match="memory"):
        memory.check(memory.MemoryEstimate(10**6, 10**6, 0, 0, False), _cpu(),
                     host_available=10**5)


def _cpu():
    import jax
    return jax.devices("cpu")[0]


def test_a_run_too_large_is_refused_before_compiling(tmp_path, capsys):
    out = tmp_path / "huge"
    code = main(["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "1000000",
                 "--episodes", "100000000", "--quiet", "--out", str(out),
                 "--checkpoint-every", "60"])
    assert code == 2
    err = capsys.readouterr().err
    assert "5.6 PB" in err and "free" in err, err
    assert not out.exists() and not (tmp_path / "huge.checkpoint").exists()
    assert list(tmp_path.iterdir()) == []


RUN = ["--map", "tunnel_to_goal", "--learner", "il", "--seeds", "4", "--episodes", "100000",
       "--set", "epsilon=0.2", "--quiet", "--no-cache"]


def _cli(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "twoobserve_jax", *args], **kwargs)


@pytest.mark.parametrize("workers", ["1", "2"])
def test_killed_run_resumes_bit_identical(tmp_path, workers):
    reference = tmp_path / "reference"
    assert main(["run", *RUN, "--workers", workers, "--out", str(reference)]) == 0
    out, checkpoint = tmp_path / "run", tmp_path / "run.checkpoint"
    proc = _cli("run", *RUN, "--workers", workers, "--checkpoint-every", "0.2", "--out", str(out))
    deadline = time.time() + 300
    saved = lambda: list(checkpoint.rglob("program_0.npz"))  # noqa: E731
    while len(saved()) < int(workers) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists(), "the run finished before it was killed: make it longer"
    # Other arguments are refused, and nothing is written.
    assert main(["run", *RUN, "--workers", workers, "--set", "alpha=0.2", "--resume",
                 str(checkpoint), "--out", str(out)]) == 2
    assert not out.exists()
    assert main(["run", *RUN, "--workers", workers, "--resume", str(checkpoint),
                 "--out", str(out)]) == 0
    first, _ = load_result(reference)
    resumed, config = load_result(out)
    assert equal(first, resumed)
    assert config["useful_steps"] == int(first["steps"].sum())
    assert not checkpoint.exists()  # removed once the result is saved


def test_resume_refuses_a_missing_foreign_or_old_checkpoint(tmp_path):
    assert main(["run", *RUN, "--resume", str(tmp_path / "nothing"), "--out",
                 str(tmp_path / "o")]) == 2
    shape = (1, 5, 7)
    RunCheckpoint(Checkpointing(tmp_path / "ck", 1.0), {"learner": "il"}, shape).close()
    with pytest.raises(CheckpointError, match="learner"):
        RunCheckpoint(Checkpointing(tmp_path / "ck", 1.0, resume=True), {"learner": "js"}, shape)
    with pytest.raises(CheckpointError, match="already holds"):
        RunCheckpoint(Checkpointing(tmp_path / "ck", 1.0), {"learner": "il"}, shape)
    # a checkpoint of the format before this one (no "format" key) is refused by name
    old = tmp_path / "old"
    old.mkdir()
    (old / "identity.json").write_text(json.dumps({"learner": "il"}))
    with pytest.raises(CheckpointError, match="format 1"):
        RunCheckpoint(Checkpointing(old, 1.0, resume=True), {"learner": "il"}, shape)


def test_a_checkpoint_in_use_is_refused(tmp_path, capsys):
    held = RunCheckpoint(Checkpointing(tmp_path / "ck", 1.0), {"learner": "il"}, (1, 5, 7))
    try:
        with pytest.raises(CheckpointError, match="in use"):
            RunCheckpoint(Checkpointing(tmp_path / "ck", 1.0, resume=True), {"learner": "il"},
                          (1, 5, 7))
    finally:
        held.close()
    # the command line: a run that holds its checkpoint, and a second run on it (exit 2)
    out, checkpoint = tmp_path / "run", tmp_path / "run.checkpoint"
    proc = _cli("run", *RUN, "--workers", "1", "--checkpoint-every", "0.2", "--out", str(out))
    try:
        deadline = time.time() + 120
        while not list(checkpoint.rglob("program_0.npz")) and time.time() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, "the first run ended before the second one started"
        assert main(["run", *RUN, "--workers", "1", "--resume", str(checkpoint),
                     "--out", str(out)]) == 2
        assert "in use by a running run" in capsys.readouterr().err
    finally:
        proc.kill()
        proc.wait()
