#!/usr/bin/env python
"""The golden hashes of tests/test_golden.py and tests/test_golden_n_agents.py at chosen
instruction-set levels, to record them for a level (docs/reproducibility.md).

    python scripts/golden_hashes.py --levels native,AVX2,AVX [--json OUT]

Each level runs in a process of its own with ``XLA_FLAGS=--xla_cpu_max_isa=LEVEL`` (XLA reads
it when a process's CPU client starts; ``native`` leaves it unset) and a compilation cache of
its own. It prints, per case, the hash at each level and where the levels differ. The killed
run's case is the uninterrupted run of the same command: resuming gives the uninterrupted
run's bits (the test checks that).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parent.parent / "tests"


def hashes_here() -> dict:
    """Every golden case's hash in this process, keyed 'FILE/CASE'."""
    sys.path.insert(0, str(TESTS))
    import test_golden
    import test_golden_n_agents

    out = {f"test_golden/{name}": test_golden.run_case(name) for name in test_golden.CASES}
    out.update({f"test_golden_n_agents/{name}": test_golden_n_agents.run_case(name)
                for name in test_golden_n_agents.CASES})
    with tempfile.TemporaryDirectory() as scratch:
        run = Path(scratch) / "run"
        subprocess.run([sys.executable, "-m", "twoobserve_jax", *test_golden.KILLED, "--out",
                        str(run)], check=True, stdout=subprocess.DEVNULL)
        out["test_golden/killed and resumed"] = test_golden.saved_digest(run)
    return out


def at_level(level: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if level != "native":
        env["XLA_FLAGS"] = f"--xla_cpu_max_isa={level}"
    with tempfile.TemporaryDirectory() as cache:
        env["TWOOBSERVE_CACHE"] = cache
        done = subprocess.run([sys.executable, __file__, "--_here"], env=env, check=True,
                              capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--levels", default="native,AVX2,AVX",
                        help="comma-separated: native and --xla_cpu_max_isa levels")
    parser.add_argument("--json", help="also write {level: {case: hash}} here")
    parser.add_argument("--_here", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._here:
        from twoobserve_jax.primitives.backend import instruction_set
        print(json.dumps({"instruction_set": instruction_set(), **hashes_here()}))
        return 0
    levels = [level.strip() for level in args.levels.split(",") if level.strip()]
    found = {level: at_level(level) for level in levels}
    for case in found[levels[0]]:
        values = [found[level][case] for level in levels]
        same = "" if len(set(values)) == 1 else "   <- differs"
        print(f"{case}: " + "  ".join(f"{lvl}={v[:12]}" for lvl, v in zip(levels, values))
              + same)
    if args.json:
        Path(args.json).write_text(json.dumps(found, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
