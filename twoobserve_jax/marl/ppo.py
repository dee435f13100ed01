"""PPO on the gridworld maps, as JaxMARL's feed-forward PPO baselines train it: one network
shared by the agents, each acting on its own observation; advantages by GAE; the clipped
PPO loss with a clipped value loss and an entropy bonus; optax's Adam with gradient clipping,
its rate annealed linearly if ``ANNEAL_LR``; the state in flax's ``TrainState``.

Its critic reads the agent's observation (IPPO, ``centralised=False``) or the world state
with the agent's one-hot id (MAPPO, ``centralised=True``: every agent's cell and active flag,
``GridworldEnv.world_state``). ``marl.ippo`` and ``marl.mappo`` are the two. Episodes end at
``ENV_KWARGS["max_steps"]`` (JaxMARL has no unbounded episodes) and reset automatically.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState
from jaxmarl.wrappers.baselines import LogWrapper

from twoobserve_jax.marl import config as marl_config
from twoobserve_jax.marl.evaluation import make_evaluate
from twoobserve_jax.marl.networks import ACTIVATIONS, PPONetwork
from twoobserve_jax.marl.training import Parts, episode_returns

DEFAULTS = {"TOTAL_TIMESTEPS": 1_000_000, "NUM_ENVS": 16, "NUM_STEPS": 128,
            "UPDATE_EPOCHS": 4, "NUM_MINIBATCHES": 4, "GAMMA": 0.99, "GAE_LAMBDA": 0.95,
            "CLIP_EPS": 0.2, "ENT_COEF": 0.01, "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5,
            "LR": 2.5e-4, "ANNEAL_LR": True, "FC_DIM_SIZE": 64, "ACTIVATION": "tanh"}
WHOLE = ("NUM_ENVS", "NUM_STEPS", "UPDATE_EPOCHS", "NUM_MINIBATCHES", "FC_DIM_SIZE")


class Transition(NamedTuple):
    done: jnp.ndarray
    action: jnp.ndarray
    value: jnp.ndarray
    reward: jnp.ndarray
    log_prob: jnp.ndarray
    obs: jnp.ndarray
    critic_input: jnp.ndarray


def configure(name: str, config: dict | None) -> dict:
    """``marl.config.configure`` with PPO's keys; also refused by name: an unknown
    ``ACTIVATION`` and a ``NUM_MINIBATCHES`` that does not divide a rollout's samples."""
    config = marl_config.configure(name, DEFAULTS, config, WHOLE)
    if config["ACTIVATION"] not in ACTIVATIONS:
        raise ValueError(f"{name} config: ACTIVATION={config['ACTIVATION']!r}: use "
                         f"{' or '.join(ACTIVATIONS)}")
    n_agents = marl_config.make_env(config).num_agents
    samples = n_agents * config["NUM_ENVS"] * config["NUM_STEPS"]
    if samples % config["NUM_MINIBATCHES"]:
        raise ValueError(f"{name} config: NUM_MINIBATCHES={config['NUM_MINIBATCHES']} does "
                         f"not divide a rollout's {samples} samples ({n_agents} agents x "
                         f"NUM_ENVS {config['NUM_ENVS']} x NUM_STEPS {config['NUM_STEPS']})")
    return config


def network_of(config: dict, env) -> PPONetwork:
    return PPONetwork(env.action_space(env.agents[0]).n, config["FC_DIM_SIZE"],
                      config["ACTIVATION"])


def policy(config: dict, centralised: bool):
    """``(act, init)``: the trained policy for ``marl.evaluation`` (greedy: the most probable
    move; else sampled), and ``init(key)``, one seed's fresh params."""
    env = marl_config.make_env(config)
    network = network_of(config, env)

    def act(params, obs, key, greedy: bool):
        pi = network.apply(params, obs, method=PPONetwork.policy)
        return jnp.argmax(pi.logits, -1) if greedy else pi.sample(seed=key)

    size = env.observation_space(env.agents[0]).shape[0]
    critic = env.state_space.shape[0] + env.num_agents if centralised else size
    return act, lambda key: network.init(key, jnp.zeros((size,)), jnp.zeros((critic,)))


def make_loss(network: PPONetwork, config: dict):
    """``loss(params, (traj, advantages, targets))``: the clipped PPO objective, the clipped
    value loss weighted by ``VF_COEF``, less ``ENT_COEF`` times the entropy."""
    clip = config["CLIP_EPS"]

    def loss(params, batch):
        traj, adv, target = batch
        pi, value = network.apply(params, traj.obs, traj.critic_input)
        ratio = jnp.exp(pi.log_prob(traj.action) - traj.log_prob)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        actor = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip, 1 + clip) * adv).mean()
        clipped = traj.value + jnp.clip(value - traj.value, -clip, clip)
        critic = 0.5 * jnp.maximum((value - target) ** 2, (clipped - target) ** 2).mean()
        return actor + config["VF_COEF"] * critic - config["ENT_COEF"] * pi.entropy().mean()
    return loss


