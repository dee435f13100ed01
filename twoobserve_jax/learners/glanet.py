"""What decides "coordinate?": one GLA (the paper) or a feed-forward network of GLA units.

A :class:`GlaModel` is the interface the 2observe learner uses, for one agent and one
decision (vmap it over agents and lanes):

- ``init(key) -> params`` (a pytree);
- ``sample(params, x [dim], fields [n_units] uint32 16-bit) -> record [n_units] int32``:
  every unit's binary output, the decision (1: coordinate) first, then the hidden units
  layer by layer;
- ``log_prob(params, x, record) -> scalar``: ln of the probability of the whole record,
  differentiable in ``params`` and in ``x``.

A unit is a two-action Boltzmann GLA (:mod:`twoobserve_jax.learners.gla`). In a network, layer 0
sees the features x; every later layer sees the previous layer's binary outputs plus a bias 1;
the last layer is the single decision unit. As in Williams' REINFORCE networks, every unit
is reinforced by the same feedback: ln P(record) is the sum of the units' ln g, so eq. (5)
applied to the whole parameter pytree is each unit's own eq. (5).

The output unit always draws from ``fields[0]`` (the paper's single GLA draws from the same
bits), the hidden units from ``fields[1:]``; a network made of its output unit alone is
therefore exactly the single GLA (tested).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp

from twoobserve_jax.learners import gla
from twoobserve_jax.primitives import rng


class GlaModel(NamedTuple):
    """name: as configured ('single', '1', '4-1'); n_units: units (random fields per decision);
    n_params: learned values per agent."""

    name: str
    n_units: int
    n_params: int
    init: Callable
    sample: Callable
    log_prob: Callable


def _decide(p_coordinate, field16):
    return rng.below(field16, p_coordinate).astype(jnp.int32)


def single_gla(dim: int) -> GlaModel:
    """The paper's GLA: params u [2, dim]."""

    def init(key):
        return gla.init(key, 2, dim)

    def sample(u, x, fields):
        return _decide(gla.probabilities(u, x)[gla.COORDINATE], fields[0])[None]

    def log_prob(u, x, record):
        return gla.log_prob(u, x, record[0])

    return GlaModel("single", 1, 2 * dim, init, sample, log_prob)


def parse_widths(spec) -> tuple[int, ...]:
    """Layer widths from '4-1', '1' or a sequence (4, 1); the last layer must be 1 unit."""
    if isinstance(spec, str):
        parts = spec.replace(" ", "").split("-")
        try:
            widths = tuple(int(p) for p in parts)
        except ValueError:
            raise ValueError(f"gla_network={spec!r}: use 'single' or layer widths like '4-1' "
                             f"(hidden units per layer, then the decision unit)") from None
    else:
        widths = tuple(int(w) for w in spec)
    if not widths or any(w < 1 for w in widths):
        raise ValueError(f"gla_network={spec!r}: every layer needs at least one unit")
    if widths[-1] != 1:
        raise ValueError(f"gla_network={spec!r}: the last layer is the decision, one unit; "
                         f"got {widths[-1]}")
    return widths


def layer_inputs(widths: Sequence[int], dim: int) -> tuple[int, ...]:
    """Each layer's input size: dim for the first, the previous width plus a bias after."""
    return (dim, *(w + 1 for w in widths[:-1]))


def gla_network(widths: Sequence[int], dim: int) -> GlaModel:
    """A layered network of GLA units; params: one [width, 2, inputs] array per layer."""
    widths = tuple(widths)
    inputs = layer_inputs(widths, dim)
    n_layers = len(widths)
    # The layout of fields and records: the decision unit at 0, hidden layer i's units from
    # 1 + (units of the layers before it).
    offsets = [1 + sum(widths[:i]) for i in range(n_layers - 1)] + [0]

    def layer_slice(values, i):
        return values[offsets[i]:offsets[i] + widths[i]]

    def init(key):
        # The decision layer draws from the key itself, like the single GLA.
        keys = [jax.random.fold_in(key, i + 1) for i in range(n_layers - 1)] + [key]
        return tuple(jax.random.uniform(k, (w, 2, d), jnp.float32, -1.0, 1.0)
                     for k, w, d in zip(keys, widths, inputs))

    def next_input(outputs):
        return jnp.concatenate([outputs.astype(jnp.float32), jnp.ones(1, jnp.float32)])

    def unit_probabilities(u, inp):
        return jax.vmap(gla.probabilities, (0, None))(u, inp)[:, gla.COORDINATE]

    def sample(params, x, fields):
        inp, records = x, []
        for i, u in enumerate(params):
            outputs = _decide(unit_probabilities(u, inp), layer_slice(fields, i))
            records.append(outputs)
            inp = next_input(outputs)
        return jnp.concatenate([records[-1], *records[:-1]])

    def log_prob(params, x, record):
        inp, total = x, 0.0
        for i, u in enumerate(params):
            outputs = layer_slice(record, i)
            total = total + sum(gla.log_prob(u[j], inp, outputs[j]) for j in range(widths[i]))
            inp = next_input(outputs)
        return total

    n_params = sum(2 * w * d for w, d in zip(widths, inputs))
    name = "-".join(str(w) for w in widths)
    return GlaModel(name, sum(widths), n_params, init, sample, log_prob)


def make_gla_model(spec, dim: int) -> GlaModel:
    """'single' (default) or network widths ('1', '4-1', (8, 4, 1))."""
    if isinstance(spec, GlaModel):
        return spec
    if spec is None or spec == "single":
        return single_gla(dim)
    return gla_network(parse_widths(spec), dim)


def clip_tree(params, L):
    return jax.tree.map(lambda u: gla.clip(u, L), params)


def eligibility(model: GlaModel, params, x, record, L):
    """d ln P(record | x, h(params)) / d params: every unit's GLA gradient, at the clipped
    parameters (eq. 5)."""
    return jax.grad(model.log_prob)(clip_tree(params, L), x, record)


def p_coordinate(model: GlaModel, params, x) -> jnp.ndarray:
    """P(decision = coordinate | x): exact, summed over every record of the hidden units
    (2**n_units of them; the single GLA's is its own probability)."""
    import itertools

    records = jnp.asarray(list(itertools.product((0, 1), repeat=model.n_units)), jnp.int32)
    p = jnp.exp(jax.vmap(model.log_prob, (None, None, 0))(params, x, records))
    return jnp.sum(jnp.where(records[:, 0] == 1, p, 0.0))
