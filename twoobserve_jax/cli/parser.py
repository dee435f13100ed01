"""The twoobserve command line (also: python -m twoobserve_jax).

    twoobserve maps | show MAP | params LEARNER
    twoobserve run --map MAP --learner LEARNER --out DIR [--seeds 10] [--episodes 10000]
                   [--set NAME=VALUE ...] [--grid NAME=V1,V2,... ...] [--max-steps N] ...
    twoobserve merge PART_DIR... --out DIR
    twoobserve report RUN_DIR [--tail 500] [--by NAME] [--sort COLUMN] [--csv F] [--json F]
    twoobserve plot RUN_DIR --out FILE.png [--metric steps] [--window 100] [--heatmap A,B]
    twoobserve paper [--quick] [--out results]
    twoobserve suite [--quick] [--maps MAP,...] [--cap MAP=STEPS ...] [--out results/suite]
    twoobserve deep --learner {ippo,mappo,iql,vdn,qmix} --map MAP --out DIR [--seeds 10]
                    [--observation own] [--timesteps N] [--grid NAME=V1,V2,... ...]

Bad input exits with status 2 and a message before anything compiles; a worker process that
dies exits with status 1 naming it; Ctrl-C or SIGTERM exits with status 130 and writes
nothing (a checkpoint, if kept, resumes the run).
"""

from __future__ import annotations

import argparse
import signal
import sys

from twoobserve_jax import __version__
from twoobserve_jax.analysis.statistics import DEFAULT_STATISTIC, STATISTICS
from twoobserve_jax.cli import commands, deep
from twoobserve_jax.cli.commands import UsageError
from twoobserve_jax.files.outputs import OutputExistsError
from twoobserve_jax.files.reading import DamagedFile
from twoobserve_jax.files.results import MergeError
from twoobserve_jax.options import (DEFAULT_DTYPE, DEFAULT_EPISODES, DEFAULT_EVALUATION_EPISODES,
                                    DEFAULT_SEEDS, DEFAULT_TAIL, DEFAULT_WINDOW, DTYPES,
                                    EVAL_STEP_CAP, LEARNER_NAMES, PILOT_CAP, PILOT_SECONDS,
                                    ConfigError, as_flags)
from twoobserve_jax.processes.pool import WorkerFailed
from twoobserve_jax.processes.submission import ShardFailed
from twoobserve_jax.world.gridmap import BUNDLED_MAPS, MapError

METRICS = ("steps, collisions, wall_bumps, coordinations, truncated, returns (mean over agents) "
           "or, for cq, augmented and overflow (per agent, mean over agents)")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's help ends with its default, '(required)', or nothing for a switch."""

    def _get_help_string(self, action):
        text = action.help or ""
        if not action.option_strings or isinstance(action, (argparse._HelpAction,
                                                            argparse._VersionAction)):
            return text
        if action.required:
            return f"{text} (required)"
        if isinstance(action, (argparse._StoreTrueAction, argparse._AppendAction)) \
                or "(default" in text:
            return text
        return f"{text} (default: %(default)s)"


def _common(p, dtype=True, cache=True, quiet="no progress output",
            force="replace existing output") -> None:
    if dtype:
        p.add_argument("--dtype", choices=DTYPES, default=DEFAULT_DTYPE,
                       help="arithmetic of the Q tables, the GLA and the hyperparameters")
    if quiet:
        p.add_argument("--quiet", action="store_true", help=quiet)
    if force:
        p.add_argument("--force", action="store_true", help=force)
    if cache:
        p.add_argument("--no-cache", action="store_true",
                       help="do not use the persistent compilation cache (~/.cache/twoobserve_jax "
                            "or $TWOOBSERVE_CACHE): every program compiles anew")


def _evaluation(p) -> None:
    p.add_argument("--eval", type=int, default=DEFAULT_EVALUATION_EPISODES, metavar="N",
                   help=f"greedy evaluation episodes per seed after training: epsilon 0, "
                        f"nothing learns, each capped at {EVAL_STEP_CAP:,} steps; written to "
                        f"evaluation.npz and shown by report (0: none)")


