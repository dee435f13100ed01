"""The ``twoobserve`` command line (also ``python -m twoobserve_jax``).

    twoobserve maps [--json]
    twoobserve show MAP
    twoobserve run --map MAP --learner {il,js,mmdp,2observe} [--seeds 10] [--episodes 10000]
                   [--set NAME=VALUE ...] [--grid NAME=V1,V2,... ...] [--max-steps N]
                   [--dtype float64|float32] [--save-tables] [--shard I/N] [--quiet]
                   [--checkpoint-every SECONDS] [--resume CHECKPOINT_DIR] [--force] --out DIR
    twoobserve merge PART_DIR... --out DIR
    twoobserve report RUN_DIR [--window 500] [--by NAME] [--statistic iqm|mean|median|minmax]
                      [--sort COLUMN] [--csv FILE] [--json FILE]
    twoobserve plot RUN_DIR [--metric steps] [--by NAME | --heatmap A,B] --out FILE.png
    twoobserve paper [--quick] [--force] --out DIR
    twoobserve suite [--quick] [--cap MAP=STEPS ...] [--force] --out DIR

Bad input exits with status 2 and a message before anything compiles;
Ctrl-C exits with status 130 and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys

from twoobserve_jax.analysis import DEFAULT_STATISTIC, STATISTICS
from twoobserve_jax.config import DEFAULT_DTYPE, DTYPES, ConfigError
from twoobserve_jax.gridmap import BUNDLED_MAPS, MapError, load_map
from twoobserve_jax.learners import LEARNERS
from twoobserve_jax.results import MergeError, OutputExistsError, check_output_dir


class UsageError(Exception):
    pass


DEFAULT_CHECKPOINT_SECONDS = 60.0


def _assignments(items: list[str], flag: str, multi: bool) -> dict:
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"{flag} {item!r}: expected NAME=VALUE{',VALUE...' if multi else ''}")
        if name in out:
            raise UsageError(f"{flag} names {name} twice")
        if multi:
            values = [v.strip() for v in value.split(",") if v.strip()]
            if not values:
                raise UsageError(f"{flag} {name}: the grid is empty")
            out[name] = values
        else:
            out[name] = value
    return out


def cmd_maps(args) -> int:
    from twoobserve_jax.env import build_tables, joint_optimum

    rows = []
    for name in BUNDLED_MAPS:
        grid = load_map(name)
        rows.append({"name": name, "free_cells": grid.n_free, "agents": grid.n_agents,
                     "height": grid.height, "width": grid.width,
                     "shortest_paths": [grid.shortest_path(k) for k in range(grid.n_agents)],
                     "joint_optimum": joint_optimum(build_tables(grid)),
                     "description": grid.comments[0] if grid.comments else ""})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'name':16} {'cells':>5} {'agents':>6} {'shortest':>9} {'joint':>5}  description")
    for r in rows:
        print(f"{r['name']:16} {r['free_cells']:5d} {r['agents']:6d} "
              f"{','.join(map(str, r['shortest_paths'])):>9} {r['joint_optimum']:5d}  "
              f"{r['description'][:60]}")
    return 0


def cmd_show(args) -> int:
    grid = load_map(args.map)
    print(f"{grid.name}: {grid.height}x{grid.width}, {grid.n_free} free cells, "
          f"{grid.n_agents} agents")
    print(grid.render(numbering=False))
    print("\ncell numbers:")
    print(grid.render(numbering=True))
    for k in range(grid.n_agents):
        print(f"agent {k + 1}: start {grid.cell_number(grid.starts[k])}, "
              f"goal {grid.cell_number(grid.goals[k])}, shortest path {grid.shortest_path(k)}")
    return 0


def start_distributed(args) -> int:
    """Join a multi-process run (flags or TWOOBSERVE_COORDINATOR / _NUM_PROCESSES /
    _PROCESS_ID); returns this process's index (0 for a single process)."""
    import os

    coordinator = args.coordinator or os.environ.get("TWOOBSERVE_COORDINATOR")
    count = args.num_processes or int(os.environ.get("TWOOBSERVE_NUM_PROCESSES", "1"))
    index = args.process_id if args.process_id is not None else int(
        os.environ.get("TWOOBSERVE_PROCESS_ID", "0"))
    if count <= 1:
        return 0
    if not coordinator:
        raise UsageError("a multi-process run needs --coordinator HOST:PORT")
    if not 0 <= index < count:
        raise UsageError(f"--process-id {index} is not in [0, {count})")
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=count, process_id=index)
    return index


