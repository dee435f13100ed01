"""The world: maps, their rules and their static tables; no learning, no files.

``gridmap`` parses and checks a map's box art (the bundled maps are in ``maps/``);
``dynamics`` holds the rules that need no JAX (actions, rewards, the collision rule, the move
tables); ``search`` the breadth-first searches (shortest paths, the fewest steps of an
episode, the joint optimum); ``tables`` turns a map into its static ``EnvTables`` (NumPy);
``env`` is the pure, batched step over them (JAX). Imports only ``primitives`` and
``options``.
"""
