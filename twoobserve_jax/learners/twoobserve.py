"""2observe: independent Q-learners plus a GLA per agent that decides when to coordinate.

Per step (docs/rules.md, "Learners", 4, and "n agents"):

1. each agent picks its preferred action epsilon-greedily from its ``il`` table;
2. agent k consults its GLA once for every other active agent j in its line of sight: it
   samples a_kj in {0: don't coordinate, 1: coordinate} from x = features(k's cell, j's cell),
   and each sample is reinforced by eq. (5) with its own feedback, +1 if it matches the pair's
   danger, -1 otherwise (the terms of one step add up). Danger ``possible``: some joint action
   of the pair collides from its cells (a static table); ``imminent``: the pair's preferred
   actions collide;
3. the pair {k, j} coordinates if a_kj or a_jk says so, and the step is a coordination if any
   pair does. Where the preferred actions of a coordinating pair would collide, the
   coordinating agents are visited in a uniformly random order (:func:`pairs.coordinate`):
   the first keeps its action, each later one keeps its own or takes its highest-Q action that
   collides with none of its partners fixed before it (ties random). If none is safe, the
   literal rule (``fallback="keep"``) keeps its own, which collides in ISR's dead-end alcoves;
   the default ``fallback="swap"`` keeps it too and lets its fixed partners move aside instead.
   With two agents: one agent chosen uniformly keeps, the other moves aside;
4. the Q tables learn from the executed actions.

Extensions (static options, the paper's rule the default): ``gla_network`` (a network of GLA
units instead of one, :mod:`twoobserve_jax.learners.glanet`), ``gla_optimizer`` (the learning
rule, an optax chain ending in eq. (5)'s bounded step,
:func:`twoobserve_jax.learners.gla.make_optimizer`) and ``gla_feedback``: ``danger`` (the paper's
immediate +-1), ``return`` or ``return_baseline`` (each decision reinforced by its agent's
discounted return, :mod:`twoobserve_jax.learners.delayed`). Each works per pair.

Random words per agent per step, read as 16-bit fields (low half first): word 0 for
epsilon-greedy; field 0 (word 1's low half) for the first pair's decision unit, field 1 for
the agent's tie among safe actions (two agents: agent 0's field 1 picks the keeper, agent 1's
the tie), then the first pair's hidden units, then each further pair's units; with more than
two agents, one last field orders the agents for the coordination mechanism.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax.learners import gla, glanet, pairs
from twoobserve_jax.learners.base import Decision, Learner, only_where
from twoobserve_jax.learners.delayed import (Baseline, delayed_feedback, per_agent_value,
                                             per_lane)
from twoobserve_jax.learners.features import make_feature_map
from twoobserve_jax.learners.qlearning import CachedQ, cache_rows, epsilon_greedy
from twoobserve_jax.learners.tabular import independent_update
from twoobserve_jax.options import describe
from twoobserve_jax.primitives import rng
from twoobserve_jax.world.dynamics import N_ACTIONS, others_by_offset

DANGER_MODES = ("possible", "imminent")
FEEDBACKS = ("danger", "return", "return_baseline")
FALLBACKS = ("swap", "keep")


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


class GlaStep(NamedTuple):
    """Per agent k and pair p (agent (k + p + 1) % n): consulted: [B, n, n - 1] bool, k
    consulted its GLA about that agent this step; record: [B, n, n - 1, units] int32 the
    units' samples (the decision first; 0 when not consulted); beta: [B, n, n - 1] the danger
    feedback; x: [B, n, n - 1, dim] the inputs."""

    consulted: jnp.ndarray
    record: jnp.ndarray
    beta: jnp.ndarray
    x: jnp.ndarray

    @property
    def choice(self) -> jnp.ndarray:
        """[B, n, n - 1] int32 the decisions (1: coordinate)."""
        return self.record[..., 0]


class FieldLayout(NamedTuple):
    """Where an agent's 16-bit fields sit (see the module docstring). words: words per agent;
    units: [n - 1, units] the field of each pair's units; order: the ordering field (None for
    two agents, whose keeper is agent 0's tie field)."""

    words: int
    units: np.ndarray
    order: int | None


