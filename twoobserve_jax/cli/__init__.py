"""The ``twoobserve`` command: ``parser`` builds the argument parser and maps errors to exit
codes, ``commands`` does what each subcommand asks through the layers below. Nothing imports
it.
"""

from twoobserve_jax.cli.parser import main

__all__ = ["main"]
