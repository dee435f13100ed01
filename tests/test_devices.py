"""Lanes split over (forced) host devices equal the one-device run bit for bit."""

import os
import subprocess
import sys

SCRIPT = """
import sys
import numpy as np
import jax
from twoobserve_jax.api import run_experiment
assert len(jax.devices()) == 4, jax.devices()
# 9 lanes on 2 devices (one padding lane); 1 lane on 4 (padding spans three devices).
for kwargs, devices in [(dict(seeds=3, grid={"alpha": [0.05, 0.2, 0.5]}), 2),
                        (dict(seeds=[5]), "auto")]:
    one = run_experiment("isr", "2observe", episodes=40, save_tables=True, devices=1, **kwargs)
    many = run_experiment("isr", "2observe", episodes=40, save_tables=True, devices=devices,
                          **kwargs)
    for name in one.metrics:
        assert np.array_equal(one.metrics[name], many.metrics[name]), name
    for name in one.final_state:
        assert np.array_equal(one.final_state[name], many.final_state[name]), name
    assert one.useful_steps == many.useful_steps
print("EQUAL", one.useful_steps)
"""


def test_host_devices_equal_one(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
           "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "EQUAL" in proc.stdout
