"""What each ``twoobserve`` subcommand does, given its parsed arguments (``cli.parser`` parses).

Each ``cmd_*`` returns the exit status; bad input raises an error that ``cli.parser.main`` turns
into status 2 and a message naming the flag, before anything compiles.
"""

from __future__ import annotations

import json
import os
import sys

from twoobserve_jax.files.outputs import (FIGURE_SIGNATURES, check_file, check_result_dir,
                                          csv_text, is_figure, write_file)
from twoobserve_jax.cli.submitting import protocol_submission, submit_run
from twoobserve_jax.options import LEARNER_NAMES, PAIR_TABLE_LEARNERS
from twoobserve_jax.world.gridmap import BUNDLED_MAPS
from twoobserve_jax.world.mapfile import load_map

# A run whose lower bound on steps needs longer than this at STEP_SECONDS a step is announced.
LONG_RUN_SECONDS = 600.0
STEP_SECONDS = 1e-7  # about one step of il or 2observe on one core (docs/speed.md)
LARGE_METRICS_BYTES = 10 * 1000 ** 3
# A sight table whose build is estimated longer than this (world.tables.sight_table_seconds)
# is announced.
LONG_TABLES_SECONDS = 10.0


class UsageError(Exception):
    pass


def assignments(items: list[str], flag: str, multi: bool) -> dict:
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
    from twoobserve_jax.world.facts import map_facts

    rows = []
    for name in BUNDLED_MAPS:
        grid = load_map(name)
        facts = map_facts(grid)
        rows.append({"name": name, "free_cells": grid.n_free, "agents": grid.n_agents,
                     "height": grid.height, "width": grid.width,
                     "shortest_paths": list(facts.shortest_paths),
                     "joint_optimum": facts.joint_optimum,
                     "description": grid.comments[0] if grid.comments else ""})
    if args.format == "json":
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'name':16} {'cells':>5} {'agents':>6} {'shortest':>11} {'joint':>5}  description")
    for r in rows:
        joint = "?" if r["joint_optimum"] is None else r["joint_optimum"]
        print(f"{r['name']:16} {r['free_cells']:5d} {r['agents']:6d} "
              f"{','.join(map(str, r['shortest_paths'])):>11} {joint:>5}  "
              f"{r['description'][:60]}")
    return 0


def cmd_show(args) -> int:
    from twoobserve_jax.world.facts import map_facts

    grid = load_map(args.map)
    paths = map_facts(grid).shortest_paths
    print(f"{grid.name}: {grid.height}x{grid.width}, {grid.n_free} free cells, "
          f"{grid.n_agents} agents")
    print(grid.render(numbering=False))
    print("\ncell numbers:")
    print(grid.render(numbering=True))
    for k in range(grid.n_agents):
        print(f"agent {k + 1}: start {grid.cell_number(grid.starts[k])}, "
              f"goal {grid.cell_number(grid.goals[k])}, shortest path {paths[k]}")
    return 0


def parameter_rows(learner: str) -> list[tuple[str, str, str, str]]:
    """(name, default, allowed, what it is) of every parameter of ``learner``."""
    from twoobserve_jax.learners import (HPARAM_SPECS, HYPERPARAMETERS, STATIC_OPTIONS,
                                         TABLE_HYPERPARAMETERS)
    from twoobserve_jax.run import config

    tables = TABLE_HYPERPARAMETERS.get(learner, ())
    rows = [(name, str(HPARAM_SPECS[name][0]), config.describe_allowed(learner, name),
             HPARAM_SPECS[name][1] + ("; its static tables are built from it: each value its "
                                      "own compiled program" if name in tables else ""))
            for name in HYPERPARAMETERS[learner]]
    rows += [(name, str(spec.default), config.describe_allowed(learner, name),
              "static option: each value its own compiled program")
             for name, spec in STATIC_OPTIONS[learner].items()]
    return rows


