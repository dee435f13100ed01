"""`twoobserve deep`: its result is read by report and plot, it repeats bit for bit, bad input
exits with 2 before anything compiles, and Ctrl-C writes nothing."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("jaxmarl")
pytest.importorskip("flashbax")

from twoobserve_jax.cli.parser import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# A tiny VDN run: 2 seeds x 4,096 steps, a checkpoint every 1,024.
TINY = ["deep", "--learner", "vdn", "--map", "isr", "--observation", "sight", "--seeds", "2",
        "--timesteps", "4096", "--eval-every", "1024", "--grid", "NUM_ENVS=8",
        "--grid", "LEARNING_STARTS=512", "--quiet"]


def test_a_deep_run_is_read_by_report_and_plot_and_repeats(tmp_path, capsys):
    assert main(TINY + ["--out", str(tmp_path / "a")]) == 0
    config = json.loads((tmp_path / "a" / "config.json").read_text())
    assert config["kind"] == "deep" and config["env_steps"] == [0, 1024, 2048, 3072, 4096]
    assert config["metrics_shape"] == [1, 2, 5] and config["useful_steps"] == 2 * 4096
    metrics = np.load(tmp_path / "a" / "metrics.npz")
    evaluation = np.load(tmp_path / "a" / "evaluation.npz")
    assert metrics["steps"].shape == (1, 2, 5) and metrics["training_returns"].shape == (1, 2, 32)
    assert evaluation["own_steps"].shape == (1, 2, 10, 2)
    assert evaluation["sampled_steps"].shape == (1, 2, 10)
    capsys.readouterr()
    assert main(["report", str(tmp_path / "a")]) == 0
    table = capsys.readouterr().out
    assert "The last 1 checkpoint(s) of each seed's learning curve" in table
    assert "| 8 | 512 |" in table and "| 8,192 | 2 |" in table
    assert main(["plot", str(tmp_path / "a"), "--out", str(tmp_path / "curve.png"),
                 "--metric", "sampled_steps"]) == 0
    assert (tmp_path / "curve.png").read_bytes()[:4] == b"\x89PNG"
    assert main(TINY + ["--out", str(tmp_path / "b")]) == 0  # the same command again
    again = np.load(tmp_path / "b" / "metrics.npz")
    for name in metrics.files:
        np.testing.assert_array_equal(metrics[name], again[name], err_msg=name)
    # scripts/deep_baselines.py's table reads such folders beside the committed suites
    (tmp_path / "table").mkdir()
    done = subprocess.run([sys.executable, "scripts/deep_baselines.py", "table", str(tmp_path),
                           "--out", str(tmp_path / "table")], capture_output=True, text=True,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    text = (tmp_path / "table" / "deep_baselines.md").read_text()
    assert text.count("| isr (6) | VDN (sight) |") == 2 and "| isr | 2observe |" in text
    assert (tmp_path / "table" / "deep_baselines.png").exists()


@pytest.mark.parametrize("argv, message", [
    (["--learner", "dqn"], "invalid choice: 'dqn'"),
    (["--observation", "radar"], "invalid choice: 'radar'"),
    (["--timesteps", "100"], "--timesteps (the config's TOTAL_TIMESTEPS)=100 is less than one "
                             "rollout"),
    (["--grid", "LEARNING_RATE=0.1"], "unknown key(s) LEARNING_RATE"),
    (["--grid", "TOTAL_TIMESTEPS=5"], "--grid TOTAL_TIMESTEPS: set it with --timesteps"),
    (["--grid", "SEED=5"], "--grid SEED: JaxMARL's bookkeeping"),
    (["--grid", "BUFFER_SIZE=2000000000"], "the training program needs about"),
    (["--grid", "BUFFER_SIZE=3000000000"], "BUFFER_SIZE=3000000000: use at most"),
    (["--seeds", "0"], "--seeds 0: use a whole number >= 1"),
    (["--map", "nowhere"], "no map 'nowhere'"),
    (["--eval-every", "0"], "--eval-every 0: use a whole number of steps"),
])
def test_bad_input_exits_with_2_before_anything_compiles(argv, message, tmp_path, capsys):
    flags = dict(zip(TINY[1:-1:2], TINY[2:-1:2]))  # TINY's flags with values, less its grid
    flags.pop("--grid")
    grid = ["--grid", "NUM_ENVS=8"] + (argv if argv[0] == "--grid" else [])
    flags.update({} if argv[0] == "--grid" else dict(zip(argv[::2], argv[1::2])))
    words = ["deep", *[w for pair in flags.items() for w in pair], *grid, "--quiet",
             "--out", str(tmp_path / "out")]
    started = time.perf_counter()
    try:
        status = main(words)
    except SystemExit as exit_:  # argparse's refusal of a choice
        status = exit_.code
    assert status == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and time.perf_counter() - started < 30


def test_an_earlier_result_is_kept_without_force(tmp_path, capsys):
    out = tmp_path / "a"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(TINY + ["--out", str(out)]) == 2
    assert "--out" in capsys.readouterr().err and (out / "notes.txt").read_text() == "mine"


def test_ctrl_c_writes_nothing(tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "twoobserve_jax", "deep", "--learner", "ippo", "--map",
               "isr", "--seeds", "2", "--timesteps", "2000000", "--grid", "NUM_ENVS=4",
               "--out", str(out)]
    process = subprocess.Popen(command, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
    seen = ""
    while "checkpoint 1/" not in seen:  # training has begun
        char = process.stderr.read(1)
        assert char, seen[-2000:]
        seen += char
    process.send_signal(signal.SIGINT)
    _, rest = process.communicate(timeout=120)
    assert process.returncode == 130, (seen + rest)[-2000:]
    assert "interrupted; nothing was written" in rest
    assert not out.exists() and not list(tmp_path.iterdir())