def cmd_run(args) -> int:
    from twoobserve_jax.api import prepare, run_experiment
    from twoobserve_jax.progress import ProgressPrinter
    from twoobserve_jax.results import save_result

    fixed = _assignments(args.set, "--set", multi=False)
    grid = _assignments(args.grid, "--grid", multi=True)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds)) if args.seeds >= 1 \
        else args.seeds
    shard = None
    if args.shard is not None:
        index, sep, count = args.shard.partition("/")
        if not sep:
            raise UsageError(f"--shard {args.shard!r}: expected I/N, e.g. 0/4")
        from twoobserve_jax.api import check_shard
        shard = check_shard((index, count))
    init_state = None
    if args.init_gla is not None:
        if args.learner != "2observe":
            raise UsageError("--init-gla needs --learner 2observe")
        from twoobserve_jax.api import load_gla
        init_state = {"u": load_gla(args.init_gla)}
    # Validate everything before compiling anything.
    _, seed_list, points, _ = prepare(args.map, args.learner, seeds, args.episodes, fixed, grid,
                                      args.max_steps, args.dtype)
    process = start_distributed(args)
    from twoobserve_jax.api import resolve_devices, resolve_workers
    resolve_devices(args.devices)
    workers = resolve_workers(args.workers, len(points) * len(seed_list), shard, args.devices,
                              fixed, grid, init_state)
    if process == 0:
        check_output_dir(args.out, args.force)
    checkpoint = _checkpointing(args)
    if checkpoint is not None and checkpoint.resume:
        workers = _checkpoint_workers(checkpoint.directory)
    _cache(args)
    if workers == 1 and args.pin:
        from twoobserve_jax import cores
        cores.pin()  # a free-moving process steps a small batch 2-3x slower
    printer = None if args.quiet or process else ProgressPrinter(f"{args.learner} on {args.map}")
    result = run_experiment(args.map, args.learner, seeds=seeds, episodes=args.episodes,
                            params=fixed, grid=grid, max_steps=args.max_steps,
                            save_tables=args.save_tables, progress=printer, shard=shard,
                            devices=args.devices, init_state=init_state, dtype=args.dtype,
                            workers=workers, checkpoint=checkpoint)
    if process != 0:  # process 0 writes the one result
        return 0
    path = save_result(result, args.out, force=args.force, command=sys.argv)
    if checkpoint is not None:  # the result is saved: the checkpoint has served
        import shutil
        shutil.rmtree(checkpoint.directory, ignore_errors=True)
    if not args.quiet:
        print(f"wrote {path}: {result.useful_steps:,} steps in {result.wall_seconds:.1f}s "
              f"(compile {result.compile_seconds:.1f}s, utilisation {result.utilisation:.2f})",
              file=sys.stderr)
    return 0


def _checkpointing(args):
    """The run's Checkpointing from --checkpoint-every / --checkpoint / --resume, or None."""
    from pathlib import Path

    from twoobserve_jax.api import Checkpointing

    every = args.checkpoint_every
    if every is not None and not every > 0:
        raise UsageError(f"--checkpoint-every must be > 0 seconds, got {every}")
    if args.resume is not None:
        directory = Path(args.resume)
        if not directory.is_dir():
            raise UsageError(f"--resume {directory}: no such checkpoint directory")
        return Checkpointing(directory, every or DEFAULT_CHECKPOINT_SECONDS, resume=True)
    if every is None:
        if args.checkpoint is not None:
            raise UsageError("--checkpoint DIR needs --checkpoint-every SECONDS")
        return None
    directory = Path(args.checkpoint or f"{Path(args.out)}.checkpoint")
    if directory.exists() and any(directory.iterdir()):
        raise UsageError(f"checkpoint directory {directory} is not empty: resume it with "
                         f"--resume {directory}, or remove it")
    return Checkpointing(directory, every)