def advantages(traj: Transition, last_value, gamma: float, gae_lambda: float):
    """(GAE advantages, value targets) of a rollout [T, ...], bootstrapped on ``last_value``."""
    def backwards(carry, t):
        gae, next_value = carry
        delta = t.reward + gamma * next_value * (1 - t.done) - t.value
        gae = delta + gamma * gae_lambda * (1 - t.done) * gae
        return (gae, t.value), gae
    _, adv = jax.lax.scan(backwards, (jnp.zeros_like(last_value), last_value), traj,
                          reverse=True)
    return adv, adv + traj.value


def make_parts(config: dict, centralised: bool) -> Parts:
    """The ``marl.training`` parts of PPO for a configured ``config``; an update's metrics:
    ``returns`` (the mean return of the episodes that ended) and ``loss``."""
    base = marl_config.make_env(config)
    env = LogWrapper(base)
    agents, n_agents, n_envs = env.agents, env.num_agents, config["NUM_ENVS"]
    n_actors = n_agents * n_envs
    network = network_of(config, env)
    act, init = policy(config, centralised)
    evaluate = make_evaluate(config, act)
    minibatch = n_actors * config["NUM_STEPS"] // config["NUM_MINIBATCHES"]
    agent_ids = jnp.repeat(jnp.eye(n_agents), n_envs, axis=0)  # agent-major, as batchify

    def batchify(values):  # {agent: [E, ...]} -> [n E, ...], agent-major
        return jnp.concatenate([values[a] for a in agents])

    def unbatchify(values):
        return {a: values[k * n_envs:(k + 1) * n_envs] for k, a in enumerate(agents)}

    def critic_input(x, env_state):
        if not centralised:
            return x
        world = jax.vmap(base.world_state)(env_state.env_state)  # [E, W]
        return jnp.concatenate([jnp.tile(world, (n_agents, 1)), agent_ids], -1)

    def learning_rate(count):
        done = (count // (config["NUM_MINIBATCHES"] * config["UPDATE_EPOCHS"])) \
            / config["NUM_UPDATES"]
        return config["LR"] * (1.0 - done)

    loss = make_loss(network, config)

    def env_step(carry, _):
        train_state, env_state, obs, key = carry
        key, act_key, step_key = jax.random.split(key, 3)
        x = batchify(obs)
        c = critic_input(x, env_state)
        pi, value = network.apply(train_state.params, x, c)
        action = pi.sample(seed=act_key)
        obs_next, env_state, reward, done, info = jax.vmap(env.step)(
            jax.random.split(step_key, n_envs), env_state, unbatchify(action))
        transition = Transition(batchify(done), action, value, batchify(reward),
                                pi.log_prob(action), x, c)
        return (train_state, env_state, obs_next, key), (transition, info)

    def epoch(carry, _):
        train_state, traj, adv, target, key = carry
        key, perm_key = jax.random.split(key)
        order = jax.random.permutation(perm_key, n_actors * config["NUM_STEPS"])
        flat = jax.tree.map(lambda v: v.reshape((-1,) + v.shape[2:])[order], (traj, adv, target))
        batches = jax.tree.map(lambda v: v.reshape((config["NUM_MINIBATCHES"], minibatch)
                                                   + v.shape[1:]), flat)

        def step(train_state, batch):
            value, grads = jax.value_and_grad(loss)(train_state.params, batch)
            return train_state.apply_gradients(grads=grads), value
        train_state, losses = jax.lax.scan(step, train_state, batches)
        return (train_state, traj, adv, target, key), losses.mean()

    def update(runner_state, _):
        (train_state, env_state, obs, key), (traj, info) = jax.lax.scan(
            env_step, runner_state, None, config["NUM_STEPS"])
        x = batchify(obs)
        _, last_value = network.apply(train_state.params, x, critic_input(x, env_state))
        adv, target = advantages(traj, last_value, config["GAMMA"], config["GAE_LAMBDA"])
        (train_state, *_, key), losses = jax.lax.scan(
            epoch, (train_state, traj, adv, target, key), None, config["UPDATE_EPOCHS"])
        return (train_state, env_state, obs, key), {"returns": episode_returns(info),
                                                    "loss": losses.mean()}

    def start(key):
        key, init_key, reset_key, eval_key = jax.random.split(key, 4)
        rate = learning_rate if config["ANNEAL_LR"] else config["LR"]
        tx = optax.chain(optax.clip_by_global_norm(config["MAX_GRAD_NORM"]),
                         optax.adam(rate, eps=1e-5))
        train_state = TrainState.create(apply_fn=network.apply, params=init(init_key), tx=tx)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(reset_key, n_envs))
        return (train_state, env_state, obs, key), eval_key

    return Parts(start, update, evaluate, lambda state: state[0].params,
                 n_envs * config["NUM_STEPS"])
