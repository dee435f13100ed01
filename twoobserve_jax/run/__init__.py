"""The run side, in one process: what a run is, checked, and how its lanes run here.

``config`` checks parameters, grids and counts; ``experiment`` is a validated run and its
identity; ``memory`` estimates and checks what a run needs before it compiles; ``host`` is the
one-process host loop over a program's chunks; ``execution`` runs an experiment's lanes in
this process (programs by static options, the greedy evaluation, the final learner state);
``progress`` prints the host loop's progress; ``compile_cache`` turns on JAX's persistent
compilation cache. Imports the engine, the learners, the world and
``files``; starts no processes (``processes`` does, above it).
"""
