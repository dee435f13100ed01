"""`run --submit local`: a sweep's shards as a submitit job array on this machine, watched,
retried and merged, bit-identical to one process; detached and collected; cancelled."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from twoobserve_jax.cli.submitting import without_options
from twoobserve_jax.cli.parser import main
from twoobserve_jax.files.results import load_result

pytest.importorskip("submitit")

SWEEP = ["run", "--map", "isr", "--learner", "il", "--seeds", "3", "--episodes", "30",
         "--grid", "alpha=0.05,0.1"]


def cli(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "twoobserve_jax", *args],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            **kwargs)


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("one") / "run"
    assert main([*SWEEP, "--workers", "1", "--quiet", "--out", str(out)]) == 0
    return load_result(out)[0]


def assert_same(one, out: Path, shards: int):
    merged, config = load_result(out)
    assert set(merged) == set(one)
    for name in one:
        assert np.array_equal(one[name], merged[name]), name
    assert len(config["merged_from"]) == shards
    assert not Path(f"{out}.parts").exists()  # the parts and logs are gone once merged


def test_three_local_shards_merge_to_the_one_process_result(one_process, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main([*SWEEP, "--submit", "local", "--shards", "3", "--out", str(out)]) == 0
    assert "submitted 3 shards to local" in capsys.readouterr().err
    assert_same(one_process, out, 3)


def test_detach_then_collect_gives_the_same_result(one_process, tmp_path):
    out = tmp_path / "sweep"
    run = cli(*SWEEP, "--submit", "local", "--shards", "2", "--detach", "--out", str(out))
    deadline = time.time() + 120
    while not (Path(f"{out}.parts") / "submission.json").exists() and time.time() < deadline:
        time.sleep(0.2)
    collected = subprocess.run([sys.executable, "-m", "twoobserve_jax", "collect", str(out)],
                               capture_output=True, text=True, timeout=120)
    if collected.returncode == 3:  # some shards still running: named, nothing merged
        assert "still running or waiting" in collected.stdout and not out.exists()
    run.communicate(timeout=300)  # its shards hold its stderr open until they end
    assert run.returncode == 0
    collected = subprocess.run([sys.executable, "-m", "twoobserve_jax", "collect", str(out)],
                               capture_output=True, text=True, timeout=120)
    assert collected.returncode == 0, collected.stdout + collected.stderr
    assert_same(one_process, out, 2)


def _shard_processes(folder: Path) -> list[int]:
    """The pids of submitit's task processes for jobs in ``folder``."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                command = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ")
            except OSError:
                continue
            if b"submitit.core._submit" in command and str(folder).encode() in command:
                pids.append(int(entry))
    return pids


def test_a_killed_shard_is_named_and_retried_and_the_result_is_the_same(one_process, tmp_path):
    out = tmp_path / "sweep"
    run = cli(*SWEEP, "--submit", "local", "--shards", "2", "--retries", "1", "--out", str(out))
    deadline = time.time() + 120
    while not (pids := _shard_processes(Path(f"{out}.parts"))) and time.time() < deadline:
        time.sleep(0.05)
    assert pids, "no shard process appeared"
    os.kill(pids[0], signal.SIGKILL)
    _, err = run.communicate(timeout=300)
    assert run.returncode == 0, err[-3000:]
    assert "failed" in err and "submitted again (1 of 1)" in err
    assert_same(one_process, out, 2)


def test_ctrl_c_cancels_the_jobs_and_writes_nothing(tmp_path):
    out = tmp_path / "sweep"
    run = cli(*SWEEP[:-2], "--episodes", "100000", "--submit", "local", "--shards", "2",
              "--out", str(out))
    deadline = time.time() + 120
    while not _shard_processes(Path(f"{out}.parts")) and time.time() < deadline:
        time.sleep(0.05)
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 130 and "nothing was written" in err, err[-2000:]
    assert not out.exists() and not Path(f"{out}.parts").exists()
    deadline = time.time() + 30
    while _shard_processes(Path(f"{out}.parts")) and time.time() < deadline:
        time.sleep(0.2)
    assert not _shard_processes(Path(f"{out}.parts"))