def _checkpoint_workers(directory) -> int:
    """How many worker processes wrote the checkpoint in ``directory`` (1: the run itself)."""
    import re
    from pathlib import Path

    counts = {int(m.group(1)) for p in Path(directory).iterdir()
              if (m := re.fullmatch(r"worker_\d+_of_(\d+)", p.name))}
    if len(counts) > 1:
        raise UsageError(f"{directory} mixes checkpoints of {sorted(counts)} workers")
    return counts.pop() if counts else 1


def cmd_merge(args) -> int:
    from twoobserve_jax.results import merge_results

    path = merge_results(args.parts, args.out, force=args.force)
    print(f"merged {len(args.parts)} parts into {path}", file=sys.stderr)
    return 0


def cmd_report(args) -> int:
    from twoobserve_jax import report
    from twoobserve_jax.results import write_file

    rows = report.sweep_table(args.run, window=args.window, by=args.by,
                              statistic=args.statistic, sort=args.sort,
                              descending=args.descending)
    for path in (args.csv, args.json):  # refuse before writing either
        if path is not None and os.path.exists(path) and not args.force:
            raise OutputExistsError(f"{path} exists (use --force to replace it)")
    if args.csv:
        write_file(args.csv, lambda p: p.write_text(report.to_csv(rows)), args.force)
    if args.json:
        write_file(args.json, lambda p: p.write_text(report.to_json(
            rows, run=str(args.run), window=args.window, by=args.by, statistic=args.statistic)),
            args.force)
    print(report.markdown(rows, args.statistic, min(args.window, _episodes(args.run))), end="")
    return 0


def _episodes(run) -> int:
    from twoobserve_jax.results import load_result
    return int(load_result(run)[1]["episodes"])


def cmd_plot(args) -> int:
    from twoobserve_jax import report
    from twoobserve_jax.analysis import STATISTIC_TEXT
    from twoobserve_jax.plots import heatmap_figure, sweep_figure
    from twoobserve_jax.results import write_file

    if os.path.exists(args.out) and not args.force:
        raise OutputExistsError(f"{args.out} exists (use --force to replace it)")
    if args.heatmap:
        axes = tuple(a.strip() for a in args.heatmap.split(","))
        if len(axes) != 2:
            raise UsageError(f"--heatmap {args.heatmap!r}: expected two axes, A,B")
        values, values_a, values_b, config = report.heatmap_values(
            args.run, axes, args.metric, args.window, args.statistic)
        title = (f"{config['learner']} on {config['map']['name']}: {args.metric}, last "
                 f"{min(args.window, config['episodes'])} episodes per seed, "
                 f"{args.statistic} over seeds")
        write_file(args.out, lambda p: heatmap_figure(values, axes[0], values_a, axes[1],
                                                      values_b, args.metric, title, p),
                   args.force)
    else:
        lines, config = report.sweep_curves(args.run, args.metric, args.window, args.by,
                                            args.statistic)
        title = (f"{config['learner']} on {config['map']['name']}: {args.metric}, "
                 f"{args.window}-episode moving average; {STATISTIC_TEXT[args.statistic]}")
        write_file(args.out, lambda p: sweep_figure(lines, args.metric, title, p), args.force)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def cmd_paper(args) -> int:
    from twoobserve_jax.paper import run_paper

    check_output_dir(args.out, True)  # a file there is refused; existing outputs: run_paper
    _cache(args)
    run_paper(args.out, quick=args.quick, force=args.force, quiet=args.quiet,
              seeds=args.seeds, episodes=args.episodes, max_steps=args.max_steps,
              dtype=args.dtype, workers=args.workers, pin=args.pin, command=" ".join(["twoobserve", *sys.argv[1:]]))
    return 0


