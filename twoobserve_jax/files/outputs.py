"""Where outputs go, and what ``--force`` may replace there (no JAX, no NumPy).

Every output is written to a temporary sibling and renamed into place, so a reader never sees
half of it. Before anything is computed the destination is checked: its nearest existing
folder must take a new entry, and whatever is there already must be something this project
wrote:

- a result directory (``run``, ``merge``) is replaced only if it is an earlier result: its
  ``config.json`` is a result's, and it holds nothing but a result's files;
- a figure (``plot``) is replaced only if the file there is a figure of a format we write;
- the current directory, any folder above it, the home directory and the file system's root
  are never replaced, with or without ``--force``.

Each refusal names the option, the path as the user gave it and what was found there.
"""

from __future__ import annotations

import json
import csv
import io
import os
import shutil
import tempfile
from pathlib import Path


class OutputExistsError(FileExistsError):
    """An output that cannot be written where it was asked for (exit status 2)."""


# The files a result directory holds; anything else in it is the user's.
RESULT_FILES = frozenset({"metrics.npz", "config.json", "evaluation.npz", "tables.npz"})
# The keys every result's config.json has.
RESULT_KEYS = ("learner", "map", "seeds", "episodes", "points", "metrics_shape")
# The figure formats ``plot`` writes, each with how its files begin.
FIGURE_SIGNATURES = {".png": (b"\x89PNG\r\n\x1a\n",), ".pdf": (b"%PDF",),
                     ".svg": (b"<?xml", b"<svg")}


def umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def follow_umask(path: Path, directory: bool) -> None:
    """Give ``path`` the mode a plain ``mkdir`` or ``open`` would have (mkdtemp and mkstemp
    make theirs private), so that outputs follow the user's umask."""
    os.chmod(path, (0o777 if directory else 0o666) & ~umask())


def _protected(path: Path) -> str | None:
    """Why ``path`` may never be replaced (the current directory, a folder above it, the home
    directory, the root), or None."""
    resolved = path.resolve()
    here = Path.cwd().resolve()
    if resolved == here:
        return "it is the current directory"
    if resolved in here.parents:
        return "it holds the current directory"
    if resolved == Path.home().resolve():
        return "it is the home directory"
    if resolved == Path(resolved.anchor):
        return "it is the root of the file system"
    return None


def check_writable(path: Path, option: str) -> None:
    """Check that ``path``'s nearest existing folder takes a new entry (by making and removing
    an empty folder there, which is what writing will do), before anything is computed."""
    folder = path.absolute().parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise OutputExistsError(f"{option} {path}: {folder} is a file, not a folder")
    try:
        probe = tempfile.mkdtemp(prefix=".twoobserve-probe-", dir=folder)
    except OSError as error:
        raise OutputExistsError(f"{option} {path}: cannot write in {folder} "
                                f"({error.strerror or error})") from None
    os.rmdir(probe)


def result_found(path: Path) -> str:
    """What the earlier result in directory ``path`` is, in words, or an OutputExistsError
    naming why ``path`` is not one (the user's files are never replaced)."""
    entries = sorted(entry.name for entry in path.iterdir())
    others = [name for name in entries if name not in RESULT_FILES]
    if others:
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        raise OutputExistsError(f"it holds files that are not a twoobserve result ({shown}); "
                                f"--force replaces only an earlier result directory")
    try:
        config = json.loads((path / "config.json").read_text())
    except (OSError, ValueError):
        config = None
    if not isinstance(config, dict) or any(key not in config for key in RESULT_KEYS):
        raise OutputExistsError("it has no result's config.json; --force replaces only an "
                                "earlier result directory")
    shape = config.get("metrics_shape") or ["?", "?", "?"]
    map_name = config["map"].get("name", "?") if isinstance(config["map"], dict) else "?"
    return (f"an earlier result ({config['learner']} on {map_name}, "
            f"{len(config['points'])} grid point(s) x {shape[1]} seed(s) x "
            f"{config['episodes']} episodes)")


