"""Nothing a user has is ever lost: --force replaces only what this project wrote, and an
output that cannot be written is refused before anything is computed, naming the user's path."""

import shutil
import time

import pytest

from twoobserve_jax.cli.parser import main

RUN = ["run", "--map", "isr", "--learner", "il", "--seeds", "1", "--episodes", "3", "--quiet",
       "--eval", "0"]


@pytest.fixture(scope="module")
def earlier(tmp_path_factory):
    """One small result directory, written once; tests copy it."""
    out = tmp_path_factory.mktemp("earlier") / "result"
    assert main([*RUN, "--out", str(out)]) == 0
    return out


def _files(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


def test_force_never_replaces_a_directory_of_the_users(tmp_path, capsys):
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "file.txt").write_text("mine")
    assert main([*RUN, "--out", str(keep), "--force"]) == 2
    err = capsys.readouterr().err
    assert f"--out {keep}" in err and "file.txt" in err and "not a twoobserve result" in err
    assert (keep / "file.txt").read_text() == "mine" and _files(keep) == ["file.txt"]


def test_force_never_replaces_a_result_the_user_added_files_to(tmp_path, earlier, capsys):
    out = tmp_path / "result"
    shutil.copytree(earlier, out)
    (out / "notes.md").write_text("my notes")
    before = _files(out)
    assert main([*RUN, "--out", str(out), "--force"]) == 2
    assert "notes.md" in capsys.readouterr().err
    assert _files(out) == before


def test_force_never_replaces_a_directory_without_a_results_config(tmp_path, capsys):
    out = tmp_path / "looks_like_one"
    out.mkdir()
    (out / "config.json").write_text('{"mine": true}')
    assert main([*RUN, "--out", str(out), "--force"]) == 2
    assert "no result's config.json" in capsys.readouterr().err
    assert (out / "config.json").read_text() == '{"mine": true}'


@pytest.mark.parametrize("where", [".", "..", "home"])
def test_force_never_replaces_the_current_directory_a_parent_or_home(tmp_path, monkeypatch,
                                                                      where, capsys):
    here = tmp_path / "home" / "work"
    here.mkdir(parents=True)
    (here / "data.csv").write_text("1,2")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(here)
    out = {"home": str(tmp_path / "home"), ".": ".", "..": ".."}[where]
    assert main([*RUN, "--out", out, "--force"]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}:" in err
    assert any(words in err for words in ("current directory", "home directory"))
    assert (here / "data.csv").read_text() == "1,2"


def test_force_replaces_an_earlier_result_and_says_what_it_found(tmp_path, earlier, capsys):
    out = tmp_path / "result"
    shutil.copytree(earlier, out)
    assert main([*RUN, "--out", str(out)]) == 2
    assert "an earlier result (il on isr" in capsys.readouterr().err
    assert main([*RUN[:-3], "--eval", "0", "--out", str(out), "--force"]) == 0
    assert "holds an earlier result (il on isr" in capsys.readouterr().err
    assert _files(out) == ["config.json", "metrics.npz"]
    assert [p.name for p in tmp_path.iterdir()] == ["result"]  # nothing left beside it


def test_merge_force_never_replaces_a_directory_of_the_users(tmp_path, earlier, capsys):
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "thesis.tex").write_text("chapter 1")
    assert main(["merge", str(earlier), "--out", str(keep), "--force"]) == 2
    assert "thesis.tex" in capsys.readouterr().err
    assert (keep / "thesis.tex").read_text() == "chapter 1"


def test_plot_force_replaces_only_a_figure(tmp_path, earlier, capsys):
    mine = tmp_path / "mine.png"
    mine.write_text("not a picture")
    assert main(["plot", str(earlier), "--out", str(mine), "--force"]) == 2
    assert "not a figure" in capsys.readouterr().err
    assert mine.read_text() == "not a picture"
    figure = tmp_path / "curves.png"
    assert main(["plot", str(earlier), "--out", str(figure)]) == 0
    assert main(["plot", str(earlier), "--out", str(figure), "--force"]) == 0
    capsys.readouterr()
    assert main(["plot", str(earlier), "--out", str(tmp_path), "--force"]) == 2
    err = capsys.readouterr().err
    assert "it is a directory" in err and "--force replaces" not in err


@pytest.mark.parametrize("name", ["curves", "curves.xyz"])
def test_plot_names_the_formats_it_writes(tmp_path, earlier, name, capsys):
    assert main(["plot", str(earlier), "--out", str(tmp_path / name)]) == 2
    assert ".png, .pdf, .svg" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["run", "merge", "paper"])
def test_an_unwritable_out_is_refused_before_any_compute(tmp_path, earlier, command, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    args = {"run": RUN, "merge": ["merge", str(earlier)], "paper": ["paper", "--quick"]}[command]
    for out in (blocker / "result", "/proc/forbidden"):
        begin = time.perf_counter()
        assert main([*args, "--out", str(out)]) == 2
        assert time.perf_counter() - begin < 2  # nothing was computed or compiled
        err = capsys.readouterr().err
        assert f"--out {out}" in err, err
        assert ".tmp" not in err and "probe" not in err  # no path the user never typed
    assert _files(tmp_path) == ["a_file"]