def cmd_params(args) -> int:
    if args.learner is None:
        print(f"learners: {', '.join(LEARNER_NAMES)}; `twoobserve params LEARNER` lists one's "
              f"parameters")
        return 0
    rows = parameter_rows(args.learner)
    print(f"parameters of {args.learner} (--set NAME=VALUE, --grid NAME=V1,V2,...):")
    width = max(len(r[0]) for r in rows)
    for name, default, allowed, what in rows:
        print(f"  {name:{width}}  default {default:8}  {allowed}; {what}")
    return 0


def cmd_run(args) -> int:
    from twoobserve_jax.api import auto_workers, load_gla, resolve_workers, run_prepared
    from twoobserve_jax.files.results import save_result
    from twoobserve_jax.run.config import parse_shard, seed_range
    from twoobserve_jax.run.experiment import prepare
    from twoobserve_jax.run.progress import ProgressPrinter

    fixed = assignments(args.set, "--set", multi=False)
    grid = assignments(args.grid, "--grid", multi=True)
    shard = parse_shard(args.shard)
    init_state = None
    if args.init_gla is not None:
        if args.learner != "2observe":
            raise UsageError(f"--init-gla needs --learner 2observe, not {args.learner}")
        init_state = {"u": load_gla(args.init_gla)}
    # Validate everything before compiling anything; seeds are a range, checked by its ends.
    replaced = check_result_dir(args.out, args.force, "--out")
    seeds = seed_range(args.first_seed, args.seeds)
    experiment = prepare(args.map, args.learner, seeds, args.episodes, fixed, grid,
                         args.max_steps, args.dtype, args.save_tables, init_state, args.eval)
    if args.submit is not None:
        return submit_run(args, experiment, shard)
    workers = resolve_workers(args.workers, experiment, shard)
    if args.workers != "auto" and int(args.workers) > workers and not args.quiet:
        print(f"twoobserve: --workers {args.workers}: runs {workers}, at most one per lane "
              f"and one per core of this machine", file=sys.stderr)
    checkpoint = _checkpointing(args)
    if checkpoint is not None and checkpoint.resume:
        from twoobserve_jax.files.checkpoint import read_identity
        workers = int(read_identity(checkpoint.directory).get("workers", 1))
    if not args.quiet:
        if args.workers == "auto" and shard is None and not (checkpoint and checkpoint.resume):
            print(f"twoobserve: workers auto: {auto_workers(experiment)[1]}", file=sys.stderr)
        _announce(experiment, workers, checkpoint)
        _say_replaced(args.out, replaced)
    _cache(args)
    if workers == 1 and args.pin:
        from twoobserve_jax.processes import cores
        cores.pin()  # a free-moving process steps a small batch slower (processes.cores)
    printer = None if args.quiet else ProgressPrinter(f"{args.learner} on {args.map}")
    result = run_prepared(experiment, workers, shard, printer, checkpoint)
    path = save_result(result, args.out, force=args.force, command=sys.argv, option="--out")
    if checkpoint is not None:  # the result is saved: the checkpoint has served
        import shutil
        shutil.rmtree(checkpoint.directory, ignore_errors=True)
    if not args.quiet:
        print(f"wrote {path}: {result.useful_steps:,} steps in {result.wall_seconds:.1f}s "
              f"(compile {result.compile_seconds:.1f}s, utilisation {result.utilisation:.2f})",
              file=sys.stderr)
    return 0


def cmd_collect(args) -> int:
    from twoobserve_jax.processes import submission

    return 0 if submission.collect(args.out, say=print) is not None else 3


def _say_replaced(out, replaced: str | None) -> None:
    if replaced is not None:
        print(f"twoobserve: --force: {out} holds {replaced}; it is replaced when the new "
              f"result is complete", file=sys.stderr)


