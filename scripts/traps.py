#!/usr/bin/env python
"""il's traps on the 2-robot game: what a step cap and the arithmetic do to them.

With Q initialised to 0, an il agent left alone in a room can prefer a cycle of exactly-zero
actions to a doorway whose value is slightly negative; escaping takes several exploratory
steps in a row. Unbounded (the paper), a trapped seed escapes in one long episode and then
learns; a cap sends the agent back to its start before it escapes, so the trap can last the
whole run. This script measures that over many seeds, for each step cap and dtype:

    python scripts/traps.py [--seeds 30] [--episodes 10000] [--caps none,10000]
                            [--dtypes float64,float32] [--workers 2] [--out results]

Per configuration and seed: capped episodes, total steps, the longest episode, and the mean
steps of the last 500 episodes. Writes OUT/traps.md and OUT/traps.json. Configurations run
in ``--workers`` processes at once.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

# A seed counts as trapped for good when it is capped in at least this share of its episodes.
TRAPPED_SHARE = 0.99
TAIL = 500


def parse_caps(text: str) -> list[int | None]:
    caps = []
    for item in text.split(","):
        item = item.strip()
        if item == "none":
            caps.append(None)
        elif item.isdigit() and int(item) > 0:
            caps.append(int(item))
        else:
            raise ValueError(f"--caps {text!r}: each cap is 'none' or a positive integer")
    return caps


def run_config(map_name, learner, seeds, episodes, cap, dtype) -> dict:
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.run.progress import ProgressPrinter

    label = f"cap={cap or 'none'} {dtype}"
    result = run_experiment(map_name, learner, seeds=seeds, episodes=episodes, max_steps=cap,
                            dtype=dtype, progress=ProgressPrinter(label, tty=False))
    steps = result.metrics["steps"][0]
    truncated = result.metrics["truncated"][0]
    tail = min(TAIL, episodes)
    per_seed = {"capped_episodes": truncated.sum(1).tolist(),
                "total_steps": steps.sum(1).tolist(),
                "longest_episode": steps.max(1).tolist(),
                "last_mean_steps": steps[:, -tail:].mean(1).tolist()}
    capped = np.asarray(per_seed["capped_episodes"])
    last = np.asarray(per_seed["last_mean_steps"])
    return {"cap": cap, "dtype": dtype, "per_seed": per_seed,
            "trapped_seeds": int((capped >= TRAPPED_SHARE * episodes).sum()),
            "seeds_with_1000_capped": int((capped >= 1000).sum()),
            "worst_last_mean": float(last.max()), "median_last_mean": float(np.median(last)),
            "longest_episode": int(steps.max()), "most_steps_one_seed": int(steps.sum(1).max()),
            "total_steps": int(steps.sum()), "wall_seconds": result.wall_seconds}


def markdown(record: dict) -> str:
    s = record["settings"]
    lines = ["# il's traps on the 2-robot game: step cap and arithmetic", "",
             f"`{record['command']}`: {s['learner']} on {s['map']}, {s['seeds']} seeds x "
             f"{s['episodes']:,} episodes each, the rules' hyperparameters; last-{TAIL} means over "
             f"each seed's last {min(TAIL, s['episodes'])} episodes. A seed is *trapped for "
             f"good* when it is capped in at least {TRAPPED_SHARE:.0%} of its episodes. "
             f"{record['wall_seconds']:.0f} s in all with {s['workers']} worker processes.", "",
             "| step cap | dtype | trapped for good | seeds with >= 1,000 capped episodes | "
             "last-500 mean steps: median seed | worst seed | longest episode | "
             "most steps of one seed | all steps | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in record["rows"]:
        lines.append(f"| {r['cap'] if r['cap'] else 'none'} | {r['dtype']} | "
                     f"{r['trapped_seeds']} | {r['seeds_with_1000_capped']} | "
                     f"{r['median_last_mean']:.1f} | {r['worst_last_mean']:.1f} | "
                     f"{r['longest_episode']:,} | {r['most_steps_one_seed']:,} | "
                     f"{r['total_steps']:,} | {r['wall_seconds']:.0f} |")
    lines += ["", "Steps per seed (all episodes), per configuration:", ""]
    header = "| seed | " + " | ".join(f"cap {r['cap'] or 'none'} {r['dtype']}"
                                      for r in record["rows"]) + " |"
    lines += [header, "|---" * (len(record["rows"]) + 1) + "|"]
    for k in range(s["seeds"]):
        lines.append(f"| {k} | " + " | ".join(
            f"{r['per_seed']['total_steps'][k]:,} ({r['per_seed']['capped_episodes'][k]:,} "
            f"capped)" for r in record["rows"]) + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--map", default="two_robot")
    parser.add_argument("--learner", default="il")
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--caps", default="none,10000")
    parser.add_argument("--dtypes", default="float64,float32")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--name", default="traps", help="output files NAME.md and NAME.json")
    parser.add_argument("--out", default="results")
    args = parser.parse_args()
    try:
        caps = parse_caps(args.caps)
        dtypes = [d.strip() for d in args.dtypes.split(",")]
        from twoobserve_jax.api import prepare
        for cap in caps:
            for dtype in dtypes:
                prepare(args.map, args.learner, args.seeds, args.episodes, None, None, cap, dtype)
    except ValueError as error:
        print(f"traps.py: error: {error}", file=sys.stderr)
        return 2
    configs = [(cap, dtype) for cap in caps for dtype in dtypes]
    start = time.perf_counter()
    from twoobserve_jax.run.compile_cache import enable_compilation_cache
    from twoobserve_jax.processes.pool import WorkerPool

    enable_compilation_cache()
    rows = WorkerPool(max(1, args.workers)).run(run_config, [
        (args.map, args.learner, args.seeds, args.episodes, cap, dtype) for cap, dtype in configs])
    record = {"command": "python scripts/traps.py " + " ".join(sys.argv[1:]),
              "settings": {**vars(args), "caps": caps, "dtypes": dtypes},
              "rows": rows, "wall_seconds": time.perf_counter() - start}
    from twoobserve_jax.files.outputs import replace_files
    from twoobserve_jax.files.results import versions
    record["versions"] = versions()

    def write(tmp: Path) -> None:
        (tmp / f"{args.name}.json").write_text(json.dumps(record, indent=1))
        (tmp / f"{args.name}.md").write_text(markdown(record))

    replace_files(args.out, [f"{args.name}.json", f"{args.name}.md"], write)
    print(markdown(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