def _run_parser(sub) -> None:
    # Options by their full names only: a submitted run passes its arguments on to its
    # shards, less the submission's own options (commands.without_options).
    p = sub.add_parser("run", help="run one learner's grid of hyperparameters x seeds",
                       formatter_class=HelpFormatter, allow_abbrev=False)
    p.add_argument("--map", required=True,
                   help=f"a bundled map ({', '.join(BUNDLED_MAPS)}) or a map file")
    p.add_argument("--learner", required=True, choices=list(LEARNER_NAMES),
                   help="the learner; `twoobserve params LEARNER` lists its parameters")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help="number of seeds")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per seed")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a fixed parameter, e.g. alpha=0.1 or gla_network=4-1; each "
                        "learner's names, defaults and ranges: `twoobserve params LEARNER`")
    p.add_argument("--grid", action="append", metavar="NAME=V1,V2,...",
                   help="a grid axis of distinct values; several --grid options form their "
                        "Cartesian product, the last varying fastest")
    p.add_argument("--max-steps", type=int, default=None,
                   help="a per-episode step cap for sweeps (default: none, episodes are "
                        "unbounded as in the paper; epsilon=0 then is refused)")
    p.add_argument("--save-tables", action="store_true",
                   help="also write tables.npz with the final Q tables and GLA parameters")
    _evaluation(p)
    p.add_argument("--workers", default="auto",
                   help="worker processes, one core each, each running a shard of the lanes "
                        "(results are bit-identical to one process); 'auto': one per core "
                        "when the run takes at least 2M steps (lanes x episodes x joint "
                        "optimum), else 1; the choice is printed at the start")
    p.add_argument("--shard", metavar="I/N",
                   help="run only the deterministic 1/N of the lanes numbered I (0-based) and "
                        "write a partial result for `twoobserve merge` (default: all lanes)")
    p.add_argument("--init-gla", metavar="PATH",
                   help="start 2observe's GLAs from a --save-tables run (its directory or "
                        "tables.npz): seed k starts from that run's seed k (default: random)")
    p.add_argument("--checkpoint-every", type=float, metavar="SECONDS",
                   help="save the run's state every SECONDS to --checkpoint, so that a killed "
                        "run goes on with --resume (default: no checkpoint)")
    p.add_argument("--checkpoint", metavar="DIR",
                   help="the checkpoint directory (default: OUT.checkpoint)")
    p.add_argument("--resume", metavar="DIR",
                   help="go on from the checkpoint in DIR, with the original arguments (others "
                        "are refused); bit-identical to an uninterrupted run (default: start "
                        "anew)")
    p.add_argument("--out", required=True, help="the result directory to write")
    _submission(p)
    _common(p, force="replace a non-empty --out")
    p.set_defaults(func=commands.cmd_run)


def _submission(p, run: bool = True) -> None:
    """The options of a run (``run``) or a protocol submitted as a job array
    (processes.submission)."""
    g = p.add_argument_group("a job array on a scheduler (the `cluster` extra: submitit)")
    if run:
        g.add_argument("--submit", choices=("local", "slurm"),
                       help="run the lanes as --shards jobs of a job array: on Slurm, or as "
                            "processes of this machine (local); merged into --out when all "
                            "end")
        g.add_argument("--shards", type=int, help="the job array's size: shards of the lanes")
        g.add_argument("--detach", action="store_true",
                       help="return once submitted; `twoobserve collect OUT` merges later")
    else:
        g.add_argument("--submit", choices=("local", "slurm"),
                       help="run the jobs (one per table row) as a job array: on Slurm, or "
                            "as processes of this machine (local), instead of --workers")
    g.add_argument("--retries", type=int, default=1,
                   help="submit a failed or preempted shard again this many times")
    g.add_argument("--slurm-partition", help="Slurm's --partition")
    g.add_argument("--slurm-time", type=int, metavar="MINUTES",
                   help="each job's time limit in minutes (Slurm's --time)")
    g.add_argument("--slurm-cpus", type=int, default=1, help="CPUs a job (--cpus-per-task)")
    g.add_argument("--slurm-gpus", type=int, help="GPUs a job (--gpus-per-node)")
    g.add_argument("--slurm-extra", action="append", metavar="KEY=VALUE",
                   help="any other sbatch option, e.g. account=myproject or qos=long")


