"""User feature maps through the Python API: any (tables, own, other) -> [dim] function."""

import json

import jax.numpy as jnp
import numpy as np

from twoobserve_jax.api import run_experiment
from twoobserve_jax.files.results import save_result
from twoobserve_jax.learners.features import FeatureMap


def near(tables, own, other):
    """Is the other agent within two cells (where collisions are possible)? And a bias."""
    return jnp.stack([(tables.distance[own, other] <= 2).astype(jnp.float32), jnp.float32(1.0)])


def test_a_user_feature_map_runs_and_learns(tmp_path):
    features = FeatureMap("near", near, 2)
    result = run_experiment("tunnel_to_goal", "2observe", seeds=3, episodes=400,
                            params={"features": features}, save_tables=True, max_steps=20_000)
    assert result.learned["u"].shape == (1, 3, 2, 2, 2)
    steps = result.metrics["steps"][0]
    assert steps[:, -100:].mean() < 0.25 * steps[:, :10].mean()
    assert steps[:, -100:].mean() < 15  # joint optimum 11, plus epsilon's detours
    assert result.metrics["collisions"][0][:, -100:].mean() < 0.05
    path = save_result(result, tmp_path / "out")
    config = json.loads((path / "config.json").read_text())
    assert config["points"][0]["features"] == "near"
    # The GLA learned to coordinate when near and not when far.
    from twoobserve_jax.learners import gla
    u = result.learned["u"][0]
    p_near = np.mean([float(gla.probabilities(jnp.asarray(u[s, a]), jnp.asarray([1.0, 1.0]))[1])
                      for s in range(3) for a in range(2)])
    assert p_near > 0.9
