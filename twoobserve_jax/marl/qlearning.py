"""Deep Q-learning on the gridworld maps, as JaxMARL's feed-forward Q-learning baselines
train it: one Q network shared by the agents (an agent's observation and its one-hot id in,
the four moves' values out), epsilon-greedy rollouts in ``NUM_ENVS`` environments, a
flashbax replay buffer of time steps (a flat buffer: each sample is a step and the next one
of the same environment), a target network, optax's Adam with gradient clipping.

The learners differ in their target (``mixer``):
- ``None`` (IQL, the deep ``il``): each live agent's own TD error on its own reward;
- ``"vdn"``: Q_tot, the sum of the live agents' chosen values, on the team reward (the sum of
  the agents' rewards), bootstrapped until the episode ends;
- ``"qmix"``: Q_tot by ``networks.QMixer`` from the live agents' values and the world state.

An agent that has arrived (absorbed at its goal) contributes nothing from then on: its
values are masked out, as its reward is 0. ``marl.iql``, ``marl.vdn`` and ``marl.qmix``
are the three.
"""

from __future__ import annotations

from typing import NamedTuple

import flashbax as fbx
import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState
from jaxmarl.wrappers.baselines import LogWrapper

from twoobserve_jax.marl import config as marl_config
from twoobserve_jax.marl.evaluation import make_evaluate
from twoobserve_jax.marl.networks import QMixer, QNetwork
from twoobserve_jax.marl.training import Parts, episode_returns

DEFAULTS = {"TOTAL_TIMESTEPS": 1_000_000, "NUM_ENVS": 16, "NUM_STEPS": 16,
            "BUFFER_SIZE": 50_000, "BUFFER_BATCH_SIZE": 64, "HIDDEN_SIZE": 64,
            "NUM_LAYERS": 2, "EPS_START": 1.0, "EPS_FINISH": 0.05, "EPS_DECAY": 0.1,
            "MAX_GRAD_NORM": 25.0, "TARGET_UPDATE_INTERVAL": 200, "TAU": 1.0,
            "NUM_EPOCHS": 1, "LR": 0.005, "LEARNING_STARTS": 10_000, "LR_LINEAR_DECAY": True,
            "GAMMA": 0.9}
MIXER_DEFAULTS = {"MIXER_EMBEDDING_DIM": 32, "MIXER_HYPERNET_HIDDEN_DIM": 128,
                  "MIXER_INIT_SCALE": 0.001}
WHOLE = ("NUM_ENVS", "NUM_STEPS", "BUFFER_SIZE", "BUFFER_BATCH_SIZE", "HIDDEN_SIZE",
         "NUM_LAYERS", "TARGET_UPDATE_INTERVAL", "NUM_EPOCHS")
MIXERS = (None, "vdn", "qmix")


class Timestep(NamedTuple):
    """One environment's step, as the buffer keeps it: what was seen and done at t."""
    obs: jnp.ndarray  # [n, size]
    world: jnp.ndarray  # [W]
    alive: jnp.ndarray  # [n] still on its way before the step
    action: jnp.ndarray  # [n]
    reward: jnp.ndarray  # [n]
    done: jnp.ndarray  # [n] arrived, or the episode ended
    done_all: jnp.ndarray  # [] the episode ended


class QTrainState(TrainState):
    target_params: dict
    n_updates: jnp.ndarray
    timesteps: jnp.ndarray


def defaults(mixer: str | None) -> dict:
    """The Q-learner's hyperparameters, QMIX's mixer sizes for qmix."""
    return {**DEFAULTS, **(MIXER_DEFAULTS if mixer == "qmix" else {})}


def configure(name: str, config: dict | None, mixer: str | None) -> dict:
    """``marl.config.configure`` with the Q-learners' keys (QMIX's mixer keys for qmix);
    also refused by name: epsilons and ``EPS_DECAY``/``TAU`` outside [0, 1], a buffer
    smaller than a batch or of 2^31 steps or more, ``LEARNING_STARTS`` < 0."""
    whole = WHOLE + (("MIXER_EMBEDDING_DIM", "MIXER_HYPERNET_HIDDEN_DIM") if mixer == "qmix"
                     else ())
    config = marl_config.configure(name, defaults(mixer), config, whole)
    for key in ("EPS_START", "EPS_FINISH", "EPS_DECAY"):
        config[key] = marl_config.fraction(name, key, config[key])
    config["TAU"] = marl_config.fraction(name, "TAU", config["TAU"], allow_zero=False)
    config["LEARNING_STARTS"] = marl_config.whole_number(name, "LEARNING_STARTS",
                                                         config["LEARNING_STARTS"], least=0)
    if config["BUFFER_SIZE"] >= 2 ** 31:  # flashbax indexes its buffer with int32
        raise ValueError(f"{name} config: BUFFER_SIZE={config['BUFFER_SIZE']}: use at most "
                         f"{2 ** 31 - 1:,} steps")
    per_row = config["BUFFER_SIZE"] // config["NUM_ENVS"]
    if per_row < 2 or config["BUFFER_SIZE"] < config["BUFFER_BATCH_SIZE"]:
        raise ValueError(f"{name} config: BUFFER_SIZE={config['BUFFER_SIZE']}: hold at least "
                         f"BUFFER_BATCH_SIZE ({config['BUFFER_BATCH_SIZE']}) steps and two "
                         f"a environment (NUM_ENVS {config['NUM_ENVS']})")
    return config


