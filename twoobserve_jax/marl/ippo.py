"""IPPO on the gridworld maps: independent PPO with one network shared by the agents (as
JaxMARL's IPPO baselines train it), in the single-file style of purejaxrl: a pure
``make_train(config)`` returns ``train(key)``, which jits and vmaps over seeds.

    train = jax.jit(jax.vmap(make_train(config)))
    out = train(jax.random.split(jax.random.PRNGKey(0), 10))
    greedy = evaluate_greedy(config, out["params"])  # the tabular learners' protocol

Each agent acts on its own observation (``config["OBSERVATION"]``: own, sight or joint) with
the shared actor-critic (two tanh layers of ``HIDDEN``), a categorical policy over the four
moves; advantages by GAE; the clipped PPO loss, optax's Adam with gradient clipping and, if
``ANNEAL_LR``, a linearly annealed learning rate. Episodes end at ``MAX_STEPS`` (JaxMARL has no
unbounded episodes) and reset automatically. The layers are initialised orthogonally without
LAPACK (``marl.orthogonal``): flax's initializer makes a vmapped train hang on XLA:CPU.
"""

from __future__ import annotations

from typing import NamedTuple

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.linen.initializers import constant
from jaxmarl.wrappers.baselines import LogWrapper

from twoobserve_jax.marl.jaxmarl_env import GridworldEnv
from twoobserve_jax.marl.orthogonal import orthogonal
from twoobserve_jax.options import EVAL_STEP_CAP

DEFAULTS = {"MAP": "tunnel_to_goal", "OBSERVATION": "own", "MAX_STEPS": 200, "NUM_ENVS": 16,
            "NUM_STEPS": 128, "TOTAL_TIMESTEPS": 1_000_000, "UPDATE_EPOCHS": 4,
            "NUM_MINIBATCHES": 4, "GAMMA": 0.99, "GAE_LAMBDA": 0.95, "CLIP_EPS": 0.2,
            "ENT_COEF": 0.01, "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5, "LR": 2.5e-4,
            "ANNEAL_LR": True, "HIDDEN": 64}


class ActorCritic(nn.Module):
    n_actions: int
    hidden: int = 64

    @nn.compact
    def __call__(self, x):
        def layer(h, scale=np.sqrt(2)):
            return nn.Dense(self.hidden, kernel_init=orthogonal(scale), bias_init=constant(0.0))(h)
        actor = nn.tanh(layer(nn.tanh(layer(x))))
        logits = nn.Dense(self.n_actions, kernel_init=orthogonal(0.01),
                          bias_init=constant(0.0))(actor)
        critic = nn.tanh(layer(nn.tanh(layer(x))))
        value = nn.Dense(1, kernel_init=orthogonal(1.0), bias_init=constant(0.0))(critic)
        return distrax.Categorical(logits=logits), jnp.squeeze(value, -1)


class Transition(NamedTuple):
    done: jnp.ndarray
    action: jnp.ndarray
    value: jnp.ndarray
    reward: jnp.ndarray
    log_prob: jnp.ndarray
    obs: jnp.ndarray


def configure(config: dict | None = None) -> dict:
    """DEFAULTS with ``config``'s entries; an unknown key, a count that is not a whole number
    >= 1, or a budget that leaves no update is refused by name."""
    config = {k: v for k, v in (config or {}).items() if k != "NUM_UPDATES"}  # derived here
    unknown = set(config) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"IPPO config: unknown key(s) {', '.join(sorted(unknown))}; known: "
                         f"{', '.join(DEFAULTS)}")
    config = {**DEFAULTS, **config}
    total = config["TOTAL_TIMESTEPS"]
    if isinstance(total, float) and total.is_integer():  # 1e6, as YAML configs write it
        config["TOTAL_TIMESTEPS"] = total = int(total)
    if isinstance(total, bool) or not isinstance(total, (int, np.integer)):
        raise ValueError(f"IPPO config: TOTAL_TIMESTEPS={total!r}: use a whole number")
    for key in ("NUM_ENVS", "NUM_STEPS", "NUM_MINIBATCHES", "UPDATE_EPOCHS", "MAX_STEPS",
                "HIDDEN"):
        if isinstance(config[key], bool) or not isinstance(config[key], (int, np.integer)) \
                or config[key] < 1:
            raise ValueError(f"IPPO config: {key}={config[key]!r}: use a whole number >= 1")
    config["NUM_UPDATES"] = config["TOTAL_TIMESTEPS"] // (config["NUM_STEPS"] * config["NUM_ENVS"])
    if config["NUM_UPDATES"] < 1:
        raise ValueError(f"IPPO config: TOTAL_TIMESTEPS={config['TOTAL_TIMESTEPS']} is less "
                         f"than one rollout (NUM_STEPS x NUM_ENVS = "
                         f"{config['NUM_STEPS'] * config['NUM_ENVS']})")
    return config


