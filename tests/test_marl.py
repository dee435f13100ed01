"""The maps as JaxMARL and PettingZoo environments (the deep learners: test_deep.py).

JaxMARL's base-API checks (spaces, ``contains`` on reset and step observations, the 5-tuple of
agent dicts, ``"__all__"``) and its LogWrapper; the same trajectories as the engine's step and
as the rules written out in plain Python, for 2, 3 and 4 agents; PettingZoo's parallel API and
seed tests on every bundled map; bad input; IPPO's once-hanging program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_n_agents import reference_step

from twoobserve_jax.world import env as world_env
from twoobserve_jax.world.gridmap import BUNDLED_MAPS

pytest.importorskip("jaxmarl")
from jaxmarl.environments.spaces import Box, Discrete  # noqa: E402
from jaxmarl.wrappers.baselines import LogWrapper  # noqa: E402

from twoobserve_jax.marl.jaxmarl_env import GridworldEnv  # noqa: E402
from twoobserve_jax.marl.observations import OBSERVATIONS  # noqa: E402
from twoobserve_jax.marl.pettingzoo_env import GridworldParallelEnv  # noqa: E402


@pytest.mark.parametrize("name", BUNDLED_MAPS)
def test_the_base_api_on_every_map(name):
    key = jax.random.PRNGKey(0)
    for observation in OBSERVATIONS if name in ("isr", "four_robot") else ("own",):
        env = GridworldEnv(name, observation, max_steps=5)
        assert env.num_agents == len(env.agents) and env.agents[0] == "agent_0"
        obs, state = env.reset(key)
        for agent in env.agents:
            assert isinstance(env.observation_space(agent), Box)
            assert isinstance(env.action_space(agent), Discrete)
            assert env.observation_space(agent).contains(obs[agent])
        for t in range(6):  # past the cap: the auto-reset
            key, *keys = jax.random.split(key, env.num_agents + 1)
            actions = {a: env.action_space(a).sample(k) for a, k in zip(env.agents, keys)}
            out = env.step(key, state, actions)
            assert len(out) == 5
            obs, state, rewards, dones, infos = out
            assert set(obs) == set(rewards) == set(env.agents)
            assert set(dones) == {*env.agents, "__all__"} and isinstance(infos, dict)
            for agent in env.agents:
                assert env.observation_space(agent).contains(obs[agent])
                assert rewards[agent].shape == () and dones[agent].dtype == bool
            if t == 4:
                assert bool(dones["__all__"]) and bool(infos["truncated"].all()) \
                    or not state.active.any()
        avail = env.get_avail_actions(state)
        assert all(avail[a].shape == (4,) for a in env.agents)
        assert env.world_state(state).shape == (env.num_agents * (env.grid.n_free + 1),)


def test_the_log_wrapper_runs_and_it_jits_and_vmaps():
    env = LogWrapper(GridworldEnv("tunnel_to_goal", "sight", max_steps=50))
    keys = jax.random.split(jax.random.PRNGKey(1), 512)
    obs, state = jax.vmap(env.reset)(keys)
    step = jax.jit(jax.vmap(env.step))
    for t in range(60):
        actions = {a: jax.random.randint(jax.random.fold_in(keys[0], t * 2 + k), (512,), 0, 4)
                   for k, a in enumerate(env.agents)}
        obs, state, rewards, dones, infos = step(keys, state, actions)
    assert obs["agent_0"].shape == (512, env.observation_space("agent_0").shape[0])
    assert (np.asarray(infos["returned_episode_lengths"]) > 0).all()  # every lane ended once


@pytest.mark.parametrize("name", BUNDLED_MAPS)
def test_the_same_trajectory_as_the_engine_and_the_rules(name):
    """Random joint actions for 300 steps (no reset): positions, rewards, collisions and done
    equal the engine's step and the plain-Python rules."""
    env = GridworldEnv(name, "own", max_steps=10_000)
    tables = env.tables
    numpy_tables = jax.tree.map(np.asarray, tables)
    rng = np.random.default_rng(len(name))
    _, state = env.reset(jax.random.PRNGKey(0))
    engine = world_env.reset(tables)
    step_env = jax.jit(env.step_env)
    engine_step = jax.jit(world_env.step)
    pos, active = list(np.asarray(engine.pos)), list(np.asarray(engine.active))
    for _ in range(300):
        joint = rng.integers(0, 4, env.num_agents).astype(np.int32)
        _, state, rewards, dones, infos = step_env(jax.random.PRNGKey(0), state,
                                                   dict(zip(env.agents, joint)))
        engine, result = engine_step(tables, engine, jnp.asarray(joint))
        prop, reward, collisions, _ = reference_step(numpy_tables, pos, active, list(joint))
        active = [a and not r for a, r in zip(active, np.asarray(result.reached))]
        pos = prop
        np.testing.assert_array_equal(np.asarray(state.pos), np.asarray(engine.pos))
        np.testing.assert_array_equal(np.asarray(state.pos), pos)
        assert [float(rewards[a]) for a in env.agents] == list(np.asarray(result.reward)) \
            == [float(r) for r in reward]
        assert int(infos["collisions"][0]) == int(result.collisions) == collisions
        assert bool(dones["__all__"]) == bool(result.done)
        assert [bool(dones[a]) for a in env.agents] == list(~np.asarray(engine.active))