def q_input(obs):
    """[..., n, size] observations with each agent's one-hot id appended."""
    n = obs.shape[-2]
    ids = jnp.broadcast_to(jnp.eye(n, dtype=obs.dtype), obs.shape[:-1] + (n,))
    return jnp.concatenate([obs, ids], -1)


def agent_values(agent: QNetwork, params, obs):
    """[..., n, A] every agent's values of its moves, from ``params["agent"]``."""
    return agent.apply(params["agent"], q_input(obs))


def networks_of(config: dict, env, mixer: str | None):
    agent = QNetwork(env.action_space(env.agents[0]).n, config["HIDDEN_SIZE"],
                     config["NUM_LAYERS"])
    mixing = QMixer(config["MIXER_EMBEDDING_DIM"], config["MIXER_HYPERNET_HIDDEN_DIM"],
                    config["MIXER_INIT_SCALE"]) if mixer == "qmix" else None
    return agent, mixing


def epsilon_greedy(q, key, epsilon):
    """Per agent: a uniform move with probability ``epsilon``, else the best one."""
    explore_key, move_key = jax.random.split(key)
    explore = jax.random.uniform(explore_key, q.shape[:-1]) < epsilon
    return jnp.where(explore, jax.random.randint(move_key, q.shape[:-1], 0, q.shape[-1]),
                     jnp.argmax(q, -1))


def policy(config: dict, mixer: str | None):
    """``(act, init)``: greedy the best move, else epsilon-greedy at ``EPS_FINISH``; and
    ``init(key)``, one seed's fresh params (``{"agent"}``, and ``{"mixer"}`` for qmix)."""
    env = marl_config.make_env(config)
    agent, mixing = networks_of(config, env, mixer)
    size = env.observation_space(env.agents[0]).shape[0]

    def act(params, obs, key, greedy: bool):
        q = agent_values(agent, params, obs)
        return jnp.argmax(q, -1) if greedy else epsilon_greedy(q, key, config["EPS_FINISH"])

    def init(key):
        agent_key, mixer_key = jax.random.split(key)
        params = {"agent": agent.init(agent_key, jnp.zeros((size + env.num_agents,)))}
        if mixing is not None:
            params["mixer"] = mixing.init(mixer_key, jnp.zeros((env.num_agents,)),
                                          jnp.zeros(env.state_space.shape))
        return params
    return act, init


def make_loss(agent: QNetwork, mixing: QMixer | None, mixer: str | None, gamma: float):
    """``loss(params, target_params, first, second)`` on sampled pairs of steps: each live
    agent's TD error (IQL), or Q_tot's on the team reward (VDN: the sum; QMIX: the mixer)."""
    def loss(params, target_params, first: Timestep, second: Timestep):
        chosen = jnp.take_along_axis(agent_values(agent, params, first.obs),
                                     first.action[..., None], -1)[..., 0]
        best_next = agent_values(agent, target_params, second.obs).max(-1)
        if mixer is None:
            target = first.reward + gamma * (1.0 - first.done) * best_next
            error = (chosen - jax.lax.stop_gradient(target)) ** 2 * first.alive
            return error.sum() / jnp.maximum(first.alive.sum(), 1)
        chosen = chosen * first.alive
        best_next = best_next * (1.0 - first.done)  # arrived agents add nothing
        if mixer == "vdn":
            total, total_next = chosen.sum(-1), best_next.sum(-1)
        else:
            total = mixing.apply(params["mixer"], chosen, first.world)
            total_next = mixing.apply(target_params["mixer"], best_next, second.world)
        target = first.reward.sum(-1) + gamma * (1.0 - first.done_all) * total_next
        return jnp.mean((total - jax.lax.stop_gradient(target)) ** 2)
    return loss


