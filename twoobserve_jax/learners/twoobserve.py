"""2observe: independent Q-learners plus a GLA per agent that decides when to coordinate.

Per step (docs/rules.md, "Learners", 4):

1. each agent picks its preferred action epsilon-greedily from its ``il`` table;
2. only while both agents are active and in line of sight, each agent's GLA
   samples {0: don't coordinate, 1: coordinate} from x = features(own, other)
   and is updated by eq. (5) with feedback +1 if its choice matches the
   danger, -1 otherwise. Danger ``possible``: some joint action from the
   current cells collides (a static table); ``imminent``: the preferred
   actions collide;
3. if either GLA says coordinate the step is a coordination, and if the
   preferred actions would collide, one agent chosen uniformly keeps its
   action while the other takes its highest-Q action among those that do not
   collide with it (ties random). If none is safe, the literal rule keeps its own,
   which collides in ISR's dead-end alcoves; the default ``fallback="swap"``
   lets the other agent keep and the first take its best safe action instead
   (``fallback="keep"`` is the literal rule);
4. the Q tables learn from the executed actions.

Extensions (static options, the paper's rule the default): ``gla_network`` (a network of GLA
units instead of one, :mod:`twoobserve_jax.learners.glanet`), ``gla_optimizer`` (the learning rule,
an optax chain ending in eq. (5)'s bounded step, :func:`twoobserve_jax.learners.gla.make_optimizer`)
and
``gla_feedback``: ``danger`` (the paper's immediate +-1) or ``return``: every GLA decision is
reinforced by its agent's discounted return from that step until the GLA stops being
consulted (out of sight, an agent absorbed) or the episode ends, scaled by
(1 - gamma) / 20 into [-1, 1] (20 bounds a step's |reward|). The returns are accumulated
online with an eligibility trace (sum_t G_t e_t = sum_k r_k z_k, z_k = gamma z_{k-1} + e_k,
e the decision's GLA gradient), and the GLA is updated once, when its span closes, so
every decision's gradient is taken at the same parameters. ``return_baseline`` subtracts a
baseline from each decision's scaled return (REINFORCE's variance reduction): the mean scaled
return of all the agent's decisions in earlier spans.

Random words per agent per step: word 0 for epsilon-greedy; word 1 low 16
bits for the GLA's (decision unit's) draw, high 16 bits for the keeper (agent 0's) and the
tie among safe actions (agent 1's); a network's hidden units use 16 bits each of further
words.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from twoobserve_jax.learners import gla, glanet
from twoobserve_jax.learners.base import Decision, Learner, only_where
from twoobserve_jax.learners.features import make_feature_map
from twoobserve_jax.learners.qlearning import (CachedQ, argmax_random_ties, cache_rows,
                                               epsilon_greedy)
from twoobserve_jax.learners.tabular import independent_update
from twoobserve_jax.options import describe
from twoobserve_jax.primitives import rng
from twoobserve_jax.world.dynamics import (N_ACTIONS, REWARD_COLLISION, REWARD_GOAL, REWARD_WALL,
                                           pair_collides)
from twoobserve_jax.world.env import would_collide

DANGER_MODES = ("possible", "imminent")


FEEDBACKS = ("danger", "return", "return_baseline")
# The largest |reward| of one step (a goal; a collision plus a wall bump is 11).
MAX_STEP_REWARD = float(max(abs(REWARD_GOAL), abs(REWARD_COLLISION) + abs(REWARD_WALL)))


class TwoObserveState(NamedTuple):
    """q: [B, n, F, 4] own-cell Q tables; u: GLA parameters with leading [B, n] (the single
    GLA's [B, n, 2, dim]; a network's tuple of [B, n, width, 2, inputs] per layer);
    opt: the optax learning rule's state per lane and agent (() for eq. (5) itself);
    trace, gain: like u, the open span's eligibility trace and sum of r_k * trace
    (``gla_feedback="return"`` only, else ()); rows, start_rows: the Q rows at the current
    and start cells (``CachedQ``)."""

    q: jnp.ndarray
    u: Any
    opt: Any = ()
    trace: Any = ()
    gain: Any = ()
    baseline: Any = ()
    rows: Any = ()
    start_rows: Any = ()

    @property
    def cached_q(self) -> CachedQ:
        return CachedQ(self.q, self.rows, self.start_rows)


class Baseline(NamedTuple):
    """``gla_feedback="return_baseline"``: the open span's sums for the baseline, and the
    baseline itself, per lane and agent. elig_sum: like u, sum_t e_t; discount: [B, n]
    c_k = gamma c_{k-1} + 1; return_sum: [B, n] sum_t G_t = sum_k r_k c_k (unscaled);
    decisions: [B, n] decisions in the span; value: [B, n] the baseline b, the mean scaled
    return of all decisions in earlier spans; seen: [B, n] how many those were."""

    elig_sum: Any
    discount: jnp.ndarray
    return_sum: jnp.ndarray
    decisions: jnp.ndarray
    value: jnp.ndarray
    seen: jnp.ndarray


class GlaStep(NamedTuple):
    """consulted: [B] bool, the GLAs were asked this step; record: [B, n, units] int32 their
    units' samples (the decision first; 0 when not consulted); beta: [B, n] float32 the danger
    feedback; x: [B, n, dim] their inputs."""

    consulted: jnp.ndarray
    record: jnp.ndarray
    beta: jnp.ndarray
    x: jnp.ndarray

    @property
    def choice(self) -> jnp.ndarray:
        """[B, n] int32 the decisions (1: coordinate)."""
        return self.record[..., 0]


FALLBACKS = ("swap", "keep")


def best_safe_action(mover, q_rows, tables, env_state, preferred, tie_field):
    """For agent ``mover`` [B] (the other agent keeps its preferred action), its highest-Q
    action among those that do not collide, ties broken by tie_field. Returns (action [B],
    whether any action is safe [B]). Both agents are active (coordination happens only
    then), so the pair rule is applied to the mover's 4 candidate cells directly."""
    pos = env_state.pos
    mover_is_0 = mover == 0
    mover_pos = jnp.where(mover_is_0, pos[:, 0], pos[:, 1])
    keeper_pos = jnp.where(mover_is_0, pos[:, 1], pos[:, 0])
    keeper_action = jnp.where(mover_is_0, preferred[:, 1], preferred[:, 0])
    keeper_cell = tables.next_cell[keeper_pos, keeper_action][:, None]
    candidates = tables.next_cell[mover_pos]  # [B, 4]: the mover's cell for each action
    collides = pair_collides(tables.is_goal, mover_pos[:, None], keeper_pos[:, None],
                             candidates, keeper_cell, True, True)
    safe = ~collides
    mover_rows = jnp.where(mover_is_0[:, None], q_rows[:, 0], q_rows[:, 1])
    best = argmax_random_ties(mover_rows, tie_field, allowed=safe)
    return best, safe[:, 0] | safe[:, 1] | safe[:, 2] | safe[:, 3]