@pytest.mark.parametrize("name", BUNDLED_MAPS)
def test_pettingzoo_parallel_api_and_seed_tests(name):
    from pettingzoo.test import parallel_api_test, parallel_seed_test

    parallel_api_test(GridworldParallelEnv(name, "sight", max_steps=30), num_cycles=60)
    parallel_seed_test(lambda: GridworldParallelEnv(name, "own", max_steps=30), num_cycles=30)


def test_supersuit_vector_envs_need_black_death_once_agents_arrive():
    """SuperSuit's vector wrappers need every agent every step; an agent that arrives leaves
    ``env.agents``, so they refuse the env until ``black_death_v3`` keeps it (zeros)."""
    supersuit = pytest.importorskip("supersuit")

    def arrivals(env) -> int:
        vector = supersuit.concat_vec_envs_v1(supersuit.pettingzoo_env_to_vec_env_v1(env), 1,
                                              num_cpus=0, base_class="gymnasium")
        vector.reset(seed=0)
        rng, arrived = np.random.default_rng(0), 0
        for _ in range(3000):
            arrived += int(vector.step(rng.integers(0, 4, vector.num_envs))[2].sum())
        return arrived

    with pytest.raises(AssertionError, match="black_death"):
        arrivals(GridworldParallelEnv("two_robot", "own", max_steps=300))
    assert arrivals(supersuit.black_death_v3(GridworldParallelEnv("two_robot", "own",
                                                                  max_steps=300))) > 0


def test_render_modes_and_the_state():
    env = GridworldParallelEnv("isr", "own", max_steps=50, render_mode="ansi")
    with pytest.raises(RuntimeError, match=r"call reset\(\) before state\(\)"):
        env.state()
    with pytest.raises(KeyError, match="agent 'agent_7': this map's agents are agent_0, agent_1"):
        env.observation_space("agent_7")
    env.reset(seed=0)
    assert env.state_space.contains(env.state())
    grid = env.env.grid
    moves = [next(a for a in range(4) if not grid.move(cell, a)[1]) for cell in grid.starts]
    env.step(dict(zip(env.agents, moves)))  # each agent one cell away from its start
    where = env.where()
    text = env.render().splitlines()
    for k, (r, c) in enumerate(where):
        row = text[2 * r + 1]
        assert str(k + 1) in row[4 * c + 1:4 * c + 4]  # the digit where the agent is now
        assert where[k] != grid.starts[k]
    for k, (r, c) in enumerate(grid.starts):
        assert str(k + 1) not in text[2 * r + 1][4 * c + 1:4 * c + 4]
    picture = GridworldParallelEnv("isr", render_mode="rgb_array")
    picture.reset()
    image = picture.render()
    assert image.dtype == np.uint8 and image.shape == (grid.height * 32 + 1, grid.width * 32 + 1,
                                                       3)
    r, c = grid.starts[0]
    assert (image[r * 32 + 16, c * 32 + 16] != 255).any()  # agent 1's disc at its start
    with pytest.raises(ValueError, match="render_mode='video'"):
        GridworldParallelEnv("isr", render_mode="video")