def make_parts(config: dict, mixer: str | None) -> Parts:
    """The ``marl.training`` parts of a Q-learner for a configured ``config``; an update's
    metrics: ``returns``, ``loss`` and ``epsilon``."""
    if mixer not in MIXERS:
        raise ValueError(f"mixer={mixer!r}: use one of {MIXERS}")
    base = marl_config.make_env(config)
    env = LogWrapper(base)
    agents, n_envs, gamma = env.agents, config["NUM_ENVS"], config["GAMMA"]
    agent, mixing = networks_of(config, env, mixer)
    act, init = policy(config, mixer)
    evaluate = make_evaluate(config, act)
    steps_per_update = n_envs * config["NUM_STEPS"]
    buffer = fbx.make_flat_buffer(max_length=config["BUFFER_SIZE"],
                                  min_length=config["BUFFER_BATCH_SIZE"],
                                  sample_batch_size=config["BUFFER_BATCH_SIZE"],
                                  add_sequences=True, add_batch_size=n_envs)
    decay_updates = max(1.0, config["EPS_DECAY"] * config["NUM_UPDATES"])

    def epsilon(n_updates):
        done = jnp.minimum(n_updates / decay_updates, 1.0)
        return config["EPS_START"] + done * (config["EPS_FINISH"] - config["EPS_START"])

    loss = make_loss(agent, mixing, mixer, gamma)

    def env_step(carry, _):
        train_state, env_state, obs, key = carry
        key, act_key, step_key = jax.random.split(key, 3)
        x = jnp.stack([obs[a] for a in agents], 1)  # [E, n, size]
        action = epsilon_greedy(agent_values(agent, train_state.params, x), act_key,
                                epsilon(train_state.n_updates))
        inner = env_state.env_state
        obs, env_state, reward, done, info = jax.vmap(env.step)(
            jax.random.split(step_key, n_envs), env_state,
            {a: action[:, k] for k, a in enumerate(agents)})
        timestep = Timestep(x, jax.vmap(base.world_state)(inner), inner.active.astype(jnp.float32),
                            action, jnp.stack([reward[a] for a in agents], 1),
                            jnp.stack([done[a] for a in agents], 1).astype(jnp.float32),
                            done["__all__"].astype(jnp.float32))
        return (train_state, env_state, obs, key), (timestep, info)

    def learn(carry, _):
        train_state, buffer_state, key = carry
        key, sample_key = jax.random.split(key)
        pair = buffer.sample(buffer_state, sample_key).experience
        value, grads = jax.value_and_grad(loss)(train_state.params, train_state.target_params,
                                                pair.first, pair.second)
        return (train_state.apply_gradients(grads=grads), buffer_state, key), value

    def update(runner_state, _):
        train_state, buffer_state, env_state, obs, key = runner_state
        (train_state, env_state, obs, key), (steps, info) = jax.lax.scan(
            env_step, (train_state, env_state, obs, key), None, config["NUM_STEPS"])
        buffer_state = buffer.add(buffer_state, jax.tree.map(lambda v: jnp.swapaxes(v, 0, 1),
                                                             steps))
        train_state = train_state.replace(timesteps=train_state.timesteps + steps_per_update)
        ready = buffer.can_sample(buffer_state) \
            & (train_state.timesteps > config["LEARNING_STARTS"])
        (learned, _, key), losses = jax.lax.scan(learn, (train_state, buffer_state, key), None,
                                                 config["NUM_EPOCHS"])
        train_state = jax.tree.map(lambda new, old: jnp.where(ready, new, old), learned,
                                   train_state)
        n_updates = train_state.n_updates + 1
        target = optax.incremental_update(train_state.params, train_state.target_params,
                                          config["TAU"])
        renew = ready & (n_updates % config["TARGET_UPDATE_INTERVAL"] == 0)
        train_state = train_state.replace(
            n_updates=n_updates, target_params=jax.tree.map(
                lambda new, old: jnp.where(renew, new, old), target, train_state.target_params))
        metrics = {"returns": episode_returns(info), "loss": jnp.where(ready, losses.mean(), 0.0),
                   "epsilon": epsilon(train_state.n_updates)}
        return (train_state, buffer_state, env_state, obs, key), metrics

    def start(key):
        key, init_key, reset_key, eval_key = jax.random.split(key, 4)
        learning_steps = config["NUM_UPDATES"] * config["NUM_EPOCHS"]
        rate = optax.linear_schedule(config["LR"], 0.0, learning_steps) \
            if config["LR_LINEAR_DECAY"] else config["LR"]
        tx = optax.chain(optax.clip_by_global_norm(config["MAX_GRAD_NORM"]), optax.adam(rate))
        params = init(init_key)
        train_state = QTrainState.create(apply_fn=agent.apply, params=params, tx=tx,
                                         target_params=params, n_updates=jnp.int32(0),
                                         timesteps=jnp.int32(0))
        obs, env_state = jax.vmap(env.reset)(jax.random.split(reset_key, n_envs))
        n = env.num_agents
        size = obs[agents[0]].shape[-1]
        blank = Timestep(jnp.zeros((n, size)), jnp.zeros(base.state_space.shape),
                         jnp.zeros(n), jnp.zeros(n, jnp.int32), jnp.zeros(n), jnp.zeros(n),
                         jnp.zeros(()))
        return (train_state, buffer.init(blank), env_state, obs, key), eval_key

    return Parts(start, update, evaluate, lambda state: state[0].params, steps_per_update)
