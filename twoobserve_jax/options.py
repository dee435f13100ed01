"""Names and defaults the command line needs before anything heavy (JAX) is imported: the
learners' names, the arithmetic, and the error type of bad input. Their one home; the
modules that use them import them from here."""

import re

# The learners behind the one interface (``learners.LEARNERS`` maps each to its maker).
LEARNER_NAMES = ("il", "js", "mmdp", "2observe", "cq", "loc")
# The paper's own four (its Figure 3); cq and loc came after it.
PAPER_LEARNERS = LEARNER_NAMES[:4]
# The learners that read the map's [F, F] tables (distance, sight, danger); the others run
# without them, so their start does not grow with the square of the map.
PAIR_TABLE_LEARNERS = ("2observe", "loc")
# Per-agent counts a learner adds to each episode's metrics row, after the returns.
EPISODE_METRICS = {"cq": ("augmented", "overflow")}
# The arithmetic of Q tables, GLA parameters and hyperparameters. float64 is the default: the
# rules' arithmetic is real arithmetic, and XLA:CPU flushes float32 subnormals to zero, which
# can make il's traps much longer (docs/speed.md).
DTYPES = ("float64", "float32")
DEFAULT_DTYPE = "float64"
# A run's seeds and episodes per seed unless given: the paper's protocol.
DEFAULT_SEEDS = 10
DEFAULT_EPISODES = 10_000
# What a report reads unless told: the last DEFAULT_TAIL episodes of each lane, and curves
# as moving averages over DEFAULT_WINDOW episodes.
DEFAULT_TAIL = 500
DEFAULT_WINDOW = 100
# A deep learner's result (``twoobserve deep``): its "episodes" are the learning curve's
# checkpoints, so a report reads the last one and a curve draws every one.
DEFAULT_DEEP_TAIL = 1
DEFAULT_DEEP_WINDOW = 1
# Seeds are 32-bit: each lies in [0, SEED_LIMIT).
SEED_LIMIT = 2 ** 32
# Greedy evaluation episodes per lane after training (0: none), and the most allowed.
DEFAULT_EVALUATION_EPISODES = 10
MAX_EVALUATION_EPISODES = 10_000
# A greedy policy can loop: each evaluation episode stops after this many steps.
EVAL_STEP_CAP = 1_000
# The JaxMARL and PettingZoo environments' episode cap unless given: the evaluation's, so that
# a deep learner's episodes end where the tabular learners' greedy ones do.
ENV_STEP_CAP = EVAL_STEP_CAP
# The suite's pilots: each program without a cap first runs unbounded for PILOT_SECONDS of
# its own running time; one that has not finished then runs again with PILOT_CAP steps an
# episode at most.
PILOT_SECONDS = 300.0
PILOT_CAP = 10_000
# `paper --quick` and `suite --quick`: the same files, fast (smoke tests, not the protocol).
QUICK = {"paper": {"seeds": 3, "episodes": 1_000, "max_steps": 5_000, "window": 20, "tail": 200},
         "suite": {"seeds": 2, "episodes": 300, "max_steps": 2_000, "window": 20, "tail": 100}}


def episode_metrics(learner: str) -> tuple[str, ...]:
    """The per-agent episode counts of ``learner`` (``EPISODE_METRICS``), none for most."""
    return EPISODE_METRICS.get(learner, ())


class ConfigError(ValueError):
    """Bad experiment input, found before any compute starts. Its text names an option as the
    Python API does (``seeds=0``); the command line shows it as its flag (``as_flags``)."""


# The options of a run as the Python API names them and as the command line's flags.
API_FLAGS = {"seeds": "--seeds", "episodes": "--episodes", "max_steps": "--max-steps",
             "dtype": "--dtype", "learner": "--learner", "evaluation_episodes": "--eval",
             "workers": "--workers", "shard": "--shard", "grid": "--grid", "params": "--set",
             "first_seed": "--first-seed"}
_API_NAME = re.compile(r"(?<![\w.-])(" + "|".join(API_FLAGS) + r")=")


def as_flags(message: str) -> str:
    """An error's text with each option named as its flag: ``seeds=0`` -> ``--seeds 0``."""
    return _API_NAME.sub(lambda match: API_FLAGS[match.group(1)] + " ", message)


def describe(value):
    """An option as JSON: numbers and strings as they are, an object (a user's FeatureMap) by
    its name, an optax transformation as 'optax:' and its update function (no addresses, so
    config files stay comparable), else its repr."""
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    if callable(getattr(value, "init", None)) and callable(getattr(value, "update", None)):
        return "optax:" + getattr(value.update, "__qualname__", type(value).__name__)
    return getattr(value, "name", None) or repr(value)
