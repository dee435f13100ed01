"""The maps as the field's standard multi-agent environments, and a deep baseline on them.

- ``jaxmarl_env``: :class:`GridworldEnv`, a JaxMARL ``MultiAgentEnv`` over the engine's own
  step (``world.env.step``), so that the dynamics are one code path;
- ``observations``: what an agent observes (``own``, ``sight``, ``joint``), mirroring what
  il, 2observe's GLA and js see;
- ``pettingzoo_env``: :class:`GridworldParallelEnv`, a PettingZoo ``ParallelEnv`` over the same
  step (NumPy in and out);
- ``picture``: the map and its agents as an RGB image (PettingZoo's ``rgb_array``);
- ``wrappers``: what JaxMARL's baseline scripts wrap an environment in (MAPPO's world state);
- ``orthogonal``: orthogonal initialisation without LAPACK (a vmapped LAPACK call hangs
  XLA:CPU's thread pool);
- ``ippo``: independent PPO with a shared network, a pure ``make_train(config)`` in the
  single-file style of purejaxrl, and its greedy evaluation on the tabular learners' protocol.

Layer: beside ``learners`` (it imports ``options`` and ``world`` only). It needs the ``marl``
extra (jaxmarl, flax, distrax, pettingzoo, gymnasium); nothing else in the package imports it.
"""