def check_minibatches(config: dict, n_agents: int) -> int:
    """The minibatch size: the rollout's samples (agents x NUM_ENVS x NUM_STEPS) split into
    NUM_MINIBATCHES equal parts, else a ValueError naming the numbers."""
    samples = n_agents * config["NUM_ENVS"] * config["NUM_STEPS"]
    if samples % config["NUM_MINIBATCHES"]:
        raise ValueError(f"IPPO config: NUM_MINIBATCHES={config['NUM_MINIBATCHES']} does not "
                         f"divide a rollout's {samples} samples ({n_agents} agents x NUM_ENVS "
                         f"{config['NUM_ENVS']} x NUM_STEPS {config['NUM_STEPS']})")
    return samples // config["NUM_MINIBATCHES"]


def make_env(config: dict) -> GridworldEnv:
    return GridworldEnv(config["MAP"], config["OBSERVATION"], config["MAX_STEPS"])


def make_train(config: dict | None = None):
    config = configure(config)
    env = LogWrapper(make_env(config))
    agents, n_agents = env.agents, env.num_agents
    n_actors = n_agents * config["NUM_ENVS"]
    network = ActorCritic(4, config["HIDDEN"])
    minibatch = check_minibatches(config, n_agents)

    def batchify(values):  # {agent: [E, ...]} -> [n E, ...], agent-major
        return jnp.concatenate([values[a] for a in agents])

    def unbatchify(values):
        return {a: values[k * config["NUM_ENVS"]:(k + 1) * config["NUM_ENVS"]]
                for k, a in enumerate(agents)}

    def learning_rate(count):
        done = (count // (config["NUM_MINIBATCHES"] * config["UPDATE_EPOCHS"])) \
            / config["NUM_UPDATES"]
        return config["LR"] * (1.0 - done)

    def train(key):
        key, init_key = jax.random.split(key)
        size = env.observation_space(agents[0]).shape[0]
        params = network.init(init_key, jnp.zeros((size,)))
        tx = optax.chain(optax.clip_by_global_norm(config["MAX_GRAD_NORM"]),
                         optax.adam(learning_rate if config["ANNEAL_LR"] else config["LR"],
                                    eps=1e-5))
        opt_state = tx.init(params)
        key, reset_key = jax.random.split(key)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(reset_key, config["NUM_ENVS"]))

        def env_step(carry, _):
            params, env_state, obs, key = carry
            key, act_key, step_key = jax.random.split(key, 3)
            x = batchify(obs)
            pi, value = network.apply(params, x)
            action = pi.sample(seed=act_key)
            obs_next, env_state, reward, done, info = jax.vmap(env.step)(
                jax.random.split(step_key, config["NUM_ENVS"]), env_state, unbatchify(action))
            transition = Transition(batchify(done), action, value, batchify(reward),
                                    pi.log_prob(action), x)
            return (params, env_state, obs_next, key), (transition, info)

        def advantages(traj, last_value):
            def backwards(carry, t):
                gae, next_value = carry
                delta = t.reward + config["GAMMA"] * next_value * (1 - t.done) - t.value
                gae = delta + config["GAMMA"] * config["GAE_LAMBDA"] * (1 - t.done) * gae
                return (gae, t.value), gae
            _, adv = jax.lax.scan(backwards, (jnp.zeros_like(last_value), last_value), traj,
                                  reverse=True)
            return adv, adv + traj.value

        def loss(params, batch):
            traj, adv, target = batch
            pi, value = network.apply(params, traj.obs)
            ratio = jnp.exp(pi.log_prob(traj.action) - traj.log_prob)
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            actor = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - config["CLIP_EPS"],
                                                       1 + config["CLIP_EPS"]) * adv).mean()
            clipped = traj.value + jnp.clip(value - traj.value, -config["CLIP_EPS"],
                                            config["CLIP_EPS"])
            critic = 0.5 * jnp.maximum((value - target) ** 2, (clipped - target) ** 2).mean()
            return actor + config["VF_COEF"] * critic - config["ENT_COEF"] * pi.entropy().mean()

        def update(carry, _):
            params, opt_state, env_state, obs, key = carry
            (params, env_state, obs, key), (traj, info) = jax.lax.scan(
                env_step, (params, env_state, obs, key), None, config["NUM_STEPS"])
            _, last_value = network.apply(params, batchify(obs))
            adv, target = advantages(traj, last_value)

            def epoch(carry, _):
                params, opt_state, key = carry
                key, perm_key = jax.random.split(key)
                order = jax.random.permutation(perm_key, n_actors * config["NUM_STEPS"])
                flat = jax.tree.map(lambda v: v.reshape((-1,) + v.shape[2:])[order],
                                    (traj, adv, target))
                batches = jax.tree.map(lambda v: v.reshape((config["NUM_MINIBATCHES"],
                                                            minibatch) + v.shape[1:]), flat)

                def step(carry, batch):
                    params, opt_state = carry
                    grads = jax.grad(loss)(params, batch)
                    updates, opt_state = tx.update(grads, opt_state, params)
                    return (optax.apply_updates(params, updates), opt_state), None
                (params, opt_state), _ = jax.lax.scan(step, (params, opt_state), batches)
                return (params, opt_state, key), None

            (params, opt_state, key), _ = jax.lax.scan(epoch, (params, opt_state, key), None,
                                                       config["UPDATE_EPOCHS"])
            ended = info["returned_episode"][..., 0]
            returns = info["returned_episode_returns"].mean(-1)
            mean_return = jnp.sum(returns * ended) / jnp.maximum(ended.sum(), 1)
            return (params, opt_state, env_state, obs, key), mean_return

        (params, *_), returns = jax.lax.scan(update, (params, opt_state, env_state, obs, key),
                                             None, config["NUM_UPDATES"])
        return {"params": params, "returns": returns}

    return train


