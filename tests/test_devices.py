"""Lanes split over two (forced) host devices equal the one-device run bit for bit."""

import os
import subprocess
import sys

SCRIPT = """
import sys
import numpy as np
import jax
from twoobserve_jax.api import run_experiment
assert len(jax.devices()) == 2, jax.devices()
kwargs = dict(seeds=3, episodes=40, grid={"alpha": [0.05, 0.2, 0.5]}, save_tables=True)
one = run_experiment("isr", "2observe", devices=1, **kwargs)
two = run_experiment("isr", "2observe", devices="auto", **kwargs)
for name in one.metrics:
    assert np.array_equal(one.metrics[name], two.metrics[name]), name
for name in one.final_state:
    assert np.array_equal(one.final_state[name], two.final_state[name]), name
assert one.useful_steps == two.useful_steps
print("EQUAL", one.useful_steps)
"""


def test_two_host_devices_equal_one(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "EQUAL" in proc.stdout
