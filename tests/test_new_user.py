"""What a new user meets: huge requests refused at once, listing maps compiles nothing,
outputs follow the umask, every option's help has its text and default."""

import argparse
import os
import stat
import subprocess
import sys
import time

import pytest

from twoobserve_jax.cli.parser import build_parser, main


def test_a_huge_seed_count_is_refused_at_once_and_writes_nothing(tmp_path):
    out = tmp_path / "x"
    begin = time.time()
    done = subprocess.run([sys.executable, "-m", "twoobserve_jax", "run", "--map",
                           "tunnel_to_goal", "--learner", "il", "--seeds", "1000000000",
                           "--episodes", "10000", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert time.time() - begin < 5
    assert done.returncode == 2, done.stderr
    assert "560.0 TB" in done.stderr and "--seeds 1,000,000,000" in done.stderr
    assert "--shard" in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_seeds_out_of_range_name_their_flags(tmp_path, capsys):
    assert main(["run", "--map", "isr", "--learner", "il", "--first-seed", str(2 ** 32 - 2),
                 "--seeds", "5", "--out", str(tmp_path / "o")]) == 2
    assert "--first-seed 4294967294 --seeds 5" in capsys.readouterr().err


def test_listing_the_maps_compiles_nothing():
    code = ("import sys; from twoobserve_jax.cli.parser import main; main(['maps']); "
            "print('jax' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("False")  # JAX is never imported, so nothing compiles
    assert "cmu" in done.stdout and " 33 " in done.stdout


def _modes(root) -> dict:
    return {p.relative_to(root).as_posix(): stat.S_IMODE(p.stat().st_mode)
            for p in [root, *root.rglob("*")]}


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_outputs_follow_the_umask(tmp_path, umask):
    previous = os.umask(umask)
    try:
        run = tmp_path / "run"
        assert main(["run", "--map", "isr", "--learner", "il", "--seeds", "2", "--episodes",
                     "5", "--grid", "alpha=0.1,0.2", "--save-tables", "--quiet", "--no-cache",
                     "--out", str(run)]) == 0
        assert main(["report", str(run), "--csv", str(tmp_path / "t.csv"), "--json",
                     str(tmp_path / "t.json")]) == 0
        assert main(["plot", str(run), "--out", str(tmp_path / "c.png")]) == 0
        assert main(["plot", str(run), "--heatmap", "alpha,alpha", "--out",
                     str(tmp_path / "h.png")]) == 2
    finally:
        os.umask(previous)
    for name, mode in _modes(tmp_path).items():
        if name == ".":
            continue
        wanted = (0o777 if (tmp_path / name).is_dir() else 0o666) & ~umask
        assert mode == wanted, (name, oct(mode), oct(wanted))


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def test_every_option_of_every_subcommand_has_help_and_its_default():
    parser = build_parser()
    for name, sub in _subparsers(parser).items():
        text = sub.format_help()
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, (name, action.dest)
            help_line = sub.formatter_class(name)._get_help_string(action)
            if action.option_strings and not isinstance(
                    action, (argparse._StoreTrueAction, argparse._AppendAction)):
                assert "default" in help_line or "(required)" in help_line, (name, action.dest)
        assert "``" not in text, name
    assert "``" not in parser.format_help()
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0


def test_params_lists_a_learners_parameters_and_only_those(capsys):
    assert main(["params", "il"]) == 0
    out = capsys.readouterr().out
    assert "alpha" in out and "lam" not in out
    assert main(["params", "2observe"]) == 0
    out = capsys.readouterr().out
    for name in ("lam", "K", "L", "danger", "features", "fallback", "gla_network",
                 "gla_optimizer", "gla_feedback"):
        assert name in out, name
    assert "adam" in out and "``" not in out


def test_a_long_run_and_large_metrics_are_announced_before_they_start(capsys):
    from twoobserve_jax.cli.commands import _announce
    from twoobserve_jax.run.experiment import prepare

    experiment = prepare("tunnel_to_goal", "il", seeds=10, episodes=100_000_000)
    _announce(experiment, 1, None)
    err = capsys.readouterr().err
    # 10 lanes x 1e8 episodes x 11 steps at least; 56 GB of metrics, memory-mapped
    assert "at least 11,000,000,000 steps" in err and "hours" in err
    assert "56.0 GB" in err
    small = prepare("tunnel_to_goal", "il", seeds=4, episodes=100)
    _announce(small, 1, None)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "episodes are unbounded" in err[0] and "--max-steps N" in err[0]
    capped = prepare("tunnel_to_goal", "il", seeds=4, episodes=100, max_steps=50)
    _announce(capped, 1, None)
    assert capsys.readouterr().err == ""


def test_a_terminals_progress_line_fits_its_width(monkeypatch):
    import io
    import os as _os
    import shutil

    from twoobserve_jax.run.host import Progress
    from twoobserve_jax.run.progress import ProgressPrinter

    monkeypatch.setattr(shutil, "get_terminal_size", lambda fallback=None: _os.terminal_size((80, 24)))
    stream = io.StringIO()
    printer = ProgressPrinter("2observe on cmu", stream=stream, tty=True)
    printer(0, 1, {"danger": "possible", "features": "distance"},
            Progress(12_345, 100_000, 10 ** 9, 977, 12.5, 94_293_106, 10 ** 8))
    drawn = stream.getvalue().split("\r\033[K")[-1]
    assert 0 < len(drawn) < 80 and "ETA" in drawn
    printer(0, 1, {}, Progress(100_000, 100_000, 10 ** 9, 0, 20.0, 0, 10 ** 8))
    assert stream.getvalue().endswith("\n") and "lane-steps/s" in stream.getvalue()
