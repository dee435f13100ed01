"""Every example in README.md and docs/ runs as written, in a short form.

Each `twoobserve` command of a bash block is parsed as written (its long form's flags are the
command line's own), then run in order in one directory per page with fewer seeds and
episodes; each Python block runs with the same counts made small. `paper` and `suite` are
parsed here and run in their --quick forms by test_paper.py and test_suite.py."""

import re
import shlex
import time
from pathlib import Path

import pytest

from twoobserve_jax.cli.parser import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# What "run ..." stands for in the examples: a small run of its own.
ELLIPSIS = ["--map", "isr", "--learner", "il"]
SHORT = {"--seeds": "2", "--episodes": "20"}
SHORT_PYTHON = ((r"seeds=\d+", "seeds=2"), (r"episodes=\d[\d_]*", "episodes=20"))


def blocks(page: Path, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", page.read_text(), re.S)


def commands(page: Path) -> list[list[str]]:
    """Each `twoobserve ...` line of the page's bash blocks, continuation lines joined,
    comments dropped, as argv without the program name."""
    found = []
    for block in blocks(page, "bash"):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #", 1)[0].strip()
            # leading NAME=value assignments are dropped: an XLA flag cannot apply in this
            # process (tests/test_instruction_sets.py runs the levels in processes of their own)
            line = re.sub(r"^(\w+=\S+\s+)+", "", line)
            if line.startswith("twoobserve "):
                found.append(shlex.split(line)[1:])
    return found


def expand(argv: list[str]) -> list[str]:
    out = []
    for word in argv:
        out += ELLIPSIS if word == "..." else [word]
    if "..." in argv and "--out" not in out:
        out += ["--out", "runs/small"]
    return out


# A job array's options that only Slurm takes: a Slurm example runs with --submit local.
SLURM_ONLY = ("--slurm-partition", "--slurm-gpus", "--slurm-extra")


def on_this_machine(argv: list[str]) -> list[str]:
    """A --submit slurm example as --submit local, with at most two shards."""
    argv = list(argv)
    if "--submit" in argv:
        argv[argv.index("--submit") + 1] = "local"
        for flag in SLURM_ONLY:
            while flag in argv:
                del argv[argv.index(flag):argv.index(flag) + 2]
        if "--shards" in argv:
            argv[argv.index("--shards") + 1] = "2"
    return argv


def collected(argv: list[str]) -> bool:
    """`twoobserve collect OUT` once the detached run's shards have ended."""
    deadline = time.time() + 300
    while time.time() < deadline:
        status = main(argv)
        if status != 3:  # 3: some shards still running
            return status == 0
        time.sleep(1)
    return False


def short_form(argv: list[str]) -> list[str]:
    argv = on_this_machine(argv)
    for flag, value in SHORT.items():
        if flag in argv:
            argv[argv.index(flag) + 1] = value
        elif argv[0] == "run":
            argv += [flag, value]
    if argv[0] == "deep":  # a few rollouts
        argv[argv.index("--timesteps") + 1] = "8192"
        argv += ["--quiet"]
    if argv[0] == "run":
        argv += [] if "--max-steps" in argv else ["--max-steps", "300"]
        argv += ["--eval", "2", "--quiet"]
        if "--checkpoint-every" in argv:
            argv[argv.index("--checkpoint-every") + 1] = "1"
    return argv


def test_the_pages_have_examples():
    assert sum(len(commands(page)) for page in PAGES) >= 14
    assert sum(len(blocks(page, "python")) for page in PAGES) >= 3


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_command_parses_as_written(page):
    parser = build_parser()
    for argv in commands(page):
        parser.parse_args(expand(argv))  # exits (fails the test) on a flag it does not know


@pytest.mark.parametrize("page", [p for p in PAGES if commands(p)], ids=lambda p: p.name)
def test_every_command_runs(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for argv in commands(page):
        argv = expand(argv)
        if argv[0] in ("paper", "suite"):
            continue  # their --quick forms: test_paper.py, test_suite.py
        if argv[0] == "run" and "--shard" in argv:  # a job array: every shard, so merge works
            shard = argv.index("--shard") + 1
            count = int(argv[shard].split("/")[1])
            out = argv.index("--out") + 1
            for index in range(count):
                argv[shard], argv[out] = f"{index}/{count}", f"parts/{index}"
                assert main(short_form(argv)) == 0, argv
            continue
        if "--resume" in argv:  # the checkpointed run before it finished: nothing to resume
            continue
        if argv[0] == "collect":
            assert collected(argv), argv
            continue
        assert main(short_form(argv)) == 0, argv


@pytest.mark.parametrize("number, code", [
    (number, code) for page in PAGES for number, code in enumerate(blocks(page, "python"))],
    ids=lambda value: value if isinstance(value, int) else "")
def test_every_python_example_runs(number, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for pattern, replacement in SHORT_PYTHON:
        code = re.sub(pattern, replacement, code)
    exec(compile(code, f"example {number}", "exec"), {"__name__": "example"})


def test_long_runs_say_so_and_show_the_cap():
    """An API example runs 2,000 unbounded episodes only if it says it is capped."""
    for page in PAGES:
        for code in blocks(page, "python"):
            if "run_experiment(" in code and "two_robot" in code:
                assert "max_steps=" in code, page
