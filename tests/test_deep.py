"""The deep learners (twoobserve_jax.marl: IPPO, MAPPO, IQL, VDN, QMIX): each learns on
tunnel_to_goal, their configs are JaxMARL's, and their evaluation is the tabular one."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl")
pytest.importorskip("flashbax")

from twoobserve_jax.marl import learners  # noqa: E402
from twoobserve_jax.marl.config import BOOKKEEPING  # noqa: E402
from twoobserve_jax.marl.evaluation import make_evaluate  # noqa: E402

# Short budgets that learn on tunnel_to_goal with the sight observation, on a fixed key.
SHORT = {"ENV_NAME": "tunnel_to_goal", "ENV_KWARGS": {"observation": "sight", "max_steps": 100},
         "NUM_ENVS": 8, "TEST_INTERVAL": 0.5}
BUDGETS = {"ippo": {"TOTAL_TIMESTEPS": 50_000, "NUM_STEPS": 64},
           "mappo": {"TOTAL_TIMESTEPS": 50_000, "NUM_STEPS": 64},
           "iql": {"TOTAL_TIMESTEPS": 100_000, "NUM_STEPS": 16, "EPS_DECAY": 0.5,
                   "LEARNING_STARTS": 5000},
           "vdn": {"TOTAL_TIMESTEPS": 100_000, "NUM_STEPS": 16, "EPS_DECAY": 0.5,
                   "LEARNING_STARTS": 5000},
           "qmix": {"TOTAL_TIMESTEPS": 100_000, "NUM_STEPS": 16, "EPS_DECAY": 0.5,
                    "LEARNING_STARTS": 5000}}

LEARN = """
import json, sys, jax, numpy as np
from twoobserve_jax.marl import learners
short, budgets = json.loads(sys.argv[1]), json.loads(sys.argv[2])
out = {}
for name, budget in budgets.items():
    result = jax.jit(learners.learner(name).make_train({**short, **budget}))(
        jax.random.PRNGKey(0))
    metrics = jax.tree.map(np.asarray, result["metrics"])
    out[name] = {"greedy_return": metrics["evaluation"]["greedy"]["return"][:, 0].tolist(),
                 "sampled_steps": metrics["evaluation"]["sampled"]["steps"].mean(-1).tolist(),
                 "returns": metrics["returns"].tolist(),
                 "eval_timesteps": metrics["eval_timesteps"].tolist()}