def _announce(experiment, workers: int, checkpoint) -> None:
    """Warn, before it starts, of a run that will take long or put much on disk."""
    import tempfile

    import numpy as np

    from twoobserve_jax.run import memory

    if experiment.max_steps is None:
        print("twoobserve: episodes are unbounded, as in the paper: a trapped lane can take "
              "10^8 steps or more; --max-steps N caps them", file=sys.stderr)
    fewest = experiment.fewest_steps
    seconds = fewest * STEP_SECONDS / workers
    if seconds > LONG_RUN_SECONDS:
        print(f"twoobserve: warning: this run takes at least {fewest:,} steps (lanes x "
              f"episodes x joint optimum); at about {STEP_SECONDS * 1e6:.1f} us a step on "
              f"{workers} worker(s) that is at least {seconds / 3600:.1f} hours, and the first "
              f"episodes are much longer than the optimum", file=sys.stderr)
    if experiment.learner in PAIR_TABLE_LEARNERS:
        from twoobserve_jax.world.tables import sight_table_seconds

        cells, seconds = experiment.map.n_free, sight_table_seconds(experiment.map)
        if seconds > LONG_TABLES_SECONDS:
            print(f"twoobserve: note: {experiment.learner} reads the map's sight table "
                  f"({cells:,} x {cells:,} cells); building it takes about {seconds:.0f} s",
                  file=sys.stderr)
    metrics = int(np.prod(experiment.metrics_shape, dtype=np.int64)) * 8
    mapped = not memory.fits_in_memory(metrics) or workers > 1 or checkpoint is not None
    if metrics > LARGE_METRICS_BYTES or (mapped and metrics > LARGE_METRICS_BYTES / 10):
        where = (f"{checkpoint.directory}/metrics.npy" if checkpoint is not None
                 else f"a memory-mapped file in {tempfile.gettempdir()} (set TMPDIR to move "
                      f"it; removed when the run ends)" if mapped else "memory")
        print(f"twoobserve: warning: the metrics take {memory.human(metrics)}, in {where}",
              file=sys.stderr)


def _checkpointing(args):
    """The run's Checkpointing from --checkpoint-every / --checkpoint / --resume, or None."""
    from pathlib import Path

    from twoobserve_jax.files.checkpoint import DEFAULT_EVERY_SECONDS, Checkpointing

    every = args.checkpoint_every  # its range is checked where the checkpoint opens
    if args.resume is not None:
        directory = Path(args.resume)
        if not directory.is_dir():
            raise UsageError(f"--resume {directory}: no such checkpoint directory")
        return Checkpointing(directory, DEFAULT_EVERY_SECONDS if every is None else every,
                             resume=True)
    if every is None:
        if args.checkpoint is not None:
            raise UsageError("--checkpoint DIR needs --checkpoint-every SECONDS")
        return None
    directory = Path(args.checkpoint or f"{Path(args.out)}.checkpoint")
    if directory.exists() and any(directory.iterdir()):
        raise UsageError(f"--checkpoint {directory}: the directory is not empty: resume it with "
                         f"--resume {directory}, or remove it")
    return Checkpointing(directory, every)


def cmd_merge(args) -> int:
    from twoobserve_jax.files.results import merge_results

    _say_replaced(args.out, check_result_dir(args.out, args.force, "--out"))
    path = merge_results(args.parts, args.out, force=args.force, option="--out")
    print(f"merged {len(args.parts)} parts into {path}", file=sys.stderr)
    return 0


def cmd_report(args) -> int:
    from twoobserve_jax.analysis import report
    from twoobserve_jax.files.results import load_config

    for option, path in (("--csv", args.csv), ("--json", args.json)):  # before reading
        if path is not None:
            check_file(path, args.force, option)
    rows = report.sweep_table(args.run, tail=args.tail, by=args.by, statistic=args.statistic,
                              sort=args.sort, descending=args.descending)
    config = load_config(args.run)
    tail = report.read_tail(config, args.tail)  # the episodes (checkpoints) it read
    if args.csv:
        write_file(args.csv, lambda p: p.write_text(csv_text(rows)), args.force, "--csv")
    if args.json:
        write_file(args.json, lambda p: p.write_text(report.to_json(
            rows, run=str(args.run), tail=tail, by=args.by, statistic=args.statistic)),
            args.force, "--json")
    print(report.markdown(rows, args.statistic, tail, unit=report.unit_of(config)), end="")
    return 0


