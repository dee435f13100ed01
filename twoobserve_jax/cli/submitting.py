"""What the command line makes of a job array (``processes.submission``): a submitted run's
shards' arguments, submitit's parameters from the --slurm-* options, and a protocol's
submission."""

from __future__ import annotations

import sys

from twoobserve_jax.options import ConfigError

# The options of `run` that a submitted run's shards do not take: submission.shard_argv
# gives each its own --shard, --workers, --quiet and --out.
SUBMISSION_VALUES = {"--submit", "--shards", "--retries", "--slurm-partition", "--slurm-time",
                     "--slurm-cpus", "--slurm-gpus", "--slurm-extra", "--out", "--workers"}
SUBMISSION_FLAGS = {"--detach", "--force", "--quiet"}


def without_options(argv: list[str], values=SUBMISSION_VALUES, flags=SUBMISSION_FLAGS):
    """``argv`` less the options named in ``values`` (each with its value, as ``--name value``
    or ``--name=value``) and ``flags``."""
    kept, skip = [], False
    for word in argv:
        if skip:
            skip = False
            continue
        name = word.partition("=")[0]
        if name in flags or (name in values and "=" in word):
            continue
        if name in values:
            skip = True
            continue
        kept.append(word)
    return kept


def slurm_options(args) -> dict:
    """submitit's parameters from the --slurm-* options; a ConfigError names a bad one."""
    extra = {}
    for item in args.slurm_extra or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--slurm-extra {item!r}: expected KEY=VALUE, e.g. account=proj")
        extra[key.strip().lstrip("-").replace("-", "_")] = value
    for flag, value, least in (("--slurm-cpus", args.slurm_cpus, 1),
                               ("--slurm-gpus", args.slurm_gpus, 0),
                               ("--slurm-time", args.slurm_time, 1),
                               ("--retries", args.retries, 0)):
        if value is not None and value < least:
            raise ConfigError(f"{flag} {value}: must be at least {least}")
    options = {"timeout_min": args.slurm_time, "cpus_per_task": args.slurm_cpus}
    if args.submit == "slurm":
        options.update(slurm_partition=args.slurm_partition, gpus_per_node=args.slurm_gpus,
                       slurm_additional_parameters=extra or None)
    elif args.slurm_partition or args.slurm_gpus or extra:
        raise ConfigError("--slurm-partition, --slurm-gpus and --slurm-extra need --submit slurm")
    return {k: v for k, v in options.items() if v is not None}


def submit_run(args, experiment, shard) -> int:
    """The run as a job array of --shards jobs (processes.submission)."""
    from twoobserve_jax.processes import submission

    if shard is not None:
        raise ConfigError("--shard with --submit: --shards N makes the shards")
    submission.check_submission(args.submit, args.shards, experiment.n_lanes, args.out,
                                bool(args.resume or args.checkpoint_every))
    options = slurm_options(args)
    say = (lambda line: None) if args.quiet else (lambda line: print(line, file=sys.stderr))
    path = submission.submit(args.submit, without_options(args.argv), args.shards, args.out,
                             options, retries=args.retries, detach=args.detach,
                             force=args.force, say=say)
    if path is not None:
        print(f"merged {args.shards} shards into {path}", file=sys.stderr)
    return 0


def protocol_submission(args) -> dict | None:
    """A protocol's jobs as a job array: {"scheduler", "options", "retries"}, or None."""
    if args.submit is None:
        return None
    from twoobserve_jax.processes.submission import import_submitit

    import_submitit()
    return {"scheduler": args.submit, "options": slurm_options(args), "retries": args.retries}
