"""Faults of processes never hang a user, and leave nothing behind."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LONG = ["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "4", "--episodes",
        "3000000", "--set", "epsilon=0.2", "--workers", "2", "--quiet", "--no-cache"]


def _environment(tmp_path) -> dict:
    temporary = tmp_path / "tmp"
    temporary.mkdir(exist_ok=True)
    return {**os.environ, "TMPDIR": str(temporary)}


def _workers_of(parent: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            command = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent \
                and b"twoobserve_jax.processes.worker" in command:
            found.append(int(entry.name))
    return found


def _gone(pid: int) -> bool:
    """Ended (a zombie whose parent has gone counts as ended)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")


def _start_and_wait_for_a_worker(tmp_path, *extra):
    proc = subprocess.Popen([sys.executable, "-m", "twoobserve_jax", *LONG, *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=_environment(tmp_path))
    deadline = time.time() + 120
    while not _workers_of(proc.pid) and time.time() < deadline:
        time.sleep(0.05)
    workers = _workers_of(proc.pid)
    assert workers, "no worker process started"
    time.sleep(4)  # past its imports and into its run
    assert proc.poll() is None
    return proc, workers


def _leftovers(tmp_path) -> list[str]:
    return [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("twoobserve")]


def test_a_killed_worker_stops_the_run_at_once_with_its_name(tmp_path):
    out = tmp_path / "out"
    proc, workers = _start_and_wait_for_a_worker(tmp_path, "--out", str(out))
    os.kill(workers[0], signal.SIGKILL)
    killed = time.time()
    _, err = proc.communicate(timeout=30)
    assert time.time() - killed < 10
    assert proc.returncode not in (0, None)
    assert "worker 2/2" in err and "killed by signal SIGKILL" in err, err
    assert not out.exists() and _leftovers(tmp_path) == []


def test_a_sigkilled_parent_takes_its_workers_with_it(tmp_path):
    out = tmp_path / "out"
    proc, workers = _start_and_wait_for_a_worker(tmp_path, "--checkpoint-every", "2",
                                                 "--out", str(out))
    proc.kill()
    proc.wait()
    deadline = time.time() + 10
    while not all(_gone(pid) for pid in workers) and time.time() < deadline:
        time.sleep(0.05)
    assert all(_gone(pid) for pid in workers), "a worker outlived its killed parent"
    # The killed run's directory is left (SIGKILL cannot be caught); the next run removes it.
    assert _leftovers(tmp_path)
    done = subprocess.run([sys.executable, "-m", "twoobserve_jax", "run", "--map", "isr",
                           "--learner", "il", "--seeds", "2", "--episodes", "5", "--workers",
                           "2", "--quiet", "--no-cache", "--out", str(tmp_path / "next")],
                          capture_output=True, text=True, env=_environment(tmp_path), timeout=300)
    assert done.returncode == 0, done.stderr
    assert _leftovers(tmp_path) == []


SCRIPT = """
from twoobserve_jax.api import run_experiment
result = run_experiment("tunnel_to_goal", "il", seeds=4, episodes=20, workers=2)
print("STEPS", int(result.metrics["steps"].sum()), len(result.programs))
"""


def test_a_script_without_a_main_guard_can_use_workers(tmp_path):
    script = tmp_path / "unguarded.py"
    script.write_text(SCRIPT)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300, env=_environment(tmp_path))
    assert done.returncode == 0, done.stderr[-3000:]
    from twoobserve_jax.api import run_experiment
    alone = run_experiment("tunnel_to_goal", "il", seeds=4, episodes=20)
    assert done.stdout.split() == ["STEPS", str(int(alone.metrics["steps"].sum())), "2"]
    assert _leftovers(tmp_path) == []


