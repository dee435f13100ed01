"""Greedy evaluation: epsilon 0, nothing learns, its own random stream, and the step cap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twoobserve_jax.api import run_experiment
from twoobserve_jax.engine.evaluation import EVALUATION_NAMES, make_evaluation
from twoobserve_jax.learners import make_learner
from twoobserve_jax.learners.qlearning import CachedQ
from twoobserve_jax.learners.single_agent import prior_q
from twoobserve_jax.options import EVAL_STEP_CAP, ConfigError
from twoobserve_jax.world.mapfile import parse_map
from twoobserve_jax.world.tables import EnvTables, build_tables

from helpers import hparams

APART = """\
+---+---+---+---+
| 1   .   .   a |
+---+---+---+---+
| b   .   .   2 |
+---+---+---+---+
"""


def _evaluate(q, episodes=4):
    """The il evaluation of Q tables q [n, F, 4] for two lanes (seeds 0 and 1)."""
    grid = parse_map(APART, "apart")
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    with jax.enable_x64(True):
        learner = make_learner("il", tables, dtype="float64")
        q = jnp.broadcast_to(jnp.asarray(q, jnp.float64), (2, *q.shape))
        state = CachedQ(q=q, rows=jnp.zeros((2, 2, 4)), start_rows=jnp.zeros((2, 2, 4)))
        evaluate = jax.jit(make_evaluation(learner, tables, episodes))
        rows = np.asarray(evaluate(state, hparams(2, dtype="float64"),
                                   jnp.asarray([0, 1], jnp.uint32)))
    return dict(zip(EVALUATION_NAMES, np.moveaxis(rows[..., :4], -1, 0))), rows[..., 4:]


def test_a_greedy_policy_takes_its_shortest_path_every_episode():
    grid = parse_map(APART, "apart")
    evaluation, own = _evaluate(prior_q(build_tables(grid), 0.9))
    # epsilon is 0.1 in the hyperparameters; the evaluation never explores.
    assert (evaluation["steps"] == 3).all() and (own == 3).all()
    assert (evaluation["arrived"] == 1).all() and (evaluation["collisions"] == 0).all()


def test_the_cap_holds_on_a_policy_that_loops():
    q = np.zeros((2, 6, 4))
    q[0, :, 0] = 1.0  # agent 1 walks north into the outer wall for ever
    q[1, :, 2] = 1.0  # agent 2 south
    evaluation, own = _evaluate(q)
    assert (evaluation["steps"] == EVAL_STEP_CAP).all() and (own == EVAL_STEP_CAP).all()
    assert (evaluation["arrived"] == 0).all()


# 2observe's GLA samples, cq's detection (loc's evaluation: tests/test_sparse_routes.py)
@pytest.mark.parametrize("learner", ["2observe", "cq"])
def test_evaluation_changes_no_table_and_no_training_metric(learner):
    kwargs = dict(seeds=3, episodes=60, save_tables=True)
    with_evaluation = run_experiment("tunnel_to_goal", learner, evaluation_episodes=6, **kwargs)
    without = run_experiment("tunnel_to_goal", learner, evaluation_episodes=0, **kwargs)
    assert without.evaluation is None
    for name in with_evaluation.metrics:
        assert np.array_equal(with_evaluation.metrics[name], without.metrics[name]), name
    for name in with_evaluation.learned:
        assert np.array_equal(with_evaluation.learned[name], without.learned[name]), name
    greedy = with_evaluation.evaluation
    assert greedy["steps"].shape == (1, 3, 6) and greedy["own_steps"].shape == (1, 3, 6, 2)
    assert (greedy["own_steps"].max(-1) == greedy["steps"]).all()
    assert ((greedy["arrived"] == 1) == (greedy["steps"] < EVAL_STEP_CAP)).all()
    if learner == "2observe":  # episode e's words depend on the lane's seed and e alone
        shorter = run_experiment("tunnel_to_goal", learner, evaluation_episodes=3, **kwargs)
        for name, value in shorter.evaluation.items():
            assert np.array_equal(value, greedy[name][:, :, :3]), name


def test_bad_evaluation_counts_are_refused():
    for bad in (-1, 2.5, 10 ** 6):
        with pytest.raises(ConfigError, match="evaluation_episodes="):
            run_experiment("tunnel_to_goal", "il", seeds=1, episodes=1, evaluation_episodes=bad)