def coordinate(q_rows, tables, env_state, preferred, keeper_field, tie_field,
               fallback: str = "swap"):
    """The coordination mechanism for two agents, per lane. Returns the actions [B, 2].

    One agent, chosen uniformly by keeper_field [B] (its lowest bit is the keeper), keeps
    its preferred action; the other takes its highest-Q action (q_rows [B, 2, 4]) among
    those that do not collide with it, ties broken by tie_field [B]. If none is safe
    (the keeper walks into a dead end the other stands in), ``fallback`` decides:
    ``swap`` (default) lets the other keep its action and the first agent take its best
    safe action instead, so a coordinated step never collides; ``keep`` is the literal
    rule, the other keeps its own action."""
    keeper = (keeper_field & 1).astype(jnp.int32)
    other = 1 - keeper
    agents = jnp.arange(2)[None, :]
    first, first_safe = best_safe_action(other, q_rows, tables, env_state, preferred, tie_field)
    actions = jnp.where((agents == other[:, None]) & first_safe[:, None], first[:, None], preferred)
    if fallback == "swap":
        second, second_safe = best_safe_action(keeper, q_rows, tables, env_state, preferred,
                                               tie_field)
        use_second = ~first_safe & second_safe
        actions = jnp.where((agents == keeper[:, None]) & use_second[:, None], second[:, None],
                            actions)
    return actions