def _reading_parsers(sub) -> None:
    p = sub.add_parser("merge", help="join the partial results of run --shard I/N",
                       formatter_class=HelpFormatter)
    p.add_argument("parts", nargs="+", help="the partial result directories, one per shard")
    p.add_argument("--out", required=True, help="the merged result directory to write")
    _common(p, dtype=False, cache=False, quiet="", force="replace a non-empty --out")
    p.set_defaults(func=commands.cmd_merge)

    p = sub.add_parser("collect", help="merge a detached --submit run's shards",
                       formatter_class=HelpFormatter)
    p.add_argument("out", help="the --out of the submitted run")
    p.set_defaults(func=commands.cmd_collect)

    p = sub.add_parser("report", help="a sweep's table: one row per grid point",
                       formatter_class=HelpFormatter)
    p.add_argument("run", help="a result directory (a run, or merged shards)")
    p.add_argument("--tail", type=int, default=None,
                   help=f"the last episodes of each seed that its figures average (default: "
                        f"{DEFAULT_TAIL}; a deep result: its last checkpoint)")
    p.add_argument("--by", metavar="NAME",
                   help="one row per value of this grid axis, pooling the other axes "
                        "(default: one row per grid point)")
    p.add_argument("--statistic", choices=STATISTICS, default=DEFAULT_STATISTIC,
                   help="over seeds: iqm is the interquartile mean with a 95%% stratified "
                        "bootstrap interval")
    p.add_argument("--sort", metavar="COLUMN",
                   help="sort the rows by this column, e.g. steps (default: grid order)")
    p.add_argument("--descending", action="store_true", help="sort from the largest down")
    p.add_argument("--csv", metavar="FILE", help="also write the table as CSV (default: none)")
    p.add_argument("--json", metavar="FILE", help="also write the table as JSON (default: none)")
    _common(p, dtype=False, cache=False, quiet="", force="replace existing --csv/--json files")
    p.set_defaults(func=commands.cmd_report)

    p = sub.add_parser("plot", help="a sweep's learning curves, or a heatmap over two axes",
                       formatter_class=HelpFormatter)
    p.add_argument("run", help="a result directory")
    p.add_argument("--metric", default="steps", help=f"what to draw: {METRICS}")
    p.add_argument("--by", metavar="NAME",
                   help="one line per value of this axis (default: one line per grid point)")
    p.add_argument("--window", type=int, default=None,
                   help=f"the curves' moving average: point t averages the last "
                        f"min(WINDOW, t/2 + 1) episodes (default: {DEFAULT_WINDOW}; a deep "
                        f"result: every checkpoint)")
    p.add_argument("--heatmap", metavar="A,B",
                   help="draw the final metric over the A x B plane instead of curves, over "
                        "the last --tail episodes as `report` does (default: curves)")
    p.add_argument("--tail", type=int, default=None,
                   help=f"the heatmap's last episodes of each seed (default: {DEFAULT_TAIL}; "
                        f"a deep result: its last checkpoint)")
    p.add_argument("--statistic", choices=STATISTICS, default=DEFAULT_STATISTIC,
                   help="over seeds")
    p.add_argument("--out", required=True, help="the PNG to write")
    _common(p, dtype=False, cache=False, quiet="", force="replace an existing --out")
    p.set_defaults(func=commands.cmd_plot)


