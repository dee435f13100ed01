#!/usr/bin/env python
"""A short hash of the lowered (StableHLO) text of every call of a set of programs: a refactor
of the step's code that leaves a program's text alone leaves its executable, speed and bits
alone. Run it before and after, and compare (``diff``).

    python scripts/lowered_programs.py > before.txt   # then, after the change:
    python scripts/lowered_programs.py | diff before.txt -
    python scripts/lowered_programs.py --first 2       # the first configurations only

Each line: learner, map, cap, static options, call (``init``, ``chunk32`` a wide chunk,
``chunk8`` a serial chunk of 40 float64 lanes), the hash and the text's length.
"""

from __future__ import annotations

import argparse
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


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--first", type=int, default=len(CONFIGS),
                        help=f"only the first N of the {len(CONFIGS)} configurations")
    args = parser.parse_args(argv)
    import jax

    from twoobserve_jax.engine import default_program
    from twoobserve_jax.world.mapfile import load_map
    from twoobserve_jax.world.tables import build_tables

    with jax.enable_x64(True):
        for name, map_name, cap, options in CONFIGS[:args.first]:
            tables = build_tables(load_map(map_name))
            program = default_program(name, tables, LANES, 100, max_steps=cap, chunks=(32, 8),
                                      **options)
            texts = {"init": program.init.func.lower(*program.init.args).as_text()}
            for size in program.sizes:
                texts[f"chunk{size}"] = program.lower(size).as_text()
            for call, text in texts.items():
                digest = hashlib.sha256(text.encode()).hexdigest()[:16]
                print(name, map_name, cap, options or "{}", call, digest, len(text), flush=True)


if __name__ == "__main__":
    main()
