"""Ctrl-C (SIGINT) and SIGTERM stop a run cleanly: exit 130 and no output directory."""

import signal
import subprocess
import sys
import time

import pytest


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_writes_nothing(tmp_path, sig):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "twoobserve_jax", "run", "--map", "two_robot", "--learner", "il",
         "--seeds", "2", "--episodes", "100000", "--no-cache", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Wait until it is running blocks (its progress line), then interrupt.
    deadline = time.time() + 120
    line = ""
    while time.time() < deadline and "episodes" not in line:
        line = proc.stderr.readline()
    assert "episodes" in line, "the run never reported progress"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "nothing was written" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []
