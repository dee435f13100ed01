"""One configuration rule for every deep learner: JaxMARL's config keys, checked by name.

A learner's config is a flat dict of JaxMARL's upper-case keys, as its baseline YAML files
write them: ``ENV_NAME`` (a bundled map or a map file), ``ENV_KWARGS`` (``observation`` and
``max_steps``, :class:`GridworldEnv`'s options) and the learner's hyperparameters.
JaxMARL's bookkeeping keys (seeds, logging, where to save) are accepted and ignored: the
caller vmaps seeds itself and this package writes its own files. Any other key the learner
does not know is refused by name, before anything is built.

    config = configure("IPPO", DEFAULTS, {"ENV_NAME": "isr", "TOTAL_TIMESTEPS": 1e6})
"""

from __future__ import annotations

import numpy as np

from twoobserve_jax.marl.jaxmarl_env import GridworldEnv

# Keys of JaxMARL's configs that say how a script logs, seeds or saves, not what it learns.
BOOKKEEPING = frozenset({"SEED", "NUM_SEEDS", "WANDB_MODE", "ENTITY", "PROJECT", "ALG_NAME",
                         "WANDB_LOG_ALL_SEEDS", "LOG_AGENTS_SEPARATELY", "SAVE_PATH",
                         "TEST_DURING_TRAINING", "TEST_NUM_STEPS", "TEST_NUM_ENVS"})
ENV_DEFAULTS = {"ENV_NAME": "tunnel_to_goal", "ENV_KWARGS": {"observation": "own",
                                                             "max_steps": 200}}
ENV_OPTIONS = ("observation", "max_steps")
# The fraction of the updates between two greedy evaluations of the learning curve
# (JaxMARL's TEST_INTERVAL); 0 evaluates once, at the end.
TEST_INTERVAL = 0.05


def whole_number(name: str, key: str, value, least: int = 1) -> int:
    """``value`` as an int when it is a whole number >= ``least`` (1e6 as YAML writes it
    included), else a ValueError naming the learner, the key and the value."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{name} config: {key}={value!r}: use a whole number >= {least}")
    return int(value)


def fraction(name: str, key: str, value, allow_zero: bool = True) -> float:
    """``value`` as a float in [0, 1] (or (0, 1]), else a ValueError naming it."""
    low_ok = value >= 0 if allow_zero else value > 0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low_ok \
            or value > 1:
        allowed = "[0, 1]" if allow_zero else "(0, 1]"
        raise ValueError(f"{name} config: {key}={value!r}: use a number in {allowed}")
    return float(value)


def configure(name: str, defaults: dict, config: dict | None, whole: tuple[str, ...],
              rollout: tuple[str, str] = ("NUM_ENVS", "NUM_STEPS")) -> dict:
    """``defaults`` (the learner's hyperparameters) with the environment's defaults and
    ``TEST_INTERVAL``, overridden by ``config``. Refused by name: an unknown key, an unknown
    ``ENV_KWARGS`` option, a map or an option value the environment refuses, a count in ``whole`` that is not a whole number >= 1, a budget
    (``TOTAL_TIMESTEPS``) smaller than one rollout (the product of the ``rollout`` keys).
    Adds ``NUM_UPDATES``, the rollouts that fit in the budget."""
    given = {k: v for k, v in (config or {}).items()
             if k not in BOOKKEEPING and k != "NUM_UPDATES"}  # NUM_UPDATES is derived here
    known = {**ENV_DEFAULTS, "TEST_INTERVAL": TEST_INTERVAL, **defaults}
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise ValueError(f"{name} config: unknown key(s) {', '.join(unknown)}; known: "
                         f"{', '.join(known)} (ignored: {', '.join(sorted(BOOKKEEPING))})")
    env_kwargs = given.get("ENV_KWARGS", {})
    if not isinstance(env_kwargs, dict) or set(env_kwargs) - set(ENV_OPTIONS):
        extra = sorted(set(env_kwargs) - set(ENV_OPTIONS)) if isinstance(env_kwargs, dict) \
            else env_kwargs
        raise ValueError(f"{name} config: ENV_KWARGS {extra!r}: the environment's options are "
                         f"{', '.join(ENV_OPTIONS)}")
    out = {**known, **given, "ENV_KWARGS": {**ENV_DEFAULTS["ENV_KWARGS"], **env_kwargs}}
    out["TOTAL_TIMESTEPS"] = whole_number(name, "TOTAL_TIMESTEPS", out["TOTAL_TIMESTEPS"])
    for key in whole:
        out[key] = whole_number(name, key, out[key])
    out["TEST_INTERVAL"] = fraction(name, "TEST_INTERVAL", out["TEST_INTERVAL"])
    per_rollout = int(np.prod([out[key] for key in rollout]))
    try:
        make_env(out)  # the map and its options, checked where the config is
    except (ValueError, OSError) as error:
        raise ValueError(f"{name} config: ENV_NAME={out['ENV_NAME']!r}, ENV_KWARGS="
                         f"{out['ENV_KWARGS']!r}: {error}") from None
    out["NUM_UPDATES"] = out["TOTAL_TIMESTEPS"] // per_rollout
    if out["NUM_UPDATES"] < 1:
        raise ValueError(f"{name} config: TOTAL_TIMESTEPS={out['TOTAL_TIMESTEPS']} is less "
                         f"than one rollout ({' x '.join(rollout)} = {per_rollout})")
    return out


def make_env(config: dict) -> GridworldEnv:
    """The configured map as a JaxMARL environment (an unknown map or option fails here)."""
    return GridworldEnv(config["ENV_NAME"], **config["ENV_KWARGS"])


def checkpoints(config: dict) -> tuple[int, int]:
    """(checkpoints, updates between them) of the learning curve: a greedy evaluation every
    ``TEST_INTERVAL`` of the updates, the last at the end; the updates that do not fill a
    whole interval are not run (``NUM_UPDATES`` is rounded down to a multiple)."""
    updates = config["NUM_UPDATES"]
    interval = max(1, int(round(updates * config["TEST_INTERVAL"]))) \
        if config["TEST_INTERVAL"] > 0 else updates
    return updates // interval, interval
