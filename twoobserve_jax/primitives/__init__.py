"""Primitives: the pure JAX pieces every compiled layer shares, and nothing else.

``rng`` draws a lane's random words for a block and cuts them into the bit fields of each
decision; ``writes`` writes a step's table entries; ``backend`` holds the XLA:CPU flag that
must be set before JAX starts. They import nothing of the package: the world, the learners
and the engine build on them.
"""