@pytest.mark.parametrize("extra,message", [
    (["--shards", "7"], "--shards 7: the run has 6 lanes"),
    ([], "--submit local needs --shards N"),
    (["--shards", "2", "--shard", "0/2"], "--shard with --submit"),
    (["--shards", "2", "--resume", "x"], "--resume with --submit"),
    (["--shards", "2", "--slurm-partition", "gpu"], "need --submit slurm"),
    (["--shards", "2", "--slurm-extra", "account"], "--slurm-extra 'account': expected"),
])
def test_bad_submissions_are_refused_before_anything_is_submitted(extra, message, tmp_path,
                                                                    capsys):
    out = tmp_path / "sweep"
    assert main([*SWEEP, "--submit", "local", *extra, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and not Path(f"{out}.parts").exists()


def test_without_slurm_the_message_says_so(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no srun, no sbatch
    assert main([*SWEEP, "--submit", "slurm", "--shards", "2", "--out",
                 str(tmp_path / "x")]) == 2
    assert "--submit slurm: Could not detect" in capsys.readouterr().err
    assert not (tmp_path / "x.parts").exists()


def test_without_submitit_the_message_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "submitit", None)  # import fails
    assert main([*SWEEP, "--submit", "slurm", "--shards", "2", "--out",
                 str(tmp_path / "x")]) == 2
    assert "pip install 'twoobserve-jax[cluster]'" in capsys.readouterr().err


def test_a_shards_arguments_are_the_runs_less_the_submission():
    argv = [*SWEEP, "--submit", "slurm", "--shards", "4", "--slurm-time=60", "--detach",
            "--slurm-extra", "qos=long", "--force", "--out", "x", "--workers", "2"]
    assert without_options(argv) == SWEEP


def test_slurms_refusal_is_shown_and_nothing_is_left(tmp_path, capsys, monkeypatch):
    bin_folder = tmp_path / "bin"
    bin_folder.mkdir()
    sbatch = bin_folder / "sbatch"
    sbatch.write_text("#!/bin/sh\necho 'sbatch: error: invalid partition specified: nope' >&2\n"
                      "exit 1\n")
    sbatch.chmod(0o755)
    (bin_folder / "srun").write_text("#!/bin/sh\nexit 0\n")
    (bin_folder / "srun").chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_folder}{os.pathsep}{os.environ['PATH']}")
    out = tmp_path / "sweep"
    assert main([*SWEEP, "--submit", "slurm", "--shards", "2", "--slurm-partition", "nope",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "invalid partition specified: nope" in err, err
    assert not out.exists() and not Path(f"{out}.parts").exists()


def test_a_protocols_jobs_as_a_local_array_give_the_in_process_outcomes(tmp_path):
    from twoobserve_jax.protocols.common import protocol, run_jobs

    proto = protocol({}, False, seeds=2, episodes=20, max_steps=500, evaluation=2)
    jobs = [("isr", "il", "il", {}, 500), ("isr", "2observe", "2observe", {}, 500)]
    alone = run_jobs(jobs, proto, True, 1, False, tmp_path / "alone")
    arrayed = run_jobs(jobs, proto, True, None, False, tmp_path / "array",
                       {"scheduler": "local", "options": {}, "retries": 0})
    assert set(alone) == set(arrayed) == {("isr", "il"), ("isr", "2observe")}
    for key, outcome in alone.items():
        for name, value in outcome["metrics"].items():
            assert np.array_equal(value, arrayed[key]["metrics"][name]), (key, name)
        assert np.array_equal(outcome["u"] if outcome["u"] is not None else 0,
                              arrayed[key]["u"] if arrayed[key]["u"] is not None else 0)
