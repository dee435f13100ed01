"""``twoobserve deep``: the parser of a deep learner's seed sweep, and the command.

    twoobserve deep --learner vdn --map isr --observation sight --seeds 10 \\
        --timesteps 3000000 --out runs/vdn_isr [--grid LR=0.001,0.005] [--eval-every 100000]

It needs the ``marl`` extra; without it the command says so, with exit status 2.
"""

from __future__ import annotations

import sys

from twoobserve_jax.cli.commands import assignments
from twoobserve_jax.options import DEFAULT_SEEDS, ConfigError

DEEP_LEARNERS = ("ippo", "mappo", "iql", "vdn", "qmix")  # marl.learners.LEARNERS, without jaxmarl
OBSERVATIONS = ("own", "sight", "joint")  # marl.observations


def add_parser(sub, formatter, common) -> None:
    p = sub.add_parser("deep", help="a deep learner's seeds (IPPO, MAPPO, IQL, VDN, QMIX) on a "
                                    "map, with their learning curve", formatter_class=formatter)
    p.add_argument("--learner", required=True, choices=DEEP_LEARNERS,
                   help="the deep learner (twoobserve_jax.marl)")
    p.add_argument("--map", required=True, help="a bundled map's name or a map file")
    p.add_argument("--observation", choices=OBSERVATIONS, default=None,
                   help="what each agent sees: own (its cell), sight (and the agents in line "
                        "of sight), joint (every agent's cell) (default: own)")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                   help="seeds, trained together in one program (seed s from PRNGKey(s))")
    p.add_argument("--timesteps", type=int, default=None,
                   help="environment steps a seed, JaxMARL's TOTAL_TIMESTEPS (default: the "
                        "learner's, 1,000,000)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="the training episodes' step cap, as JaxMARL has no unbounded "
                        "episodes; the greedy evaluation's is 1,000 (default: 200)")
    p.add_argument("--eval-every", type=int, default=None, metavar="STEPS",
                   help="environment steps a seed between two greedy evaluations of the "
                        "learning curve, rounded down to whole rollouts (default: a 30th of "
                        "--timesteps)")
    p.add_argument("--grid", action="append", metavar="NAME=V1,V2,...",
                   help="sweep a hyperparameter under its JaxMARL name (LR, GAMMA, "
                        "BUFFER_SIZE, ...); repeat for a product grid; one value sets it")
    p.add_argument("--out", required=True, help="the result directory to write")
    common(p, dtype=False, cache=False, quiet="no progress output",
           force="replace an earlier result at --out")
    p.set_defaults(func=cmd_deep)


def cmd_deep(args) -> int:
    try:
        from twoobserve_jax.protocols import deep
    except ImportError as error:
        raise ConfigError(f"twoobserve deep needs the marl extra (pip install -e \".[marl]\"): "
                          f"{error}") from None
    from twoobserve_jax.marl.config import ENV_DEFAULTS

    env = ENV_DEFAULTS["ENV_KWARGS"]
    grid = {name: [deep.parse_value(v) for v in values]
            for name, values in assignments(args.grid, "--grid", multi=True).items()}
    timesteps = args.timesteps if args.timesteps is not None else \
        deep.learner_or_error(args.learner).DEFAULTS["TOTAL_TIMESTEPS"]
    plan = deep.plan_deep(args.learner, args.map, args.observation or env["observation"],
                          args.seeds, timesteps, grid,
                          args.max_steps if args.max_steps is not None else env["max_steps"],
                          args.eval_every)
    path = deep.run_deep(plan, args.out, args.force, args.quiet, args.argv)
    print(f"wrote {path}", file=sys.stderr)
    return 0