print(json.dumps(out))
"""


def test_every_deep_learner_improves_on_tunnel_to_goal():
    """All five on a fixed key, in one process of their own with a time limit (a program
    that hangs fails the test instead of hanging CI): the greedy evaluation's return rises
    from the untrained policy's, which bumps into a wall at every step."""
    done = subprocess.run([sys.executable, "-c", LEARN, json.dumps(SHORT), json.dumps(BUDGETS)],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    for name, curve in out.items():
        first, *_, last = curve["greedy_return"]
        assert last > first + 100, (name, curve["greedy_return"])
        assert len(curve["eval_timesteps"]) == 3 and curve["eval_timesteps"][0] == 0
        returns = np.asarray(curve["returns"])
        ended = returns[returns != 0]  # rollouts in which an episode ended
        assert ended[-5:].mean() > ended[:5].mean(), (name, ended[:5], ended[-5:])


# JaxMARL's vdn_ff_mpe.yaml and ippo_ff_mpe.yaml, as their scripts read them.
JAXMARL_VDN = {"TOTAL_TIMESTEPS": 1e7, "NUM_ENVS": 32, "NUM_STEPS": 16, "BUFFER_SIZE": 1e5,
               "BUFFER_BATCH_SIZE": 32, "HIDDEN_SIZE": 64, "NUM_LAYERS": 2, "EPS_START": 1.0,
               "EPS_FINISH": 0.05, "EPS_DECAY": 0.1, "MAX_GRAD_NORM": 25,
               "TARGET_UPDATE_INTERVAL": 200, "TAU": 1.0, "NUM_EPOCHS": 1, "LR": 0.005,
               "LEARNING_STARTS": 10000, "LR_LINEAR_DECAY": True, "GAMMA": 0.9,
               "ENV_NAME": "isr", "ENV_KWARGS": {}, "TEST_DURING_TRAINING": True,
               "TEST_INTERVAL": 0.05, "TEST_NUM_STEPS": 30, "TEST_NUM_ENVS": 512,
               "ALG_NAME": "vdn_ff", "SEED": 0, "NUM_SEEDS": 2, "WANDB_MODE": "disabled",
               "ENTITY": "", "PROJECT": ""}
JAXMARL_IPPO = {"LR": 2.5e-4, "NUM_ENVS": 16, "NUM_STEPS": 128, "TOTAL_TIMESTEPS": 5e6,
                "UPDATE_EPOCHS": 4, "NUM_MINIBATCHES": 4, "GAMMA": 0.99, "GAE_LAMBDA": 0.95,
                "CLIP_EPS": 0.2, "ENT_COEF": 0.01, "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5,
                "ACTIVATION": "tanh", "ENV_NAME": "two_robot",
                "ENV_KWARGS": {"observation": "sight"}, "ANNEAL_LR": True, "SEED": 30,
                "NUM_SEEDS": 1, "ENTITY": "", "PROJECT": "", "WANDB_MODE": "disabled"}


def test_jaxmarl_configs_are_accepted_and_unknown_keys_refused_by_name():
    vdn = learners.learner("vdn").configure(JAXMARL_VDN)
    assert vdn["BUFFER_SIZE"] == 100_000 and vdn["TOTAL_TIMESTEPS"] == 10_000_000
    assert vdn["NUM_UPDATES"] == 10_000_000 // (32 * 16) and not set(vdn) & BOOKKEEPING
    assert vdn["ENV_KWARGS"] == {"observation": "own", "max_steps": 200}
    ippo = learners.learner("ippo").configure(JAXMARL_IPPO)
    assert ippo["ENV_KWARGS"]["observation"] == "sight" and ippo["ACTIVATION"] == "tanh"
    for name in learners.LEARNERS:
        module = learners.learner(name)
        with pytest.raises(ValueError, match=f"{module.NAME} config: unknown key\\(s\\) "
                                             "LEARNING_RATE"):
            module.make_train({"LEARNING_RATE": 1e-3, "SEED": 1})
        with pytest.raises(ValueError, match="less than one rollout"):
            module.make_train({"TOTAL_TIMESTEPS": 10})
        with pytest.raises(ValueError, match=r"ENV_KWARGS \['view'\]: the environment's options "
                                             "are observation, max_steps"):
            module.configure({"ENV_KWARGS": {"view": 3}})
        with pytest.raises(ValueError, match="NUM_ENVS=0: use a whole number >= 1"):
            module.configure({"NUM_ENVS": 0})
    with pytest.raises(ValueError, match="IQL config: .*radar"):
        learners.learner("iql").configure({"ENV_KWARGS": {"observation": "radar"}})
    with pytest.raises(ValueError, match="EPS_FINISH=1.5: use a number in"):
        learners.learner("qmix").configure({"EPS_FINISH": 1.5})
    with pytest.raises(ValueError, match="ACTIVATION='gelu': use tanh or relu"):
        learners.learner("mappo").configure({"ACTIVATION": "gelu"})
    with pytest.raises(ValueError, match="NUM_MINIBATCHES=3 does not divide a rollout's "
                                         r"4096 samples \(2 agents x NUM_ENVS 16 x NUM_STEPS"):
        learners.learner("ippo").configure({"NUM_MINIBATCHES": 3})
    with pytest.raises(ValueError, match="deep learner 'dqn': use one of ippo, mappo, iql, "
                                         "vdn, qmix"):
        learners.learner("dqn")
    from twoobserve_jax.cli.deep import DEEP_LEARNERS, OBSERVATIONS
    from twoobserve_jax.marl.observations import OBSERVATIONS as KNOWN

    assert DEEP_LEARNERS == tuple(learners.LEARNERS) and set(OBSERVATIONS) == set(KNOWN)
    act, init = learners.learner("qmix").policy({})
    params = init(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="evaluate: params need a leading seeds axis"):
        learners.evaluate("qmix", {}, params)
    seeds = jax.tree.map(lambda leaf: leaf[None], params)
    assert learners.evaluate("qmix", {}, seeds, episodes=2, cap=5)["sampled"]["steps"].shape \
        == (1, 2)


OPEN = """\
+---+---+---+---+---+
| 1   .   .   .   b |
+   +   +   +   +   +
| .   .   .   .   . |
+   +   +   +   +   +
| 2   .   .   .   a |
+---+---+---+---+---+
"""


def test_deep_greedy_evaluation_follows_the_tabular_rules(tmp_path):
    """A hand-made policy (a table of moves per agent and cell, read off the one-hot `own`
    observation) evaluated by marl.evaluation and by the tabular engine's evaluation of il
    with the same table as its Q values: the same steps, own steps, collisions and arrival,
    on policies that arrive, collide and loop to the cap."""
    from twoobserve_jax.engine.evaluation import EVALUATION_NAMES, make_evaluation
    from twoobserve_jax.learners import make_learner
    from twoobserve_jax.learners.qlearning import CachedQ
    from twoobserve_jax.learners.single_agent import prior_q
    from twoobserve_jax.world.mapfile import load_map
    from twoobserve_jax.world.tables import EnvTables, build_tables

    from helpers import hparams

    (tmp_path / "open.txt").write_text(OPEN)
    grid = load_map(str(tmp_path / "open.txt"))
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    config = learners.learner("iql").configure({"ENV_NAME": str(tmp_path / "open.txt")})
    n, cells = grid.n_agents, grid.n_free
    noise = np.random.default_rng(3).normal(size=(40, n, cells, 4))
    scales = np.linspace(0.05, 2.0, len(noise))[:, None, None, None]
    qs = np.broadcast_to(np.asarray(prior_q(build_tables(grid), 0.9)), noise.shape).copy()
    qs += scales * noise  # shortest paths, less and less so

    def act(q, obs, key, greedy):  # obs [n, F]: the agents' one-hot cells (zeros: arrived)
        return jnp.argmax(jnp.einsum("nf,nfa->na", obs, q), -1)

    deep = jax.jit(jax.vmap(make_evaluate(config, act, episodes=1)))(
        jnp.asarray(qs, jnp.float32), jax.random.split(jax.random.PRNGKey(0), len(qs)))
    with jax.enable_x64(True):
        learner = make_learner("il", tables, dtype="float64")
        q = jnp.asarray(qs, jnp.float64)
        state = CachedQ(q=q, rows=jnp.zeros((len(qs), n, 4)),
                        start_rows=jnp.zeros((len(qs), n, 4)))
        rows = np.asarray(jax.jit(make_evaluation(learner, tables, 1))(
            state, hparams(len(qs), dtype="float64"), jnp.arange(len(qs), dtype=jnp.uint32)))
    tabular = dict(zip(EVALUATION_NAMES, np.moveaxis(rows[:, 0, :4], -1, 0)))
    greedy = jax.tree.map(lambda v: np.asarray(v)[:, 0], deep["greedy"])
    np.testing.assert_array_equal(greedy["steps"], tabular["steps"])
    np.testing.assert_array_equal(greedy["own_steps"], rows[:, 0, 4:])
    np.testing.assert_array_equal(greedy["collisions"], tabular["collisions"])
    np.testing.assert_array_equal(greedy["arrived"], tabular["arrived"] == 1)
    assert 0 < greedy["arrived"].sum() < len(qs) and greedy["collisions"].max() > 0
