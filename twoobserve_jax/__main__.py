import sys

from twoobserve_jax.cli import main

sys.exit(main())