def cmd_plot(args) -> int:
    from twoobserve_jax.analysis import report
    from twoobserve_jax.analysis.plots import heatmap_figure, sweep_figure
    from twoobserve_jax.analysis.statistics import STATISTIC_TEXT, window_text

    suffix = os.path.splitext(args.out)[1].lower()
    if suffix not in FIGURE_SIGNATURES and not os.path.isdir(args.out):
        raise UsageError(f"--out {args.out}: a figure's file name ends in "
                         f"{', '.join(FIGURE_SIGNATURES)} (the format is read from it)")
    figure = {"force": args.force, "option": "--out", "replaceable": is_figure,
              "what": "a figure"}
    check_file(args.out, **figure)
    if args.heatmap:
        axes = tuple(a.strip() for a in args.heatmap.split(","))
        if len(axes) != 2:
            raise UsageError(f"--heatmap {args.heatmap!r}: expected two axes, A,B")
        values, values_a, values_b, config = report.heatmap_values(
            args.run, axes, args.metric, args.tail, args.statistic)
        title = (f"{config['learner']} on {config['map']['name']}: {args.metric}, last "
                 f"{report.read_tail(config, args.tail)} {report.unit_of(config)}s per seed, "
                 f"{args.statistic} over seeds")
        write_file(args.out, lambda p: heatmap_figure(values, axes[0], values_a, axes[1],
                                                      values_b, args.metric, title, p),
                   **figure)
    else:
        lines, sweep = report.sweep_curves(args.run, args.metric, args.window, args.by,
                                           args.statistic)
        window = sweep.default_window if args.window is None else args.window
        title = (f"{sweep.config['learner']} on {sweep.config['map']['name']}: {args.metric}, "
                 f"{window_text(window, sweep.unit)}; {STATISTIC_TEXT[args.statistic]}")
        x, label = sweep.x_values()
        write_file(args.out, lambda p: sweep_figure(lines, args.metric, title, p, x, label),
                   **figure)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def cmd_paper(args) -> int:
    from twoobserve_jax.protocols.paper import run_paper

    _cache(args)
    run_paper(args.out, quick=args.quick, force=args.force, quiet=args.quiet,
              seeds=args.seeds, episodes=args.episodes, max_steps=args.max_steps,
              evaluation=args.eval,
              dtype=args.dtype, workers=args.workers, pin=args.pin,
              command=recorded_command(args.argv), submission=protocol_submission(args))
    return 0


def cmd_suite(args) -> int:
    from twoobserve_jax.protocols.suite import parse_caps, run_suite

    caps = parse_caps(args.cap)
    maps = BUNDLED_MAPS if args.maps is None else tuple(
        name for given in args.maps for name in given.split(","))
    _cache(args)
    run_suite(args.out, quick=args.quick, force=args.force, quiet=args.quiet, seeds=args.seeds,
              episodes=args.episodes, max_steps=args.max_steps, caps=caps, dtype=args.dtype,
              maps=maps, evaluation=args.eval, workers=args.workers, pin=args.pin,
              command=recorded_command(args.argv), submission=protocol_submission(args),
              pilot=args.pilot, pilot_cap=args.pilot_cap)
    return 0


def recorded_command(argv) -> str:
    """The command line as a protocol's run record keeps it: an absolute ``--out`` is written
    OUT, so that the record names no folder of the machine it ran on."""
    words, previous = ["twoobserve"], None
    for word in argv:
        name, equals, value = word.partition("=")
        if previous == "--out" and os.path.isabs(word):
            word = "OUT"
        elif name == "--out" and equals and os.path.isabs(value):
            word = "--out=OUT"
        words.append(word)
        previous = word
    return " ".join(words)


def _cache(args) -> None:
    if not getattr(args, "no_cache", False):
        from twoobserve_jax.run.compile_cache import enable_compilation_cache
        enable_compilation_cache()