def consulted_at(tables, env_state) -> jnp.ndarray:
    """[B] bool: the GLAs are consulted in this state (both agents active and in sight)."""
    pos = env_state.pos
    return env_state.active[:, 0] & env_state.active[:, 1] & tables.sight[pos[:, 0], pos[:, 1]]


def per_lane(mask, leaf):
    """A [B] value shaped to broadcast against a [B, ...] leaf."""
    return mask.reshape(mask.shape + (1,) * (leaf.ndim - 1))


def per_agent_value(value, leaf):
    """A [B, n] value shaped to broadcast against a [B, n, ...] leaf."""
    return value.reshape(value.shape + (1,) * (leaf.ndim - 2))


def delayed_feedback(state, elig, in_span, close, reward, gamma, with_baseline: bool):
    """The delayed feedback's online sums for one step (``gla_feedback`` return or
    return_baseline, docs/gla.md).

    Args:
      state: the TwoObserveState before the step (its trace, gain and baseline).
      elig: this step's eligibilities (like u); in_span [B]: the lane's span is open;
      close [B]: the span closes with this step; reward [B, n]; gamma [B].
    Returns:
      (the ascent direction, like u; the carried fields trace, gain and baseline, reset where
      the span closes)."""
    trace = jax.tree.map(lambda z, e: jnp.where(per_lane(in_span, z),
                                                per_lane(gamma, z) * z + e, 0.0),
                         state.trace, elig)
    gain = jax.tree.map(lambda g, z: jnp.where(per_lane(in_span, g),
                                               g + per_agent_value(reward, z) * z, 0.0),
                        state.gain, trace)
    scale = (1.0 - gamma) / MAX_STEP_REWARD
    direction = jax.tree.map(lambda g: per_lane(scale, g) * g, gain)
    reset = lambda v: jnp.where(per_lane(close, v), 0.0, v)  # noqa: E731
    baseline = ()
    if with_baseline:
        # sum_t (s G_t - b) e_t = s * gain - b * sum_t e_t
        old = state.baseline
        span = in_span[:, None]
        elig_sum = jax.tree.map(lambda a, e: jnp.where(per_lane(in_span, a), a + e, 0.0),
                                old.elig_sum, elig)
        discount = jnp.where(span, gamma[:, None] * old.discount + 1.0, 0.0)
        return_sum = jnp.where(span, old.return_sum + reward * discount, 0.0)
        decisions = jnp.where(span, old.decisions + 1.0, 0.0)
        direction = jax.tree.map(lambda d, a: d - per_agent_value(old.value, a) * a, direction,
                                 elig_sum)
        seen = old.seen + decisions * close[:, None]
        mean = (old.value * old.seen + scale[:, None] * return_sum) / jnp.maximum(seen, 1.0)
        value = jnp.where(close[:, None], mean, old.value)
        baseline = Baseline(jax.tree.map(reset, elig_sum), reset(discount),
                            reset(return_sum), reset(decisions), value, seen)
    return direction, dict(trace=jax.tree.map(reset, trace), gain=jax.tree.map(reset, gain),
                           baseline=baseline)


