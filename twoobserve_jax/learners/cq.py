"""CQ-learning (De Hauwere, Vrancx & Nowe, 2010): learn *where* the agents must coordinate.

Each agent k starts from what it learned alone and never forgets it: Q_k, its optimal
single-agent Q on the map, and R_k, its single-agent reward (``learners.single_agent``).
Per step (docs/rules.md, "cq"):

1. Acting: if another agent is active and (own cell, its cell) is an augmented state, agent k
   acts epsilon-greedily on that state's own row (a coordination), else on Q_k(s). The other
   agents are anonymous: with several matching states k acts on the elementwise minimum of
   their rows, and every matching row learns.
2. Detection, stage one: every step k does a at s adds its reward to a window of the last
   ``window`` rewards of (s, a), until (s, a) is flagged. Once the window holds at least
   ``min_samples``, a one-sided one-sample t-test at level ``significance`` asks whether their
   mean is below R_k(s, a) (a window of equal samples rejects iff they are below R_k); if so,
   (s, a) is flagged for good.
3. Stage two: each step k does a flagged a at s while another agent is active (the flagging
   sample is the first) adds the reward to a window for (s, a, c), c that agent's cell before
   the step, for every other active agent; the same test makes (s, c) augmented, its row a copy of
   Q_k(s). Once (s, c) is augmented its contexts take no more samples (their tests could change
   nothing).
4. Learning: the augmented row acted on moves towards r (at the goal) or r + gamma max
   Q_k(s'); a row made this step learns from its next use. ``learn_prior="on"``: steps that
   act on Q_k update it too (off in the reading followed here).

``reward_noise`` adds Gaussian noise of that deviation to every reward cq observes (detection
and learning alike; R_k stays noise-free).

Memory follows what is flagged, not cells squared times windows: stage-two windows live in a
pool of ``context_capacity`` windows per agent, found through an index per flagged pair
(``flag_capacity`` pairs) and other cell; augmented rows in a pool of ``augment_capacity``
rows, found through an (own cell, other cell) index. A flag, window or row that finds its
pool full is not made and counts in ``overflow`` (an episode metric; ``report`` warns).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import jax.scipy.special
import numpy as np

from twoobserve_jax.learners import qlearning as ql
from twoobserve_jax.learners.base import Decision, Learner, only_where
from twoobserve_jax.learners.qlearning import epsilon_greedy, row_max
from twoobserve_jax.learners.single_agent import critical_values, prior_q, prior_reward
from twoobserve_jax.world.dynamics import N_ACTIONS, others_by_offset

LEARN_PRIOR = ("off", "on")
INDEX_DTYPE = jnp.int16  # pool indices (capacities and cell counts up to INDEX_LIMIT)
INDEX_LIMIT = int(np.iinfo(np.int16).max)


class CqState(NamedTuple):
    """Per lane (leading B) and agent (n):

    q: [B, n, F, 4] Q_k, the single-agent prior; augmented: [B, n, augment_capacity, 4] the
    augmented rows' Q values; row_of: [B, n, F, F] int16 the row of augmented state (own cell,
    other's cell), -1 if none; samples: [B, n, F, 4, N] stage one's windows; seen: [B, n, F, 4]
    int32 the samples each has taken; flag: [B, n, F, 4] int16 the flagged pair's slot, -1 if none;
    window_of: [B, n, flag_capacity, F] int16 the stage-two window of (flagged slot, other's cell),
    -1 if none; context_samples: [B, n, context_capacity, N] and context_seen: [B, n,
    context_capacity] int32 those windows;
    n_flagged, n_contexts, n_augmented, overflow: [B, n] int32 how many of each pool are
    used, and how many flags, windows and rows did not fit."""

    q: jnp.ndarray
    augmented: jnp.ndarray
    row_of: jnp.ndarray
    samples: jnp.ndarray
    seen: jnp.ndarray
    flag: jnp.ndarray
    window_of: jnp.ndarray
    context_samples: jnp.ndarray
    context_seen: jnp.ndarray
    n_flagged: jnp.ndarray
    n_contexts: jnp.ndarray
    n_augmented: jnp.ndarray
    overflow: jnp.ndarray


def t_test_rejects(window, fill, mean_bound, critical, min_samples):
    """[...] bool: the one-sided one-sample t-test on the first ``fill`` samples of ``window``
    [..., N] rejects "mean >= mean_bound" (``critical`` [N + 1], per fill); a window of equal
    samples rejects iff they are below the bound; fewer than ``min_samples``: no test."""
    size = window.shape[-1]
    valid = jnp.arange(size) < fill[..., None]
    count = jnp.maximum(fill, 1).astype(window.dtype)
    mean = jnp.where(valid, window, 0.0).sum(-1) / count
    deviation = jnp.where(valid, window - mean[..., None], 0.0)
    sd = jnp.sqrt((deviation * deviation).sum(-1) / jnp.maximum(count - 1.0, 1.0))
    gap = mean - mean_bound
    return (fill >= min_samples) & (gap * jnp.sqrt(count) < -critical[fill] * sd) & (gap < 0)


class CqPools(NamedTuple):
    """What the detection stages need of a cq learner: the window length N, the critical
    values, the samples a test needs, and the pools' capacities."""

    size: int
    critical: jnp.ndarray
    min_samples: int
    flag_slots: int
    context_slots: int
    augment_rows: int


def windowed(pools, samples, seen, reward, *index):
    """A window with ``reward`` at its head [B, n, N], its fill and the samples taken with
    this one [B, n]; ``record`` writes the whole window back (see ``qlearning``)."""
    taken = ql.read(seen, *index)
    window = jnp.where(jnp.arange(pools.size) == (taken % pools.size)[..., None],
                       reward[..., None], ql.read(samples, *index))
    return window, jnp.minimum(taken + 1, pools.size), taken + 1


def record(state, mask, window, taken, samples_field, seen_field, *index):
    """The window and its count written where ``mask``."""
    samples = ql.masked_write(getattr(state, samples_field), mask, window, *index)
    seen = ql.masked_write(getattr(state, seen_field), mask, taken, *index)
    return state._replace(**{samples_field: samples, seen_field: seen})


def allocate(used, want, capacity):
    """(slot [B, n], made [B, n], used, lacked [B, n]): a new pool slot where ``want``."""
    made = want & (used < capacity)
    return used, made, used + made, want & ~made


def stage_one(pools, state, acting, cell, action, reward, test_bound):
    """Stage one of detection for every agent ([B, n] inputs): the reward joins the window of
    (cell, action) until that pair is flagged, and a rejecting test flags it. Returns the
    state and each agent's flag slot (-1: not flagged)."""
    flag = ql.read(state.flag, cell, action).astype(jnp.int32)
    sampling = acting & (flag < 0)
    window, fill, taken = windowed(pools, state.samples, state.seen, reward, cell, action)
    rejects = sampling & t_test_rejects(window, fill, test_bound, pools.critical,
                                        pools.min_samples)
    state = record(state, sampling, window, taken, "samples", "seen", cell, action)
    slot, made, n_flagged, lacked = allocate(state.n_flagged, rejects, pools.flag_slots)
    state = state._replace(flag=ql.masked_write(state.flag, made, slot, cell, action),
                           n_flagged=n_flagged, overflow=state.overflow + lacked)
    return state, jnp.where(made, slot, flag)


def stage_two(pools, state, sampling, cell, other, flag, reward, test_bound):
    """Stage two where ``sampling`` [B, n]: the reward joins the window of (flag slot, the
    other agent's cell), and a rejecting test augments (cell, other), its row a copy of Q_k."""
    flag = ql.clip_index(flag, pools.flag_slots)
    window_slot = ql.read(state.window_of, flag, other).astype(jnp.int32)
    slot, made, n_contexts, lacked = allocate(state.n_contexts, sampling & (window_slot < 0),
                                              pools.context_slots)
    state = state._replace(window_of=ql.masked_write(state.window_of, made, slot, flag, other),
                           n_contexts=n_contexts, overflow=state.overflow + lacked)
    window_slot = jnp.where(made, slot, window_slot)
    sampling = sampling & (window_slot >= 0)
    window_slot = ql.clip_index(window_slot, pools.context_slots)
    window, fill, taken = windowed(pools, state.context_samples, state.context_seen, reward,
                                   window_slot)
    rejects = sampling & t_test_rejects(window, fill, test_bound, pools.critical,
                                        pools.min_samples)
    state = record(state, sampling, window, taken, "context_samples", "context_seen",
                   window_slot)
    # ``sampling`` holds only contexts whose joint state is not augmented yet.
    row, made, n_augmented, lacked = allocate(state.n_augmented, rejects, pools.augment_rows)
    row = ql.clip_index(row, pools.augment_rows)
    return state._replace(row_of=ql.masked_write(state.row_of, made, row, cell, other),
                          augmented=ql.masked_write(state.augmented, made,
                                                    ql.read(state.q, cell), row),
                          n_augmented=n_augmented,
                          overflow=state.overflow + lacked)


def augmented_rows_at(state, env_state, others) -> jnp.ndarray:
    """[B, n, n - 1]: the augmented row of each agent's state with each other agent (-1: none,
    or that agent absorbed); ``others``: agent k's others by offset."""
    pos, active = env_state.pos, env_state.active
    rows = [jnp.where(active & active[:, other],
                      ql.read(state.row_of, pos, pos[:, other]).astype(jnp.int32), -1)
            for other in others]
    return jnp.stack(rows, -1)


def acting_values(state, env_state, rows, augment_rows: int) -> jnp.ndarray:
    """[B, n, 4]: the values each agent acts on: the elementwise minimum of its matching
    augmented ``rows`` [B, n, n - 1] (one match: its row), else its prior Q_k(s)."""
    matched = rows >= 0
    values = ql.read(state.augmented, ql.clip_index(rows[..., 0], augment_rows))
    for o in range(1, rows.shape[-1]):
        more = ql.read(state.augmented, ql.clip_index(rows[..., o], augment_rows))
        values = jnp.where(matched[..., o, None] & ~matched[..., :o].any(-1)[..., None],
                           more, jnp.where(matched[..., o, None],
                                           jnp.minimum(values, more), values))
    return jnp.where(matched.any(-1)[..., None], values, ql.read(state.q, env_state.pos))


def learned(state, acting, rows, td, pos, actions, learn_prior: str):
    """Step 4 (learning): every matching augmented row ``rows`` [B, n, n - 1] (-1: none)
    moves by its TD step ``td`` (reward, next max, terminal, alpha, gamma) where ``acting``;
    with ``learn_prior="on"``, Q_k where no row matched."""
    augment_rows = state.augmented.shape[2]
    for o in range(rows.shape[-1]):  # every matching row learns
        state = state._replace(augmented=ql.td_learned(
            state.augmented, acting & (rows[..., o] >= 0), *td,
            ql.clip_index(rows[..., o], augment_rows), actions))
    if learn_prior == "on":
        state = state._replace(q=ql.td_learned(state.q, acting & (rows < 0).all(-1), *td,
                                               pos, actions))
    return state


def detected(pools, state, acting, env_state, actions, reward, test_bound, others):
    """Steps 2 and 3 (detection) for every acting agent."""
    pos, active = env_state.pos, env_state.active
    state, flag = stage_one(pools, state, acting, pos, actions, reward, test_bound)
    # Each other active agent's context takes the sample; one whose joint state is augmented
    # already takes no more (its test can change nothing).
    for other in others:
        cells = pos[:, other]
        sampling = (acting & (flag >= 0) & active[:, other]
                    & (ql.read(state.row_of, pos, cells) < 0))
        state = only_where(sampling.any(-1), lambda state=state, sampling=sampling,
                           cells=cells: stage_two(pools, state, sampling, pos, cells, flag,
                                                  reward, test_bound), state)
    return state


def make_cq(tables, *, gamma: float, window: int, min_samples: int, significance: float,
            reward_noise: float, learn_prior: str, flag_capacity: int, context_capacity: int,
            augment_capacity: int, dtype) -> Learner:
    """CQ-learning for n agents (see the module docstring); ``gamma`` fixes the prior (the
    single-agent value iteration), so each gamma is its own program; the options' defaults
    live in ``learners.STATIC_OPTIONS``."""
    if learn_prior not in LEARN_PRIOR:
        raise ValueError(f"learn_prior={learn_prior!r}: use one of {', '.join(LEARN_PRIOR)}")
    n, n_cells, size = tables.n_agents, tables.n_cells, int(window)
    # Agent k's others, by offset: agent (k + o) % n for o = 1 .. n - 1 (two agents: the other).
    others = list(others_by_offset(n).T)
    if n_cells > INDEX_LIMIT:
        raise ValueError(f"cq indexes cells in 16 bits: {n_cells} cells is over {INDEX_LIMIT}")
    prior = jnp.asarray(prior_q(tables, gamma), dtype)
    bound = jnp.asarray(prior_reward(tables), dtype)
    critical = jnp.asarray(critical_values(size, significance), dtype)
    noisy = reward_noise > 0.0
    words_per_agent = 2 if noisy else 1
    flag_slots, context_slots, augment_rows = (int(flag_capacity), int(context_capacity),
                                               int(augment_capacity))
    pools = CqPools(size, critical, min_samples, flag_slots, context_slots, augment_rows)

    def init(keys, tables, hp):
        batch = keys.shape[0]
        zeros = lambda *shape, dt=dtype: jnp.zeros((batch, n, *shape), dt)  # noqa: E731
        minus = lambda *shape: jnp.full((batch, n, *shape), -1, INDEX_DTYPE)  # noqa: E731
        return CqState(q=jnp.broadcast_to(prior, (batch, *prior.shape)),
                       augmented=zeros(augment_rows, 4),
                       row_of=minus(n_cells, n_cells), samples=zeros(n_cells, 4, size),
                       seen=zeros(n_cells, 4, dt=jnp.int32), flag=minus(n_cells, 4),
                       window_of=minus(flag_slots, n_cells),
                       context_samples=zeros(context_slots, size),
                       context_seen=zeros(context_slots, dt=jnp.int32),
                       **{f: zeros(dt=jnp.int32) for f in ("n_flagged", "n_contexts",
                                                            "n_augmented", "overflow")})

    def act(state, tables, env_state, words, hp):
        words = words.reshape(words.shape[0], n, words_per_agent)
        rows = augmented_rows_at(state, env_state, others)
        matched = rows >= 0
        values = acting_values(state, env_state, rows, augment_rows)
        actions = epsilon_greedy(values, hp.epsilon[:, None], words[..., 0])
        coordinated = (matched.any(-1) & env_state.active).any(-1)
        row = rows[..., 0] if n == 2 else rows
        noise = ()
        if noisy:  # the step's reward noise, drawn now from the step's words
            unit = (words[..., 1].astype(dtype) + 0.5) * (1.0 / 4294967296.0)
            noise = reward_noise * jax.scipy.special.ndtri(unit)
        return actions, Decision(coordinated=coordinated, extra=(row, noise))

    def update(state, tables, env_state, actions, decision, next_env_state, result, hp, live,
               ended=None):
        row, noise = decision.extra
        pos, active = env_state.pos, env_state.active
        acting = active & live[:, None]
        reward = result.reward.astype(dtype) + (noise if noisy else 0.0)
        td = (reward, row_max(ql.read(state.q, next_env_state.pos)), result.reached,
              hp.alpha[:, None], hp.gamma[:, None])
        state = learned(state, acting, row[..., None] if n == 2 else row, td, pos, actions,
                        learn_prior)
        test_bound = bound[jnp.arange(n)[None, :], pos, actions]
        return detected(pools, state, acting, env_state, actions, reward, test_bound, others)

    def episode_counts(state):
        return jnp.concatenate([state.n_augmented, state.overflow], -1)

    static = {"gamma": gamma, "window": size, "min_samples": min_samples,
              "significance": significance, "reward_noise": reward_noise,
              "learn_prior": learn_prior, "flag_capacity": flag_slots,
              "context_capacity": context_slots,
              "augment_capacity": augment_rows}
    return Learner(name="cq", n_words=words_per_agent * n, init=init, act=act, update=update,
                   static=static, episode_counts=episode_counts,
                   value_counts={"q": n * n_cells * N_ACTIONS,
                                 "augmented": n * augment_rows * N_ACTIONS})
