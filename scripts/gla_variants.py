#!/usr/bin/env python
"""The GLA layer's variants on the three maps: the paper's immediate danger feedback against the
paper's suggested delayed feedback (``gla_feedback=return``, with or without a baseline), and,
as extensions, a network of GLA units and an Adam learning rule.

    python scripts/gla_variants.py [--seeds 10] [--episodes 10000] [--max-steps N]
                                   [--variants danger,return,baseline,return_lam2,network,adam]
                                   [--out results]

Writes OUT/gla_variants.md, OUT/gla_variants.json and OUT/gla_variants.png (steps,
collisions and coordinations over episodes, interquartile mean over seeds with 95% bootstrap bands).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from twoobserve_jax.analysis.plots import comparison_figure
from twoobserve_jax.analysis.statistics import settle_text, summarise, window_text
from twoobserve_jax.api import run_experiment
from twoobserve_jax.run.compile_cache import enable_compilation_cache
from twoobserve_jax.files.outputs import replace_files
from twoobserve_jax.files.results import versions
from twoobserve_jax.learners import glanet
from twoobserve_jax.protocols.common import protocol
from twoobserve_jax.protocols.paper import QUICK
from twoobserve_jax.world.gridmap import PAPER_MAPS
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.search import joint_optimum_of

# name: (2observe options, what it is)
VARIANTS = {
    "danger": ({}, "the rules: immediate +-1 danger feedback, eq. (5)"),
    "return": ({"gla_feedback": "return"},
               "delayed: the agent's discounted return while in sight, scaled into [-1, 1]"),
    "baseline": ({"gla_feedback": "return_baseline"},
                 "delayed, minus a baseline: the mean scaled return of earlier decisions"),
    "return_lam2": ({"gla_feedback": "return", "lam": 2.0},
                    "delayed, with lam = 2: the scaled return is 20-200x smaller than +-1"),
    "network": ({"gla_network": "4-1"}, "a network of 4 hidden GLA units and a decision unit"),
    "adam": ({"gla_optimizer": "adam"}, "eq. (5) with Adam's scaling of the REINFORCE gradient"),
}
DISTANCES = (1, 2, 3, 4, 5, 6)
OUTPUT_FILES = ("gla_variants.png", "gla_variants.json", "gla_variants.md")
# return and baseline end up close together: the dashes keep both visible
STYLES = {"danger": ("tab:red", "danger"), "return": ("tab:blue", "return"),
          "baseline": ("tab:cyan", "return_baseline", "--"),
          "return_lam2": ("tab:olive", "return, lam = 2"), "network": ("tab:green", "network 4-1"),
          "adam": ("tab:purple", "adam")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--max-steps", type=int, default=None,
                        help="a per-episode step cap (default: none, episodes are unbounded as "
                             "in the paper)")
    parser.add_argument("--workers", default="auto",
                        help="worker processes per run (default: one per core for long runs)")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--out", default="results")
    args = parser.parse_args()
    chosen = [v for v in args.variants.split(",") if v]
    unknown = [v for v in chosen if v not in VARIANTS]
    if unknown or not chosen:
        parser.error(f"--variants: unknown {', '.join(unknown) or '(none given)'}; "
                     f"use {', '.join(VARIANTS)}")
    enable_compilation_cache()
    # The paper protocol's window and tail, so that the danger rows equal summary.md's 2observe.
    proto = protocol(QUICK, False, args.seeds, args.episodes, args.max_steps)
    args.window, tail = proto["window"], proto["tail"]
    start = time.perf_counter()
    panels, rows = {}, []
    for name in PAPER_MAPS:
        panels[name] = {}
        for variant in chosen:
            options, _ = VARIANTS[variant]
            result = run_experiment(name, "2observe", seeds=args.seeds, episodes=args.episodes,
                                    max_steps=args.max_steps, params=options, save_tables=True,
                                    workers=args.workers)
            metrics = {k: v[0] for k, v in result.metrics.items()}
            panels[name][variant] = metrics
            row = {"map": name, "variant": variant, **summarise(metrics, tail, args.window),
                   "p_coordinate": learned_p_coordinate(result, options),
                   "wall_seconds": result.wall_seconds}
            rows.append(row)
            print(f"{name:15s} {variant:11s} steps {row['steps']:7.2f} collisions "
                  f"{row['collisions']:.4f} coordinations {row['coordinations']:5.2f} "
                  f"({row['wall_seconds']:.0f} s)", flush=True)
    optima = {name: joint_optimum_of(load_map(name)) for name in PAPER_MAPS}
    record = {"command": sys.argv, "seeds": args.seeds, "episodes": args.episodes,
              "max_steps": args.max_steps, "window": args.window, "tail": tail,
              "variants": {v: {"options": VARIANTS[v][0], "what": VARIANTS[v][1]}
                           for v in chosen},
              "joint_optima": optima, "rows": rows,
              "wall_seconds": time.perf_counter() - start, "versions": versions()}

    def write(tmp: Path) -> None:
        comparison_figure(panels, {v: STYLES[v] for v in chosen}, args.window,
                          f"2observe's GLA variants (IQM over {args.seeds} seeds, 95% "
                          f"bootstrap band, {window_text(args.window)})",
                          [tmp / "gla_variants.png"], optima=optima, log_episodes=True)
        (tmp / "gla_variants.json").write_text(json.dumps(record, indent=2))
        (tmp / "gla_variants.md").write_text(table(rows, chosen, optima, args, tail))

    out = replace_files(args.out, OUTPUT_FILES, write)
    print(f"wrote {out}/gla_variants.md, .json and .png in "
          f"{time.perf_counter() - start:.0f} s")
    return 0


def learned_p_coordinate(result, options) -> list[float]:
    """The final GLAs' P(coordinate | distance d) for d = 1..6 with x = [d, 1], mean over
    seeds and agents."""
    import jax
    import jax.numpy as jnp

    model = glanet.make_gla_model(options.get("gla_network", "single"), 2)
    u = result.learned["u"] if "u" in result.learned else tuple(
        result.learned[f"u[{i}]"] for i in range(len(glanet.parse_widths(model.name))))
    per_lane = jax.tree.map(lambda a: jnp.asarray(a[0]).reshape(-1, *a.shape[3:]), u)
    return [float(jax.vmap(glanet.p_coordinate, (None, 0, None))(
        model, per_lane, jnp.asarray([d, 1.0])).mean()) for d in DISTANCES]


def table(rows, chosen, optima, args, tail) -> str:
    cap = ("unbounded episodes" if args.max_steps is None
           else f"{args.max_steps}-step cap")
    lines = [f"# 2observe's GLA variants: {args.seeds} seeds x {args.episodes} episodes, "
             f"{cap}, float64",
             "",
             f"Means over the last {tail} episodes and over seeds (min-max over seeds in "
             "brackets). settle: the first episode from which the moving average of steps "
             "stays within 10% of its final value.",
             "",
             *[f"- `{v}`: {VARIANTS[v][1]} (`{json.dumps(VARIANTS[v][0])}`)" for v in chosen],
             "",
             "| map (joint optimum) | variant | steps | collisions | coordinations | settle |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(
            f"| {row['map']} ({optima[row['map']]}) | {row['variant']} | "
            f"{row['steps']:.2f} [{row['steps_min']:.2f}-{row['steps_max']:.2f}] | "
            f"{row['collisions']:.4f} [{row['collisions_min']:.3f}-{row['collisions_max']:.3f}] | "
            f"{row['coordinations']:.2f} [{row['coordinations_min']:.2f}-"
            f"{row['coordinations_max']:.2f}] | {settle_text(row['settle_episode'])} |")
    lines += ["",
              "What the final GLAs learned: P(coordinate | Manhattan distance d), mean over seeds "
              "and agents.", "",
              "| map | variant | " + " | ".join(f"d={d}" for d in DISTANCES) + " |",
              "|---|---|" + "---|" * len(DISTANCES)]
    for row in rows:
        lines.append(f"| {row['map']} | {row['variant']} | "
                     + " | ".join(f"{p:.2f}" for p in row["p_coordinate"]) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
