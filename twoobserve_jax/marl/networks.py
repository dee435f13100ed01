"""The deep learners' networks (flax), feed-forward, initialised without LAPACK.

- :class:`PPONetwork`: an :class:`Actor` on an agent's observation and a :class:`Critic`
  on the observation (IPPO) or on the world state (MAPPO), one network shared by the agents;
- :class:`QNetwork`: the Q-learners' per-agent values of the four moves, one network shared
  by the agents, told apart by a one-hot agent id in the input;
- :class:`QMixer`: QMIX's monotonic mixing of the agents' values, its weights made from the
  world state by hypernetworks (absolute values: dQ_tot / dQ_i >= 0).

Every layer is initialised by ``marl.orthogonal`` (flax's orthogonal initializer is a batched
LAPACK call under a vmap over seeds, which hangs XLA:CPU's thread pool).
"""

from __future__ import annotations

import distrax
import flax.linen as nn
import jax.numpy as jnp
import numpy as np
from flax.linen.initializers import constant

from twoobserve_jax.marl.orthogonal import orthogonal

ACTIVATIONS = {"tanh": nn.tanh, "relu": nn.relu}


def dense(features: int, scale: float = np.sqrt(2)) -> nn.Dense:
    return nn.Dense(features, kernel_init=orthogonal(scale), bias_init=constant(0.0))


def torso(x, hidden: int, layers: int, activation: str):
    for _ in range(layers):
        x = ACTIVATIONS[activation](dense(hidden)(x))
    return x


class Actor(nn.Module):
    """A categorical policy over ``n_actions`` moves."""
    n_actions: int
    hidden: int = 64
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x):
        logits = dense(self.n_actions, 0.01)(torso(x, self.hidden, 2, self.activation))
        return distrax.Categorical(logits=logits)


class Critic(nn.Module):
    """A state value."""
    hidden: int = 64
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x):
        return jnp.squeeze(dense(1, 1.0)(torso(x, self.hidden, 2, self.activation)), -1)


class PPONetwork(nn.Module):
    """An actor on an agent's observation and a critic on ``critic_input`` (the observation
    again for IPPO; the world state and the agent's id for MAPPO's centralised critic)."""
    n_actions: int
    hidden: int = 64
    activation: str = "tanh"

    def setup(self):
        self.actor = Actor(self.n_actions, self.hidden, self.activation)
        self.critic = Critic(self.hidden, self.activation)

    def __call__(self, obs, critic_input):
        return self.actor(obs), self.critic(critic_input)

    def policy(self, obs):
        return self.actor(obs)


class QNetwork(nn.Module):
    """The values of ``n_actions`` moves."""
    n_actions: int
    hidden: int = 64
    layers: int = 2

    @nn.compact
    def __call__(self, x):
        return dense(self.n_actions, 1.0)(torso(x, self.hidden, self.layers, "relu"))


class QMixer(nn.Module):
    """Q_tot from the agents' chosen values ``q`` [n] and the world state ``state``:
    |W1(s)| q + b1(s) through an ELU, then |W2(s)| . h + V(s)."""
    embedding: int = 32
    hyper_hidden: int = 128
    init_scale: float = 0.001

    @nn.compact
    def __call__(self, q, state):
        n = q.shape[-1]

        def hyper(out):
            return dense(out, self.init_scale)(nn.relu(dense(self.hyper_hidden)(state)))
        w1 = jnp.abs(hyper(n * self.embedding)).reshape(state.shape[:-1] + (n, self.embedding))
        b1 = dense(self.embedding, self.init_scale)(state)
        h = nn.elu(jnp.einsum("...n,...ne->...e", q, w1) + b1)
        w2 = jnp.abs(hyper(self.embedding))
        v = dense(1, self.init_scale)(nn.relu(dense(self.embedding)(state)))
        return jnp.sum(h * w2, -1) + jnp.squeeze(v, -1)
