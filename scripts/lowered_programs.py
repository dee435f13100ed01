#!/usr/bin/env python
"""A short hash of the lowered (StableHLO) text of every call of a set of programs: a refactor
of the step's code that leaves a program's text alone leaves its executable, speed and bits
alone. Run it before and after, and compare (``diff``).

    python scripts/lowered_programs.py > before.txt   # then, after the change:
    python scripts/lowered_programs.py | diff before.txt -

Each line: learner, map, cap, static options, call (``init``, ``chunk32`` a wide chunk,
``chunk8`` a serial chunk of 40 float64 lanes), the hash and the text's length.
"""

from __future__ import annotations

import hashlib

CONFIGS = [("il", "tunnel_to_goal", None, {}), ("2observe", "tunnel_to_goal", None, {}),
           ("2observe", "tunnel_to_goal", 1000, {}), ("cq", "isr", None, {}),
           ("loc", "isr", 500, {}), ("mmdp", "tunnel_to_goal", None, {}),
           ("js", "tunnel_to_goal_3", None, {}), ("2observe", "tunnel_to_goal_3", None, {}),
           ("il", "four_robot", 2000, {}),
           ("2observe", "isr", None, {"gla_feedback": "return_baseline", "gla_network": "2-1"}),
           ("2observe", "tunnel_to_goal_3", 500, {"gla_feedback": "return",
                                                  "danger": "imminent", "fallback": "keep"}),
           ("2observe", "tunnel_to_goal_4", None, {"features": "onehot",
                                                  "gla_optimizer": "adam"}),
           ("cq", "tunnel_to_goal_3", None, {"reward_noise": 0.5, "learn_prior": "on"}),
           ("loc", "four_robot", None, {})]
LANES = 40


def main() -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from twoobserve_jax.engine import make_program
    from twoobserve_jax.learners import make_learner
    from twoobserve_jax.learners.base import HParams
    from twoobserve_jax.world.mapfile import load_map
    from twoobserve_jax.world.tables import build_tables

    with jax.enable_x64(True):
        for name, map_name, cap, options in CONFIGS:
            tables = build_tables(load_map(map_name))
            learner = make_learner(name, tables, dtype="float64", **options)
            hp = HParams(*[jnp.broadcast_to(x, (LANES,))
                           for x in HParams.make(dtype="float64")])
            program = make_program(learner, tables, hp, np.arange(LANES, dtype=np.uint32), 100,
                                   max_steps=cap, chunks=(32, 8))
            texts = {"init": program.init.func.lower(*program.init.args).as_text()}
            for size in program.sizes:
                texts[f"chunk{size}"] = program.lower(size).as_text()
            for call, text in texts.items():
                digest = hashlib.sha256(text.encode()).hexdigest()[:16]
                print(name, map_name, cap, options or "{}", call, digest, len(text), flush=True)


if __name__ == "__main__":
    main()