def cmd_suite(args) -> int:
    from twoobserve_jax.suite import parse_caps, run_suite

    caps = parse_caps(args.cap)
    check_output_dir(args.out, True)  # a file there is refused; existing outputs: run_suite
    _cache(args)
    run_suite(args.out, quick=args.quick, force=args.force, quiet=args.quiet, seeds=args.seeds,
              episodes=args.episodes, max_steps=args.max_steps, caps=caps, dtype=args.dtype,
              workers=args.workers, pin=args.pin,
              command=" ".join(["twoobserve", *sys.argv[1:]]) if args.pin else None)
    return 0


def _cache(args) -> None:
    if not getattr(args, "no_cache", False):
        from twoobserve_jax.cache import enable_compilation_cache
        enable_compilation_cache()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="twoobserve", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("maps", help="list the bundled maps")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=cmd_maps)

    p = sub.add_parser("show", help="print a map with its cell numbering")
    p.add_argument("map", help="a bundled map name or a map file")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("run", help="run one learner's grid of hyperparameters x seeds")
    p.add_argument("--map", required=True, help=f"bundled ({', '.join(BUNDLED_MAPS)}) or a file")
    p.add_argument("--learner", required=True, choices=list(LEARNERS))
    p.add_argument("--seeds", type=int, default=10, help="number of seeds (default 10)")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    p.add_argument("--episodes", type=int, default=10_000)
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a fixed hyperparameter (alpha, epsilon, gamma, lam, K, L, danger, "
                        "features)")
    p.add_argument("--grid", action="append", metavar="NAME=V1,V2,...",
                   help="a grid axis; several --grid options form their Cartesian product")
    p.add_argument("--max-steps", type=int, default=None,
                   help="per-episode step cap for sweeps (default: none, episodes are unbounded "
                        "as in the paper; epsilon=0 then is refused)")
    p.add_argument("--dtype", choices=DTYPES, default=DEFAULT_DTYPE,
                   help="arithmetic of the Q tables, the GLA and the hyperparameters "
                        "(default float64)")
    p.add_argument("--save-tables", action="store_true",
                   help="also write tables.npz with the final Q tables and GLA parameters")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--force", action="store_true", help="replace a non-empty --out")
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    p.add_argument("--shard", metavar="I/N",
                   help="run the deterministic 1/N of the lanes numbered I (0-based) and write "
                        "a partial result for `twoobserve merge`")
    p.add_argument("--init-gla", metavar="PATH",
                   help="start 2observe's GLAs from a --save-tables run (its directory or "
                        "tables.npz): seed k starts from that run's seed k")
    p.add_argument("--workers", default="auto",
                   help="split the lanes over N processes, one core each ('auto', the default: "
                        "one per core, at least 64 lanes each; results are bit-identical)")
    p.add_argument("--devices", default="1",
                   help="split the lanes over 'auto' (all local devices) or N devices")
    p.add_argument("--coordinator", metavar="HOST:PORT",
                   help="jax.distributed coordinator of a multi-process run (process 0's host)")
    p.add_argument("--num-processes", type=int, default=None)
    p.add_argument("--process-id", type=int, default=None)
    p.add_argument("--checkpoint-every", type=float, metavar="SECONDS",
                   help="save the run's state every SECONDS (to --checkpoint, default "
                        "OUT.checkpoint; the metrics stream into a memory map there), so that "
                        "a killed run can go on with --resume")
    p.add_argument("--checkpoint", metavar="DIR", help="the checkpoint directory")
    p.add_argument("--resume", metavar="DIR",
                   help="go on from the checkpoint in DIR (give the original arguments; other "
                        "arguments are refused); the result is bit-identical to an "
                        "uninterrupted run")
    p.add_argument("--out", required=True, help="result directory")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("merge", help="join the partial results of run --shard I/N")
    p.add_argument("parts", nargs="+", help="the partial result directories")
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd_merge)

    p = sub.add_parser("report", help="a sweep's table: one row per grid point")
    p.add_argument("run", help="a result directory (a run, or merged shards)")
    p.add_argument("--window", type=int, default=500,
                   help="the last episodes each seed's figures average (default 500)")
    p.add_argument("--by", metavar="NAME", help="one row per value of this grid axis, "
                                                "pooling the other axes")
    p.add_argument("--statistic", choices=STATISTICS, default=DEFAULT_STATISTIC,
                   help="over seeds (default iqm: interquartile mean, 95%% stratified "
                        "bootstrap interval)")
    p.add_argument("--sort", metavar="COLUMN", help="sort the rows by this column (e.g. steps)")
    p.add_argument("--descending", action="store_true")
    p.add_argument("--csv", metavar="FILE", help="also write the table as CSV")
    p.add_argument("--json", metavar="FILE", help="also write the table as JSON")
    p.add_argument("--force", action="store_true", help="replace existing --csv/--json files")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("plot", help="a sweep's learning curves, or a heatmap over two axes")
    p.add_argument("run", help="a result directory")
    p.add_argument("--metric", default="steps",
                   help="steps, collisions, wall_bumps, coordinations or truncated")
    p.add_argument("--by", metavar="NAME", help="one line per value of this axis")
    p.add_argument("--heatmap", metavar="A,B",
                   help="the final metric over the A x B plane instead of curves")
    p.add_argument("--window", type=int, default=100,
                   help="moving average of the curves; last episodes of the heatmap "
                        "(default 100)")
    p.add_argument("--statistic", choices=STATISTICS, default=DEFAULT_STATISTIC)
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("paper", help="reproduce the paper: Figure 3, the tables, the GLA")
    p.add_argument("--out", default="results", help="output directory (default results/)")
    p.add_argument("--quick", action="store_true", help="3 seeds x 1,000 episodes")
    p.add_argument("--seeds", type=int, default=None, help="override the number of seeds")
    p.add_argument("--episodes", type=int, default=None, help="override the episodes")
    p.add_argument("--max-steps", type=int, default=None,
                   help="set a per-episode step cap (default: none, as in the paper; "
                        "--quick: 5,000)")
    p.add_argument("--dtype", choices=DTYPES, default=DEFAULT_DTYPE,
                   help="arithmetic of the Q tables and the GLA (default float64)")
    p.add_argument("--workers", type=int, default=None,
                   help="programs run at once, one process each (default: one per core)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--force", action="store_true", help="replace files in a non-empty --out")
    p.add_argument("--no-cache", action="store_true")
    p.set_defaults(func=cmd_paper)

    p = sub.add_parser("suite", help="every learner on every bundled map: one table, one figure")
    p.add_argument("--out", default="results/suite", help="output directory "
                                                          "(default results/suite/)")
    p.add_argument("--quick", action="store_true", help="2 seeds x 300 episodes, cap 2,000")
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--max-steps", type=int, default=None,
                   help="a step cap for every map (default: none, as in the paper)")
    p.add_argument("--cap", action="append", metavar="MAP[:PROGRAM]=STEPS",
                   help="a step cap for one map, or one program on it (PROGRAM: il, js, mmdp, "
                        "2observe, onehot), where unbounded episodes take too long; the table "
                        "says which cap each program ran with")
    p.add_argument("--dtype", choices=DTYPES, default=DEFAULT_DTYPE)
    p.add_argument("--workers", type=int, default=None,
                   help="programs run at once, one process each (default: one per core)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--force", action="store_true", help="replace files in a non-empty --out")
    p.add_argument("--no-cache", action="store_true")
    p.set_defaults(func=cmd_suite)
    return parser


def _stop_on_sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Only a process started as the command pins itself to a core; main([...]) called from
    # Python (a test, a notebook) leaves its caller's threads where they are.
    args.pin = argv is None
    # Ctrl-C works even where the shell started us with SIGINT ignored (a background job),
    # and a scheduler's SIGTERM stops a run as cleanly: nothing half-written is left.
    previous = signal.signal(signal.SIGTERM, _stop_on_sigterm)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return args.func(args)
    except (ConfigError, MapError, UsageError, OutputExistsError, MergeError,
            FileNotFoundError) as error:
        print(f"twoobserve: error: {error}", file=sys.stderr)
        return 2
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