def make_twoobserve(tables, *, danger: str, features, fallback: str, gla_network,
                    gla_optimizer, gla_feedback: str, dtype) -> Learner:
    """2observe for two agents; ``danger`` in DANGER_MODES, ``features`` a feature-map name or a
    :class:`~twoobserve_jax.learners.features.FeatureMap`, ``fallback`` in FALLBACKS (see
    :func:`coordinate`), ``gla_network`` 'single' or layer widths ('4-1'), ``gla_optimizer`` a
    name in :data:`twoobserve_jax.learners.gla.OPTIMIZERS` or an optax transformation,
    ``gla_feedback`` in FEEDBACKS, ``dtype`` the arithmetic of the Q tables and GLA parameters (the
    initial parameters are drawn in float32 and converted, so both arithmetics start alike). Their
    defaults live in ``learners.STATIC_OPTIONS``; ``learners.make_learner`` applies them."""
    if tables.n_agents != 2:
        raise ValueError(f"2observe is defined for two agents; this map has {tables.n_agents}")
    if danger not in DANGER_MODES:
        raise ValueError(f"unknown danger mode {danger!r}: use one of {', '.join(DANGER_MODES)}")
    if fallback not in FALLBACKS:
        raise ValueError(f"unknown fallback {fallback!r}: use one of {', '.join(FALLBACKS)}")
    if gla_feedback not in FEEDBACKS:
        raise ValueError(f"unknown gla_feedback {gla_feedback!r}: use one of "
                         f"{', '.join(FEEDBACKS)}")
    feature_map = make_feature_map(features, tables)
    model = glanet.make_gla_model(gla_network, feature_map.dim)
    gla.check_optimizer(gla_optimizer)  # a bad name fails here, not in a trace
    fused_eq5 = isinstance(gla_optimizer, str) and gla_optimizer == "eq5"
    delayed = gla_feedback in ("return", "return_baseline")
    with_baseline = gla_feedback == "return_baseline"
    n, n_cells = 2, tables.n_cells
    extra_words = model.n_units // 2  # 16-bit fields for the hidden units, two per word
    words_per_agent = 2 + extra_words
    per_agent = lambda f, *axes: jax.vmap(jax.vmap(f, *axes), *axes)  # noqa: E731  [B, n, ...]

    def per_agent_hp(f, n_args):
        """f(*args, *hp) over [B, n] args and [B] hyperparameters."""
        def with_hp(*values):
            return jax.vmap(jax.vmap(f, (0,) * n_args + (None,) * (len(values) - n_args)),
                            (0,) * len(values))(*values)
        return with_hp

    def optimizer_init(u, lam, K, L):
        return gla.make_optimizer(gla_optimizer, lam, K, L).init(u)

    def optimizer_step(u, opt, direction, lam, K, L):
        import optax

        tx = gla.make_optimizer(gla_optimizer, lam, K, L)
        updates, opt = tx.update(jax.tree.map(jnp.negative, direction), opt, u)
        return optax.apply_updates(u, updates), opt

    def init(keys, tables, hp):
        u = jax.vmap(lambda key: jax.vmap(model.init)(jax.random.split(key, n)))(keys)
        u = jax.tree.map(lambda leaf: leaf.astype(dtype), u)
        opt = () if fused_eq5 else per_agent_hp(optimizer_init, 1)(u, hp.lam, hp.K, hp.L)
        zeros = (lambda: jax.tree.map(jnp.zeros_like, u)) if delayed else (lambda: ())
        per_agent_zeros = lambda: jnp.zeros((keys.shape[0], n), dtype)  # noqa: E731
        baseline = Baseline(zeros(), *(per_agent_zeros() for _ in range(5))) \
            if with_baseline else ()
        q = jnp.zeros((keys.shape[0], n, n_cells, N_ACTIONS), dtype)
        start = jnp.broadcast_to(tables.start, (keys.shape[0], n))
        cached = cache_rows(q, start, start)
        return TwoObserveState(q=q, u=u, opt=opt, trace=zeros(), gain=zeros(), baseline=baseline,
                               rows=cached.rows, start_rows=cached.start_rows)

    def sync(state, tables, env_state):
        start = jnp.broadcast_to(tables.start, env_state.pos.shape)
        cached = cache_rows(state.q, env_state.pos, start)
        return state._replace(rows=cached.rows, start_rows=cached.start_rows)

    def gla_fields(words):
        """[B, n, units] 16-bit fields: word 1's low half for the decision unit, then the
        extra words' halves for hidden units."""
        fields = [rng.low16(words[..., 1])]
        for w in range(extra_words):
            fields += [rng.low16(words[..., 2 + w]), rng.high16(words[..., 2 + w])]
        return jnp.stack(fields[:model.n_units], -1)

    def act(state, tables, env_state, words, hp):
        pos = env_state.pos
        words = words.reshape(pos.shape[0], n, words_per_agent)
        rows = state.rows
        preferred = epsilon_greedy(rows, hp.epsilon[:, None], words[..., 0])
        consulted = consulted_at(tables, env_state)
        x = per_agent(feature_map.fn, (None, 0, 0))(tables, pos, pos[:, ::-1])
        record = only_where(consulted, lambda: per_agent(model.sample)(
            state.u, x, gla_fields(words)) * consulted[:, None, None], 0)
        choice = record[..., 0] == 1
        clash = would_collide(tables, env_state, preferred)
        if danger == "possible":
            in_danger = tables.collision_possible[pos[:, 0], pos[:, 1]]
        else:
            in_danger = clash
        beta = jnp.where(choice == in_danger[:, None], 1.0, -1.0).astype(dtype)
        coordinated = choice[:, 0] | choice[:, 1]
        resolve = coordinated & clash
        resolved = only_where(resolve, lambda: coordinate(
            rows, tables, env_state, preferred, rng.high16(words[:, 0, 1]),
            rng.high16(words[:, 1, 1]), fallback), preferred)
        actions = jnp.where(resolve[:, None], resolved, preferred)
        step = GlaStep(consulted=consulted, record=record, beta=beta, x=x)
        return actions, Decision(coordinated=coordinated, extra=step)

    def learn(state, direction, mask, hp):
        """Apply the learning rule with ascent ``direction`` (like u) where ``mask`` [B]."""
        if fused_eq5:
            new_u = jax.tree.map(lambda u, d: gla.eq5_step(u, d, per_lane(hp.lam, u),
                                                           per_lane(hp.K, u), per_lane(hp.L, u)),
                                 state.u, direction)
            new_opt = ()
        else:
            new_u, new_opt = per_agent_hp(optimizer_step, 3)(state.u, state.opt, direction,
                                                             hp.lam, hp.K, hp.L)
        keep = lambda new, old: jnp.where(per_lane(mask, old), new, old)  # noqa: E731
        return jax.tree.map(keep, new_u, state.u), jax.tree.map(keep, new_opt, state.opt)

    def update(state, tables, env_state, actions, decision, next_env_state, result, hp, live,
               ended=None):
        cached = independent_update(state.cached_q, env_state.pos, actions, next_env_state.pos,
                                    jnp.broadcast_to(tables.start, actions.shape), env_state,
                                    result, hp, live, ended)
        q = dict(q=cached.q, rows=cached.rows, start_rows=cached.start_rows)
        step = decision.extra
        in_span = step.consulted & live
        # Read only where a lane is in its span (the trace and gain are zeroed elsewhere).
        elig = only_where(in_span, lambda: per_agent_hp(
            lambda u, x, r, L: glanet.eligibility(model, u, x, r, L), 3)(
                state.u, step.x, step.record, hp.L), 0)
        if not delayed:
            def updated():
                direction = jax.tree.map(lambda e: per_agent_value(step.beta, e) * e, elig)
                return learn(state, direction, in_span, hp)

            u, opt = only_where(in_span, updated, (state.u, state.opt))
            return TwoObserveState(**q, u=u, opt=opt)
        ended = result.done if ended is None else ended
        close = in_span & (ended | ~consulted_at(tables, next_env_state))
        direction, carried = delayed_feedback(state, elig, in_span, close,
                                              result.reward.astype(dtype), hp.gamma,
                                              with_baseline)
        u, opt = learn(state, direction, close, hp)
        return TwoObserveState(**q, u=u, opt=opt, **carried)

    static = {"danger": danger, "features": feature_map.name, "fallback": fallback,
              "gla_network": model.name, "gla_optimizer": describe(gla_optimizer),
              "gla_feedback": gla_feedback}
    return Learner(name="2observe", n_words=words_per_agent * n, init=init, act=act,
                   update=update, sync=sync, static=static,
                   value_counts={"q": n * n_cells * N_ACTIONS, "gla": n * model.n_params})
