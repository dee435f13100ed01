"""Result directories: metrics.npz + config.json (+ tables.npz), written atomically.

A result is written to a temporary sibling directory and renamed into place,
so an interrupted or failed run never leaves a half-written result behind.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

import twoobserve_jax
from twoobserve_jax.runner import BLOCK_STEPS


class OutputExistsError(FileExistsError):
    pass


def check_output_dir(out: str | os.PathLike, force: bool) -> Path:
    """Refuse an existing, non-empty output directory unless ``force``; refuse a file."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"output path {path} exists and is not a directory")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise OutputExistsError(f"output directory {path} is not empty (use --force to replace it)")
    return path


def write_atomically(out: str | os.PathLike, files: dict[str, callable], force: bool) -> Path:
    """Write each ``name -> writer(path)`` into a temporary sibling of ``out``, then rename."""
    path = check_output_dir(out, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        for name, writer in files.items():
            writer(tmp / name)
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def versions() -> dict:
    import jax
    import jaxlib
    return {"twoobserve_jax": twoobserve_jax.__version__, "jax": jax.__version__,
            "jaxlib": jaxlib.__version__, "numpy": np.__version__,
            "python": sys.version.split()[0], "platform": platform.platform(),
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()]}


def result_config(result, command: list[str] | None = None) -> dict:
    """Everything config.json records about a result."""
    return {
        "learner": result.learner,
        "map": {"name": result.map.name, "text": result.map.text},
        "seeds": result.seeds,
        "episodes": result.episodes,
        "max_steps": result.max_steps,
        "grid": result.grid,
        "points": result.points,
        "metrics_shape": list(result.metrics["steps"].shape),
        "wall_seconds": result.wall_seconds,
        "compile_seconds": result.compile_seconds,
        "useful_steps": result.useful_steps,
        "executed_lane_steps": result.executed_lane_steps,
        "utilisation": result.utilisation,
        "programs": [vars(p) for p in result.programs],
        "block_steps": BLOCK_STEPS,
        "versions": versions(),
        "command": command,
    }


def save_result(result, out: str | os.PathLike, force: bool = False,
                command: list[str] | None = None) -> Path:
    """Write ``metrics.npz``, ``config.json`` and, if the result kept them, ``tables.npz``."""
    files = {
        "metrics.npz": lambda p: _savez(p, result.metrics),
        "config.json": lambda p: p.write_text(json.dumps(result_config(result, command), indent=2)),
    }
    if result.final_state is not None:
        tables = {}
        for field, value in result.final_state.items():
            if isinstance(value, list):
                tables.update({f"{field}_{g}": v for g, v in enumerate(value)})
            else:
                tables[field] = value
        files["tables.npz"] = lambda p: _savez(p, tables)
    return write_atomically(out, files, force)


def _savez(path: Path, arrays: dict) -> None:
    with open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def load_result(directory: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """(metrics arrays, config) of a result directory."""
    directory = Path(directory)
    with np.load(directory / "metrics.npz") as data:
        metrics = {k: data[k] for k in data.files}
    return metrics, json.loads((directory / "config.json").read_text())