def check_result_dir(out, force: bool, option: str = "--out") -> str | None:
    """Check that a result directory may be written at ``out``: refused where something there
    is not ours, or (without ``force``) is an earlier result. Returns what ``force`` will
    replace, in words, or None where nothing is replaced."""
    path = Path(out)
    why = _protected(path) if path.exists() else None
    if why:
        raise OutputExistsError(f"{option} {out}: {why}; name a new directory for the result")
    found = None
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{option} {out}: a file is there, not a result directory")
    if path.is_dir() and any(path.iterdir()):
        try:
            found = result_found(path)
        except OutputExistsError as error:
            raise OutputExistsError(f"{option} {out}: {error}") from None
        if not force:
            raise OutputExistsError(f"{option} {out}: {found} is there (--force replaces it)")
    check_writable(path, option)
    return found


def write_directory(out, files: dict, force: bool, option: str = "--out") -> Path:
    """Write each ``name -> writer(path)`` into a temporary sibling of ``out``, then put it in
    place of ``out`` (which ``check_result_dir`` allows, checked again now)."""
    check_result_dir(out, force, option)
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    follow_umask(tmp, directory=True)
    try:
        for name, writer in files.items():
            writer(tmp / name)
        if path.exists():  # an empty folder, or an earlier result: moved aside, then removed
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / "result")
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def is_figure(path: Path) -> bool:
    """Whether ``path`` is a file of a figure format ``plot`` writes (by how it begins)."""
    signatures = FIGURE_SIGNATURES.get(path.suffix.lower())
    if signatures is None or not path.is_file():
        return False
    with open(path, "rb") as handle:
        head = handle.read(64).lstrip()
    return head.startswith(signatures)


def check_file(out, force: bool, option: str = "--out", replaceable=None,
               what: str = "a file") -> None:
    """Check that a single file may be written at ``out``: never a directory; an existing file
    only with ``force``, and only where ``replaceable(path)`` says it is ours."""
    path = Path(out)
    if path.is_dir():
        example = f", e.g. {path / 'curves.png'}" if what == "a figure" else ""
        raise OutputExistsError(f"{option} {out}: it is a directory; name {what} to "
                                f"write{example}")
    if path.exists():
        if not force:
            raise OutputExistsError(f"{option} {out} exists (--force replaces it)")
        if replaceable is not None and not replaceable(path):
            raise OutputExistsError(f"{option} {out}: the file there is not {what}; --force "
                                    f"replaces only {what} written before")
    check_writable(path, option)


def write_file(out, write, force: bool = False, option: str = "--out", replaceable=None,
               what: str = "a file") -> Path:
    """Write one file through ``write(tmp_path)`` to a temporary sibling, then rename it into
    place (``check_file`` allows it, checked again now)."""
    check_file(out, force, option, replaceable, what)
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(handle)
    try:
        write(Path(tmp))
        follow_umask(Path(tmp), directory=False)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def check_protocol_dir(out, names, force: bool, option: str = "--out") -> Path:
    """Check that the files ``names`` of a protocol (paper, suite) may be written into the
    folder ``out``, which may hold other files (they are never touched): refused where
    ``out`` is a file, where any of ``names`` is there already and not ``force``, or where
    the folder takes no new entry."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{option} {out}: a file is there, not a folder")
    existing = [name for name in names if (path / name).exists()]
    if existing and not force:
        shown = ", ".join(existing[:4]) + (" ..." if len(existing) > 4 else "")
        raise OutputExistsError(f"{option} {out} already holds {shown} (--force replaces "
                                f"these files, and no others)")
    check_writable(path / names[0], option)
    return path


def replace_files(out, names, write) -> Path:
    """Call ``write(tmp)`` to write the files ``names`` into a temporary directory inside
    ``out`` (which may hold other files, like results/), then move each into place: a reader
    never sees a half-written file, an error leaves the old files as they were, and no other
    file in ``out`` is touched."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".writing.", dir=out))
    try:
        write(tmp)
        for name in names:
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def write_atomically(path, write) -> None:
    """``write(handle)`` into a temporary sibling of ``path`` (opened as ``open`` opens a new
    file, so the umask applies), flushed to disk, then renamed onto ``path``: a reader finds
    the old file or the whole new one, never a part. The one atomic write of the package's
    own files (checkpoints, hand-offs, records); a user's outputs go through ``write_file``."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def csv_text(rows: list[dict]) -> str:
    """Rows of one table as CSV: a header of the first row's keys, then one line per row (no
    rows: empty). The one CSV writer of the package's outputs."""
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return buffer.getvalue()