def test_bad_input_is_refused_by_name():
    with pytest.raises(ValueError, match="observation='pixels': use one of own, sight, joint"):
        GridworldEnv("isr", "pixels")
    for cap in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="max_steps"):
            GridworldEnv("isr", max_steps=cap)
    env = GridworldEnv("isr")
    key = jax.random.PRNGKey(0)
    _, state = env.reset(key)
    with pytest.raises(ValueError, match=r"actions\['agent_0'\] = 4: use 0..3"):
        env.step(key, state, {"agent_0": 4, "agent_1": 0})
    with pytest.raises(ValueError, match="one for each of agent_0, agent_1"):
        env.step(key, state, {"agent_0": 1})
    with pytest.raises(ValueError, match="one integer action"):  # at trace time, in a jit
        jax.jit(env.step)(key, state, {"agent_0": jnp.zeros(2, jnp.int32), "agent_1": 0})
    zoo = GridworldParallelEnv("isr")
    zoo.reset(seed=0)
    for bad, message in (({"agent_0": -1, "agent_1": 0}, "use 0..3"),
                         ({"agent_0": 1.0, "agent_1": 0}, "one integer"),
                         ({"agent_1": 0}, "each live agent")):
        with pytest.raises(ValueError, match=message):
            zoo.step(bad)


def test_the_orthogonal_initializer_without_lapack():
    from twoobserve_jax.marl.orthogonal import orthogonal, orthonormal_columns

    key = jax.random.PRNGKey(5)
    for shape in ((88, 64), (64, 64), (64, 4), (4, 64), (64, 1)):
        w = np.asarray(orthogonal(2.0)(key, shape), np.float64)
        gram = w.T @ w if shape[0] >= shape[1] else w @ w.T
        np.testing.assert_allclose(gram, 4.0 * np.eye(min(shape)), atol=2e-5)
    a = jax.random.normal(key, (30, 12))
    q = orthonormal_columns(a)
    r = np.asarray(q.T @ a)  # A = Q R: R upper triangular with a positive diagonal (Haar)
    np.testing.assert_allclose(np.tril(r, -1), 0.0, atol=2e-5)
    assert (np.diag(r) > 0).all()


HANG_RUN = """
import jax
from twoobserve_jax.marl.ippo import configure, make_train
config = configure({"ENV_NAME": "isr", "ENV_KWARGS": {"observation": "joint"},
                    "TOTAL_TIMESTEPS": 128, "NUM_ENVS": 8, "NUM_STEPS": 16})
train = jax.jit(jax.vmap(make_train(config)))
keys = jax.random.split(jax.random.PRNGKey(0), 10)
assert "lapack" not in train.lower(keys).as_text()
for call in range(3):
    jax.block_until_ready(train(jax.random.split(jax.random.PRNGKey(call), 10)))
print("done")
"""


def test_the_once_hanging_training_program_never_hangs():
    """isr, joint observation, 10 seeds vmapped: with flax's orthogonal initializer, the
    batched LAPACK QR of the seeds' initialisation hung XLA:CPU's thread pool (docs/marl.md).
    Here it holds no LAPACK call, and three executions finish (a vmapped initialisation with
    flax's initializer hung in the first three on a 2-core machine)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", HANG_RUN], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0 and done.stdout.strip().endswith("done"), done.stderr[-2000:]


def test_the_human_render_mode_draws_in_a_window():
    import matplotlib

    matplotlib.use("Agg")  # no screen here: the window is drawn off screen
    env = GridworldParallelEnv("isr", render_mode="human")
    env.reset()
    assert env.render() is None and env._window is not None
    env.step({"agent_0": 2, "agent_1": 0})
    env.render()
    env.close()
    assert env._window is None