def _protocol_parsers(sub) -> None:
    for name, text, out, quick in (
            ("paper", "reproduce the paper: Figure 3, the tables, the GLA", "results",
             "3 seeds x 1,000 episodes with a 5,000-step cap: a smoke test of the same files, "
             "not the protocol"),
            ("suite", "every learner on every bundled map: one table, one figure",
             "results/suite", "2 seeds x 300 episodes with a 2,000-step cap: a smoke test")):
        p = sub.add_parser(name, help=text, formatter_class=HelpFormatter)
        p.add_argument("--out", default=out, help="the output directory")
        p.add_argument("--quick", action="store_true", help=quick)
        p.add_argument("--seeds", type=int, default=None,
                       help="override the number of seeds (default: 10; --quick: fewer)")
        p.add_argument("--episodes", type=int, default=None,
                       help="override the episodes (default: 10,000; --quick: fewer)")
        p.add_argument("--max-steps", type=int, default=None,
                       help="a per-episode step cap for every job (default: none, as in "
                            "the paper; --quick: its cap)")
        if name == "suite":
            p.add_argument("--cap", action="append", metavar="MAP[:LEARNER]=STEPS",
                           help="a step cap for one map, or one learner's job on it (LEARNER: "
                                "il, js, mmdp, 2observe, cq, loc, onehot), where unbounded "
                                "episodes take too long; the table says which cap each job ran "
                                "with; a job given a cap runs no pilot")
            p.add_argument("--pilot", type=float, default=PILOT_SECONDS, metavar="SECONDS",
                           help="each job without a cap first runs unbounded for this many "
                                "seconds of its own running, checkpointed: one that finishes "
                                "keeps that result; one that does not runs again with "
                                "--pilot-cap, and its pilot's checkpoint stays in OUT, so that "
                                "a longer pilot goes on from it (inf: every job to its end; "
                                "pilots.json: each pilot's figures)")
            p.add_argument("--pilot-cap", type=int, default=PILOT_CAP, metavar="STEPS",
                           help="the step cap of a job whose pilot did not finish")
            p.add_argument("--maps", action="append", default=None, metavar="MAP,MAP,...",
                           help="the bundled maps to run, comma-separated, or the flag "
                                f"repeated (default: all {len(BUNDLED_MAPS)})")
        _evaluation(p)
        p.add_argument("--workers", type=int, default=None,
                       help="worker processes, one core each, each running whole jobs "
                            "(default: one per core)")
        _submission(p, run=False)
        _common(p, quiet="no progress output", force="replace the files in a non-empty --out")
        p.set_defaults(func=commands.cmd_paper if name == "paper" else commands.cmd_suite)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="twoobserve", description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"twoobserve-jax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("maps", help="list the bundled maps", formatter_class=HelpFormatter)
    p.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table, or a JSON list")
    p.set_defaults(func=commands.cmd_maps)

    p = sub.add_parser("show", help="print a map with its cell numbering",
                       formatter_class=HelpFormatter)
    p.add_argument("map", help="a bundled map name or a map file")
    p.set_defaults(func=commands.cmd_show)

    p = sub.add_parser("params", help="a learner's parameters: defaults and ranges",
                       formatter_class=HelpFormatter)
    p.add_argument("learner", nargs="?", choices=list(LEARNER_NAMES),
                   help="the learner (without one: the learners)")
    p.set_defaults(func=commands.cmd_params)

    _run_parser(sub)
    _reading_parsers(sub)
    _protocol_parsers(sub)
    deep.add_parser(sub, HelpFormatter, _common)
    return parser


def _stop_on_sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Only a process started as the command pins itself to a core; main([...]) called from
    # Python (a test, a notebook) leaves its caller's threads where they are.
    args.pin = argv is None
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what the run records
    # Ctrl-C works even where the shell started us with SIGINT ignored (a background job),
    # and a scheduler's SIGTERM stops a run as cleanly: nothing half-written is left.
    previous = signal.signal(signal.SIGTERM, _stop_on_sigterm)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return args.func(args)
    except (ConfigError, MapError, UsageError, OutputExistsError, MergeError, DamagedFile,
            FileNotFoundError) as error:
        print(f"twoobserve: error: {as_flags(str(error))}", file=sys.stderr)
        return 2
    except (WorkerFailed, ShardFailed) as error:
        print(f"twoobserve: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        kept = getattr(args, "resume", None) or (
            getattr(args, "checkpoint_every", None) and (
                args.checkpoint or f"{args.out}.checkpoint"))
        print("\ntwoobserve: interrupted; " + (
            f"no result was written; the checkpoint in {kept} resumes it (--resume {kept})"
            if kept else "nothing was written"), file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)


if __name__ == "__main__":
    sys.exit(main())
