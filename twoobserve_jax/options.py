"""Names and defaults the command line needs before anything heavy (JAX) is imported: the
learners' names, the arithmetic, and the error type of bad input. Their one home; the
modules that use them import them from here."""

# The learners behind the one interface (``learners.LEARNERS`` maps each to its maker).
LEARNER_NAMES = ("il", "js", "mmdp", "2observe")
# The arithmetic of Q tables, GLA parameters and hyperparameters. float64 is the default: the
# rules' arithmetic is real arithmetic, and XLA:CPU flushes float32 subnormals to zero, which
# can make il's traps much longer (docs/speed.md).
DTYPES = ("float64", "float32")
DEFAULT_DTYPE = "float64"


class ConfigError(ValueError):
    """Bad experiment input, found before any compute starts."""


def describe(value):
    """An option as JSON: numbers and strings as they are, an object (a user's FeatureMap) by
    its name, an optax transformation by its update function, else its repr."""
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    if callable(getattr(value, "init", None)) and callable(getattr(value, "update", None)):
        from twoobserve_jax.gla import describe_optimizer
        return describe_optimizer(value)
    return getattr(value, "name", None) or repr(value)
