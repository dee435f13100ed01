"""Two local processes joined by jax.distributed on a loopback coordinator give the same result
as one process."""

import os
import socket
import subprocess
import sys

import numpy as np

from twoobserve_jax.cli import main
from twoobserve_jax.results import load_result

RUN = ["run", "--map", "tunnel_to_goal", "--learner", "2observe", "--seeds", "3", "--episodes",
       "30", "--grid", "alpha=0.05,0.2", "--quiet", "--no-cache"]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_two_processes_equal_one(tmp_path):
    assert main([*RUN, "--out", str(tmp_path / "one")]) == 0
    coordinator = f"127.0.0.1:{free_port()}"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)
    procs = [subprocess.Popen([sys.executable, "-m", "twoobserve_jax", *RUN, "--coordinator",
                               coordinator, "--num-processes", "2", "--process-id", str(i),
                               "--out", str(tmp_path / "two")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for i in range(2)]
    outputs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outputs):
        assert p.returncode == 0, err[-3000:]
    one, _ = load_result(tmp_path / "one")
    two, config = load_result(tmp_path / "two")
    for name in one:
        assert np.array_equal(one[name], two[name]), name
    assert sum(p["lanes"] for p in config["programs"]) == 6
    assert len(config["versions"]["devices"]) == 2
