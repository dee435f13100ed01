"""The calling conventions of JaxMARL's baseline scripts, reproduced with this project's own
code on GridworldEnv: feed-forward IPPO's (``baselines/IPPO/ippo_ff_mpe.py``), MAPPO's world
state (``baselines/MAPPO/mappo_rnn_mpe.py``) and the Q-learning family's ``CTRolloutManager``
(``baselines/QLearning/iql_rnn.py``, ``vdn_ff.py``, ``qmix_rnn.py``). Each runs a few
rollouts in a jitted scan, as those scripts do; bad actions are still refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl")
from jaxmarl.wrappers.baselines import (  # noqa: E402
    CTRolloutManager, LogWrapper, MPELogWrapper)

from twoobserve_jax.marl.jaxmarl_env import GridworldEnv  # noqa: E402
from twoobserve_jax.marl.wrappers import WorldStateWrapper  # noqa: E402

ENVS, STEPS, ROLLOUTS = 8, 16, 3


def stacked(values: dict, agents) -> jnp.ndarray:
    """{agent: [E, ...]} -> [n E, ...], agent-major: how those scripts batch the actors."""
    return jnp.stack([values[a] for a in agents]).reshape((len(agents) * ENVS, -1))


def per_agent(actions: jnp.ndarray, agents) -> dict:
    """[n E] -> {agent: [E, 1]}: the scripts' ``unbatchify``, which keeps a trailing axis."""
    values = actions.reshape((len(agents), ENVS, -1))
    return {a: values[k] for k, a in enumerate(agents)}


def rollouts(env, step_fn, init_state, obs):
    """ROLLOUTS scans of STEPS random steps over ENVS vmapped environments."""
    def one_step(carry, key):
        state, obs = carry
        act_key, step_key = jax.random.split(key)
        actions = jax.random.randint(act_key, (env.num_agents * ENVS,), 0, 4)
        obs, state, reward, done, info = step_fn(jax.random.split(step_key, ENVS), state,
                                                 per_agent(actions, env.agents))
        return (state, obs), (obs, reward, done, info)

    def rollout(carry, key):
        return jax.lax.scan(one_step, carry, jax.random.split(key, STEPS))

    keys = jax.random.split(jax.random.PRNGKey(3), ROLLOUTS)
    return jax.jit(lambda c, k: jax.lax.scan(rollout, c, k))((init_state, obs), keys)


def test_feed_forward_ippo_actions_of_shape_one_and_its_info_reshape():
    env = MPELogWrapper(GridworldEnv("tunnel_to_goal", "sight", max_steps=20))
    obs, state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), ENVS))
    _, (obs, reward, done, info) = rollouts(env, jax.vmap(env.step), state, obs)
    n_actors = env.num_agents * ENVS
    # every info leaf has one value per actor, as the script's reshape needs
    for leaf in jax.tree.leaves(info):
        assert leaf.shape[2:] == (ENVS, env.num_agents)
        assert leaf[0, 0].reshape((n_actors,)).shape == (n_actors,)
    assert stacked(jax.tree.map(lambda v: v[0, 0], done), env.agents).shape == (n_actors, 1)
    assert stacked(jax.tree.map(lambda v: v[0, 0], obs), env.agents).shape[0] == n_actors
    assert np.asarray(info["returned_episode"]).any()  # 48 steps: every env ended at 20


def test_mappo_world_state_through_the_wrapper():
    base = GridworldEnv("four_robot", "own", max_steps=10)
    env = MPELogWrapper(WorldStateWrapper(base))
    obs, state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), ENVS))
    assert obs["world_state"].shape == (ENVS, env.num_agents, env.world_state_size())
    (state, last), (obs, _, done, _) = rollouts(env, jax.vmap(env.step), state, obs)
    world = last["world_state"].swapaxes(0, 1).reshape((env.num_agents * ENVS, -1))
    assert world.shape == (env.num_agents * ENVS, env.world_state_size())
    # each row is the environment's own global state, after any auto-reset
    expected = jax.vmap(base.world_state)(state.env_state)
    np.testing.assert_array_equal(np.asarray(last["world_state"][:, 2]), np.asarray(expected))
    assert jnp.tile(done["__all__"][0, 0], env.num_agents).shape == (env.num_agents * ENVS,)


def test_ct_rollout_manager_batches_the_environment_under_a_log_wrapper():
    env = LogWrapper(GridworldEnv("isr", "sight", max_steps=10))
    wrapped = CTRolloutManager(env, batch_size=ENVS)
    assert wrapped.max_action_space == 4
    assert wrapped.obs_size == env.observation_space(env.agents[0]).shape[0] + env.num_agents
    obs, state = wrapped.batch_reset(jax.random.PRNGKey(2))
    assert obs["__all__"].shape == (ENVS, env.num_agents * (wrapped.obs_size - env.num_agents))

    def one_step(carry, key):
        state, _ = carry
        sample_key, step_key = jax.random.split(key)
        keys = jax.random.split(sample_key, env.num_agents)
        actions = {a: wrapped.batch_sample(keys[k], a) for k, a in enumerate(env.agents)}
        valid = wrapped.get_valid_actions(state.env_state)
        obs, state, rewards, dones, infos = wrapped.batch_step(step_key, state, actions)
        return (state, obs), (valid, obs, rewards, dones, infos)

    keys = jax.random.split(jax.random.PRNGKey(4), ROLLOUTS * STEPS)
    _, (valid, obs, rewards, dones, infos) = jax.jit(
        lambda s, o: jax.lax.scan(one_step, (s, o), keys))(state, obs)
    assert all(valid[a].shape == (ROLLOUTS * STEPS, ENVS, 4) for a in env.agents)
    assert obs["agent_0"].shape == (ROLLOUTS * STEPS, ENVS, wrapped.obs_size)
    np.testing.assert_array_equal(np.asarray(rewards["__all__"]),
                                  np.asarray(rewards["agent_0"] + rewards["agent_1"]))
    assert infos["returned_episode"].shape == (ROLLOUTS * STEPS, ENVS, env.num_agents)
    assert np.asarray(infos["returned_episode"]).any()


def test_bad_actions_are_still_refused():
    env = GridworldEnv("tunnel_to_goal")
    key = jax.random.PRNGKey(0)
    _, state = env.reset(key)
    ok = {"agent_0": jnp.array([1]), "agent_1": np.int64(2)}
    env.step(key, state, ok)  # (1,) and a 64-bit integer are what the scripts pass
    for bad, message in (({"agent_0": jnp.array([4]), "agent_1": 0}, r"= 4: use 0..3"),
                         ({"agent_0": jnp.array([1.0]), "agent_1": 0}, "one integer action"),
                         ({"agent_0": 2.0, "agent_1": 0}, "one integer action"),
                         ({"agent_0": jnp.array([1, 2]), "agent_1": 0}, r"shape \(2,\)"),
                         ({"agent_1": 0}, "one for each of agent_0, agent_1")):
        with pytest.raises(ValueError, match=message):
            env.step(key, state, bad)
    with pytest.raises(ValueError, match="one integer action"):  # traced: shape and dtype
        jax.jit(env.step)(key, state, {"agent_0": jnp.zeros((1, 1), jnp.int32), "agent_1": 0})
    with pytest.raises(KeyError, match="agent 'agent_5': this map's agents are agent_0"):
        env.action_space("agent_5")