def field_layout(n: int, n_units: int) -> FieldLayout:
    """The fields of n agents with ``n_units`` GLA units each (two agents: words 0 and 1 as
    the paper's rule reads them, a network's hidden units in further words)."""
    first = [0] + list(range(2, n_units + 1))
    rest = [[n_units + 1 + p * n_units + u for u in range(n_units)] for p in range(n - 2)]
    units = np.asarray([first] + rest, np.int32)
    order = None if n == 2 else 1 + (n - 1) * n_units
    n_fields = 1 + (n - 1) * n_units + (0 if n == 2 else 1)
    return FieldLayout(1 + (n_fields + 1) // 2, units, order)


def fields_of(words) -> jnp.ndarray:
    """[B, n, 2 (W - 1)] the 16-bit fields of words [B, n, W] past word 0, low half first."""
    fields = jnp.stack([rng.low16(words[..., 1:]), rng.high16(words[..., 1:])], -1)
    return fields.reshape(*words.shape[:-1], -1)


def resolution_fields(fields, layout: FieldLayout):
    """(visit order [B, n], tie fields [B, n]) for the coordination mechanism. Two agents:
    agent 0's field 1 picks the first visited (the keeper), agent 1's breaks both agents' ties;
    more: each agent its own tie field, and the order sorts the agents by their order field
    (equal fields by index)."""
    n = fields.shape[1]
    ties = fields[..., 1]
    if layout.order is None:
        keeper = (ties[:, 0] & 1).astype(jnp.int32)
        return jnp.stack([keeper, 1 - keeper], -1), jnp.broadcast_to(ties[:, 1:], ties.shape)
    keys = fields[..., layout.order].astype(jnp.int32) * n + jnp.arange(n)[None, :]
    # The sort by ranks (each agent's count of smaller keys; the keys are distinct): elementwise
    # over n x n pairs, where XLA's sort would be a kernel of its own.
    rank = (keys[:, None, :] < keys[:, :, None]).sum(-1)  # [B, n]: agent k's place
    agents = jnp.arange(n, dtype=jnp.int32)
    order = (jnp.where(rank[:, None, :] == agents[None, :, None], agents[None, None, :], 0)
             .sum(-1))  # [B, n]: the agent in each place
    return order.astype(jnp.int32), ties


def consulted_pairs(tables, env_state, others) -> jnp.ndarray:
    """[B, n, n - 1] bool: agent k consults its GLA about its pair p (both active, in sight)."""
    pos, active = env_state.pos, env_state.active
    return active[:, :, None] & active[:, others] & tables.sight[pos[:, :, None], pos[:, others]]


def over_pairs(f, pair_args: int):
    """f(agent_arg, *pair_args, *lane_args) over a [B, n, ...] agent-level argument, then
    ``pair_args`` [B, n, n - 1, ...] ones, then [B] lane-level ones."""
    def mapped(*values):
        lane = len(values) - 1 - pair_args
        inner = jax.vmap(f, (None,) + (0,) * pair_args + (None,) * lane)
        middle = jax.vmap(inner, (0,) * (1 + pair_args) + (None,) * lane)
        return jax.vmap(middle, (0,) * len(values))(*values)
    return mapped


def summed_over_pairs(weights, elig):
    """Each agent's step direction: its pairs' eligibilities ([B, n, n - 1, ...] leaves)
    weighted by ``weights`` [B, n, n - 1] and added up; with one pair, the one term as it is
    (two agents keep the two-agent rule's bits)."""
    if weights.shape[-1] == 1:
        return jax.tree.map(lambda e: per_agent_value(weights[..., 0], e[:, :, 0])
                            * e[:, :, 0], elig)
    return jax.tree.map(lambda e: (weights.reshape(weights.shape + (1,) * (e.ndim - 3))
                                   * e).sum(2), elig)


def per_agent_hp(f, n_args):
    """f(*args, *hp) over [B, n] args and [B] hyperparameters."""
    def with_hp(*values):
        return jax.vmap(jax.vmap(f, (0,) * n_args + (None,) * (len(values) - n_args)),
                        (0,) * len(values))(*values)
    return with_hp


class LearningRule:
    """The GLA's learning rule: eq. (5) itself (``eq5``, fused) or an optax chain ending in its
    bounded step (:func:`twoobserve_jax.learners.gla.make_optimizer`), per lane and agent."""

    def __init__(self, gla_optimizer):
        self.gla_optimizer = gla_optimizer
        self.fused_eq5 = isinstance(gla_optimizer, str) and gla_optimizer == "eq5"

    def init(self, u, hp):
        """The rule's state for parameters u ([B, n, ...] leaves): () for eq. (5)."""
        if self.fused_eq5:
            return ()
        return per_agent_hp(lambda u, lam, K, L: gla.make_optimizer(
            self.gla_optimizer, lam, K, L).init(u), 1)(u, hp.lam, hp.K, hp.L)

    def apply(self, u, opt, direction, mask, hp):
        """(u, opt) after a step with ascent ``direction`` (like u) where ``mask`` [B, n]."""
        if self.fused_eq5:
            new_u = jax.tree.map(lambda u, d: gla.eq5_step(u, d, per_lane(hp.lam, u),
                                                           per_lane(hp.K, u), per_lane(hp.L, u)),
                                 u, direction)
            new_opt = ()
        else:
            new_u, new_opt = per_agent_hp(self._optax_step, 3)(u, opt, direction, hp.lam, hp.K,
                                                                hp.L)
        keep = lambda new, old: jnp.where(per_agent_value(mask, old), new, old)  # noqa: E731
        return jax.tree.map(keep, new_u, u), jax.tree.map(keep, new_opt, opt)

    def _optax_step(self, u, opt, direction, lam, K, L):
        import optax

        tx = gla.make_optimizer(self.gla_optimizer, lam, K, L)
        updates, opt = tx.update(jax.tree.map(jnp.negative, direction), opt, u)
        return optax.apply_updates(u, updates), opt


def check_options(danger: str, fallback: str, gla_feedback: str) -> None:
    if danger not in DANGER_MODES:
        raise ValueError(f"unknown danger mode {danger!r}: use one of {', '.join(DANGER_MODES)}")
    if fallback not in FALLBACKS:
        raise ValueError(f"unknown fallback {fallback!r}: use one of {', '.join(FALLBACKS)}")
    if gla_feedback not in FEEDBACKS:
        raise ValueError(f"unknown gla_feedback {gla_feedback!r}: use one of "
                         f"{', '.join(FEEDBACKS)}")


class PairGla(NamedTuple):
    """The static parts of 2observe's GLAs: the automaton (``glanet`` model), the feature map
    over pairs ([B, n, n - 1] cells -> [B, n, n - 1, dim]), each agent's others by offset, the
    fields' layout, the danger mode, the arithmetic and the learning rule."""

    model: Any
    features: Any
    others: np.ndarray
    layout: FieldLayout
    danger: str
    dtype: Any
    rule: LearningRule


def gla_step(g: PairGla, state, tables, env_state, fields, preferred):
    """The GLAs' samples and danger feedback for every consulted pair, and the pairs whose
    preferred actions clash ([B, n, n])."""
    pos, others = env_state.pos, g.others
    consulted = consulted_pairs(tables, env_state, others)
    other = pos[:, others]
    own = jnp.broadcast_to(pos[:, :, None], other.shape)
    x = g.features(tables, own, other)
    record = only_where(consulted.any((1, 2)), lambda: over_pairs(g.model.sample, 2)(
        state.u, x, fields[..., g.layout.units]) * consulted[..., None], 0)
    clash = pairs.clashing_pairs(tables, env_state, preferred)
    if g.danger == "possible":
        in_danger = tables.collision_possible[own, other]
    else:
        in_danger = jnp.take_along_axis(clash, jnp.asarray(others)[None], 2)
    beta = jnp.where((record[..., 0] == 1) == in_danger, 1.0, -1.0).astype(g.dtype)
    return GlaStep(consulted=consulted, record=record, beta=beta, x=x), clash


def choose_actions(g: PairGla, fallback: str, state, tables, env_state, words, hp):
    """2observe's act (steps 1-3 of the module docstring): the executed actions [B, n] and
    the Decision (coordinated [B], the step's GlaStep)."""
    n = env_state.pos.shape[1]
    words = words.reshape(env_state.pos.shape[0], n, g.layout.words)
    fields = fields_of(words)
    rows = state.rows
    preferred = epsilon_greedy(rows, hp.epsilon[:, None], words[..., 0])
    step, clash = gla_step(g, state, tables, env_state, fields, preferred)
    says = step.choice == 1
    coordinated = says.any((1, 2))  # some pair coordinates: some sample says so
    coordinating = pairs.pair_matrix(says, g.others)
    coordinating = coordinating | coordinating.transpose(0, 2, 1)
    # two agents: their one pair coordinates and clashes
    resolve = coordinated & clash[:, 0, 1] if n == 2 else (coordinating & clash).any((1, 2))

    def resolved():
        order, ties = resolution_fields(fields, g.layout)
        return pairs.coordinate(tables, env_state, preferred, rows, coordinating, order,
                                ties, fallback)

    actions = jnp.where(resolve[:, None], only_where(resolve, resolved, preferred),
                        preferred)
    return actions, Decision(coordinated=coordinated, extra=step)


def gla_learned(g: PairGla, gla_feedback: str, state, tables, step: GlaStep, next_env_state,
                result, hp, live, ended):
    """The GLAs' step (eq. (5) through the learning rule) after a step: (u, opt, the delayed
    feedback's carried fields, {} for the immediate danger feedback)."""
    n = step.consulted.shape[1]
    in_span = step.consulted.any(-1) & live[:, None]  # [B, n]
    # Read only where a lane is in its span (the trace and gain are zeroed elsewhere).
    elig = only_where(in_span.any(-1), lambda: over_pairs(
        lambda u, x, r, L: glanet.eligibility(g.model, u, x, r, L), 2)(
            state.u, step.x, step.record, hp.L), 0)
    if gla_feedback == "danger":
        def updated():
            weights = jnp.where(step.consulted, step.beta, 0.0) if n > 2 else step.beta
            return g.rule.apply(state.u, state.opt, summed_over_pairs(weights, elig),
                                in_span, hp)

        u, opt = only_where(in_span.any(-1), updated, (state.u, state.opt))
        return u, opt, {}
    ended = result.done if ended is None else ended
    still = consulted_pairs(tables, next_env_state, g.others).any(-1)
    close = in_span & (ended[:, None] | ~still)
    weights = step.consulted.astype(g.dtype)
    elig = jax.tree.map(lambda e: e[:, :, 0], elig) if n == 2 else \
        summed_over_pairs(weights, elig)
    # Two agents share their span: given as [B, 1], as the two-agent rule computes it.
    spans = (in_span[:, :1], close[:, :1]) if n == 2 else (in_span, close)
    direction, carried = delayed_feedback(state, elig, *spans, result.reward.astype(g.dtype),
                                          hp.gamma, gla_feedback == "return_baseline")
    u, opt = g.rule.apply(state.u, state.opt, direction, close, hp)
    return u, opt, carried


def make_twoobserve(tables, *, danger: str, features, fallback: str, gla_network,
                    gla_optimizer, gla_feedback: str, dtype) -> Learner:
    """2observe for n agents; ``danger`` in DANGER_MODES, ``features`` a feature-map name or a
    :class:`~twoobserve_jax.learners.features.FeatureMap`, ``fallback`` in FALLBACKS (see
    :func:`pairs.coordinate`), ``gla_network`` 'single' or layer widths ('4-1'),
    ``gla_optimizer`` a name in :data:`twoobserve_jax.learners.gla.OPTIMIZERS` or an optax
    transformation, ``gla_feedback`` in FEEDBACKS, ``dtype`` the arithmetic of the Q tables and
    GLA parameters (the initial parameters are drawn in float32 and converted, so both
    arithmetics start alike). Their defaults live in ``learners.STATIC_OPTIONS``;
    ``learners.make_learner`` applies them."""
    check_options(danger, fallback, gla_feedback)
    feature_map = make_feature_map(features, tables)
    model = glanet.make_gla_model(gla_network, feature_map.dim)
    gla.check_optimizer(gla_optimizer)  # a bad name fails here, not in a trace
    delayed = gla_feedback in ("return", "return_baseline")
    with_baseline = gla_feedback == "return_baseline"
    n, n_cells = tables.n_agents, tables.n_cells
    g = PairGla(model=model,
                features=jax.vmap(jax.vmap(jax.vmap(feature_map.fn, (None, 0, 0)),
                                           (None, 0, 0)), (None, 0, 0)),
                others=others_by_offset(n), layout=field_layout(n, model.n_units),
                danger=danger, dtype=dtype, rule=LearningRule(gla_optimizer))

    def init(keys, tables, hp):
        u = jax.vmap(lambda key: jax.vmap(model.init)(jax.random.split(key, n)))(keys)
        u = jax.tree.map(lambda leaf: leaf.astype(dtype), u)
        opt = g.rule.init(u, hp)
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

    def act(state, tables, env_state, words, hp):
        return choose_actions(g, fallback, state, tables, env_state, words, hp)

    def update(state, tables, env_state, actions, decision, next_env_state, result, hp, live,
               ended=None):
        cached = independent_update(state.cached_q, env_state.pos, actions, next_env_state.pos,
                                    jnp.broadcast_to(tables.start, actions.shape), env_state,
                                    result, hp, live, ended)
        u, opt, carried = gla_learned(g, gla_feedback, state, tables, decision.extra,
                                      next_env_state, result, hp, live, ended)
        return TwoObserveState(q=cached.q, rows=cached.rows, start_rows=cached.start_rows,
                               u=u, opt=opt, **carried)

    static = {"danger": danger, "features": feature_map.name, "fallback": fallback,
              "gla_network": model.name, "gla_optimizer": describe(gla_optimizer),
              "gla_feedback": gla_feedback}
    return Learner(name="2observe", n_words=g.layout.words * n, init=init, act=act,
                   update=update, sync=sync, static=static,
                   value_counts={"q": n * n_cells * N_ACTIONS, "gla": n * model.n_params})