def evaluate_greedy(config: dict, params, episodes: int = 10, cap: int = EVAL_STEP_CAP,
                    sample_key=None):
    """The tabular learners' greedy protocol for trained ``params`` (leading axis: seeds):
    ``episodes`` episodes from the start per seed, each agent taking its most probable move,
    at most ``cap`` steps. Returns per seed and episode: steps (the slowest agent's), each
    agent's own steps (the cap where it never arrives), collisions, and whether every agent
    arrived. (The environment and a greedy policy have no randomness: a seed's episodes
    repeat.) ``sample_key``: sample the trained stochastic policy instead, from this key."""
    config = configure(config)
    env = GridworldEnv(config["MAP"], config["OBSERVATION"], cap)
    network = ActorCritic(4, config["HIDDEN"])

    def episode(params, key):
        obs, state = env.reset(jax.random.PRNGKey(0))

        def one(carry, t):
            obs, state, own, collisions, running = carry
            x = jnp.stack([obs[a] for a in env.agents])
            pi, _ = network.apply(params, x)
            action = jnp.argmax(pi.logits, -1) if sample_key is None else \
                pi.sample(seed=jax.random.fold_in(key, t))
            obs, new, _, _, info = env.step_env(jax.random.PRNGKey(0),
                                                state, dict(zip(env.agents, action)))
            own = jnp.where(running & info["reached"], t + 1, own)
            collisions = collisions + jnp.where(running, info["collisions"][0], 0)
            return (obs, new, own, collisions, running & ~new.done), None

        start = (obs, state, jnp.full((env.num_agents,), cap), jnp.int32(0), jnp.bool_(True))
        (_, state, own, collisions, _), _ = jax.lax.scan(one, start, jnp.arange(cap))
        return {"steps": own.max(), "own_steps": own, "collisions": collisions,
                "arrived": ~state.active.any()}

    def per_seed(params, key):
        return jax.lax.map(lambda k: episode(params, k), jax.random.split(key, episodes))

    leaves = jax.tree.leaves(params)
    expected = jax.tree.leaves(network.init(jax.random.PRNGKey(0),
                                            jnp.zeros(env.observation_space(env.agents[0]).shape)))
    if len(leaves) != len(expected) or any(
            leaf.ndim != want.ndim + 1 or leaf.shape[1:] != want.shape
            for leaf, want in zip(leaves, expected)):
        raise ValueError("evaluate_greedy: params need a leading seeds axis (the output of a "
                         "vmapped train; for one seed, jax.tree.map(lambda leaf: leaf[None], "
                         "params)) and this config's network; got leaves of shapes "
                         f"{[tuple(leaf.shape) for leaf in leaves][:3]}...")
    seeds = leaves[0].shape[0]
    key = jax.random.PRNGKey(0) if sample_key is None else sample_key
    return jax.jit(jax.vmap(per_seed))(params, jax.random.split(key, seeds))
