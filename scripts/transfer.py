#!/usr/bin/env python
"""The paper's transfer claim: what the GLA learned carries to maps with the same danger zones.

Trains 2observe on a source map, then starts each other map's run from the trained GLA
parameters (seed k from the source's seed k; the Q tables start at zero as usual) and
compares it with a run from scratch over the first episodes.

    python scripts/transfer.py [--source tunnel_to_goal] [--seeds 10] [--train-episodes 10000]
                               [--episodes 1000] [--out results]

Writes OUT/transfer.png and OUT/transfer.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from twoobserve_jax.analysis.plots import transfer_figure
from twoobserve_jax.api import run_experiment
from twoobserve_jax.run.compile_cache import enable_compilation_cache
from twoobserve_jax.files.outputs import replace_files
from twoobserve_jax.world.gridmap import BUNDLED_MAPS, PAPER_MAPS


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", default="tunnel_to_goal", choices=BUNDLED_MAPS)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--train-episodes", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=1_000)
    parser.add_argument("--max-steps", type=int, default=None,
                        help="per-episode step cap (default: none, episodes are unbounded)")
    parser.add_argument("--window", type=int, default=20)
    parser.add_argument("--out", default="results")
    args = parser.parse_args()
    enable_compilation_cache()

    source = run_experiment(args.source, "2observe", seeds=args.seeds,
                            episodes=args.train_episodes, max_steps=args.max_steps,
                            save_tables=True)
    u = source.learned["u"][0]  # [S, n, 2, dim]
    panels, numbers = {}, {"source": args.source, "seeds": args.seeds,
                           "train_episodes": args.train_episodes, "episodes": args.episodes,
                           "targets": {}}
    for target in PAPER_MAPS:
        if target == args.source:
            continue
        runs = {}
        for label, init in (("scratch", None), ("transfer", {"u": u})):
            result = run_experiment(target, "2observe", seeds=args.seeds, episodes=args.episodes,
                                    max_steps=args.max_steps, init_state=init)
            runs[label] = {k: v[0] for k, v in result.metrics.items()}
        panels[target] = runs
        first = min(100, args.episodes)
        numbers["targets"][target] = {
            label: {metric: float(runs[label][metric][:, :first].mean())
                    for metric in ("steps", "collisions", "coordinations")}
            for label in runs}
        print(target, json.dumps(numbers["targets"][target]))
    def write(tmp: Path) -> None:
        transfer_figure(panels, args.window, args.source, [tmp / "transfer.png"])
        (tmp / "transfer.json").write_text(json.dumps(numbers, indent=2))

    out = replace_files(args.out, ("transfer.png", "transfer.json"), write)
    print(f"wrote {out / 'transfer.png'} and {out / 'transfer.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
