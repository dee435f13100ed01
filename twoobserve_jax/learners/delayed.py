"""2observe's delayed GLA feedback (``gla_feedback`` return and return_baseline, docs/gla.md).

Every GLA decision is reinforced by its agent's discounted return from that step until the
agent's span closes: it consults its GLA with no other agent (out of sight, absorbed) or the
episode ends. The returns are accumulated online with an eligibility trace
(sum_t G_t e_t = sum_k r_k z_k, z_k = gamma z_{k-1} + e_k, e the decision's GLA gradient), scaled
by (1 - gamma) / MAX_STEP_REWARD into [-1, 1], and the GLA is updated once, when its span
closes, so every decision's gradient is taken at the same parameters. ``return_baseline``
subtracts the mean scaled return of all the agent's decisions in earlier spans.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from twoobserve_jax.world.dynamics import REWARD_COLLISION, REWARD_GOAL, REWARD_WALL

# The largest |reward| of one step (a goal; a collision plus a wall bump is 11).
MAX_STEP_REWARD = float(max(abs(REWARD_GOAL), abs(REWARD_COLLISION) + abs(REWARD_WALL)))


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
      elig: this step's eligibilities (like u, summed over the agent's pairs); in_span
        [B, n] (or [B, 1], shared by all agents): the agent's span is open; close: like
        in_span, it closes with this step.
      reward: [B, n] the step's rewards; gamma: [B] the discount.
    Returns:
      (the ascent direction, like u; the carried fields trace, gain and baseline, reset where
      the span closes)."""
    trace = jax.tree.map(lambda z, e: jnp.where(per_agent_value(in_span, z),
                                                per_lane(gamma, z) * z + e, 0.0),
                         state.trace, elig)
    gain = jax.tree.map(lambda g, z: jnp.where(per_agent_value(in_span, g),
                                               g + per_agent_value(reward, z) * z, 0.0),
                        state.gain, trace)
    scale = (1.0 - gamma) / MAX_STEP_REWARD
    direction = jax.tree.map(lambda g: per_lane(scale, g) * g, gain)
    reset = lambda v: jnp.where(per_agent_value(close, v), 0.0, v)  # noqa: E731
    baseline = ()
    if with_baseline:
        # sum_t (s G_t - b) e_t = s * gain - b * sum_t e_t
        old = state.baseline
        elig_sum = jax.tree.map(lambda a, e: jnp.where(per_agent_value(in_span, a), a + e, 0.0),
                                old.elig_sum, elig)
        discount = jnp.where(in_span, gamma[:, None] * old.discount + 1.0, 0.0)
        return_sum = jnp.where(in_span, old.return_sum + reward * discount, 0.0)
        decisions = jnp.where(in_span, old.decisions + 1.0, 0.0)
        direction = jax.tree.map(lambda d, a: d - per_agent_value(old.value, a) * a, direction,
                                 elig_sum)
        seen = old.seen + decisions * close
        mean = (old.value * old.seen + scale[:, None] * return_sum) / jnp.maximum(seen, 1.0)
        value = jnp.where(close, mean, old.value)
        baseline = Baseline(jax.tree.map(reset, elig_sum), reset(discount),
                            reset(return_sum), reset(decisions), value, seen)
    return direction, dict(trace=jax.tree.map(reset, trace), gain=jax.tree.map(reset, gain),
                           baseline=baseline)
