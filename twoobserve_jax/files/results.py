"""Result directories: metrics.npz + config.json (+ tables.npz, evaluation.npz), written atomically.

A result is written to a temporary sibling directory and renamed into place,
so an interrupted or failed run never leaves a half-written result behind.
"""

from __future__ import annotations

import json
import os
import platform
import re
import sys
from pathlib import Path

import numpy as np

import twoobserve_jax
from twoobserve_jax import shards
from twoobserve_jax.files.outputs import RESULT_KEYS, check_result_dir, write_directory
from twoobserve_jax.files.reading import DamagedFile, read_arrays, read_json
from twoobserve_jax.options import ConfigError, describe
from twoobserve_jax.primitives import backend


def versions() -> dict:
    import jax
    import jaxlib
    return {"twoobserve_jax": twoobserve_jax.__version__, "jax": jax.__version__,
            "jaxlib": jaxlib.__version__, "numpy": np.__version__,
            "python": sys.version.split()[0], "platform": platform.platform(),
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
            "instruction_set": backend.instruction_set()}


def result_config(result, command: list[str] | None = None) -> dict:
    """Everything config.json records about a result."""
    from twoobserve_jax.engine import BLOCK_STEPS

    return {
        "learner": result.learner,
        "map": {"name": result.map.name, "text": result.map.text},
        "seeds": result.seeds,
        "episodes": result.episodes,
        "max_steps": result.max_steps,
        "step_cap": (f"{result.max_steps} steps per episode" if result.max_steps is not None
                     else "none: episodes are unbounded"),
        "dtype": result.dtype,
        "grid": {k: [describe(v) for v in values] for k, values in result.grid.items()},
        "points": [{k: describe(v) for k, v in point.items()} for point in result.points],
        "metrics_shape": list(result.metrics["steps"].shape),
        "wall_seconds": result.wall_seconds,
        "compile_seconds": result.compile_seconds,
        "useful_steps": result.useful_steps,
        "executed_lane_steps": result.executed_lane_steps,
        "utilisation": result.utilisation,
        "programs": [{**vars(p), "static": {k: describe(v) for k, v in p.static.items()},
                      "utilisation": p.utilisation} for p in result.programs],
        "memory_estimate": (None if getattr(result, "memory", None) is None
                            else result.memory._asdict()),
        "block_steps": BLOCK_STEPS,
        "shard": None if result.shard is None else list(result.shard),
        "versions": versions(),
        "command": command,
    }


def save_result(result, out: str | os.PathLike, force: bool = False,
                command: list[str] | None = None, option: str = "out") -> Path:
    """Write ``metrics.npz``, ``config.json`` and, if the result kept them, ``tables.npz``
    and ``evaluation.npz`` into the new directory ``out``; with ``force`` an earlier result
    there is replaced, never anything else (``outputs.check_result_dir``). ``option``: how
    errors name ``out``."""
    metrics = result.metrics
    if result.shard is not None:  # a partial result keeps only its own lanes, [K, E, ...]
        mask = result.lane_mask
        metrics = {name: value[mask] for name, value in result.metrics.items()}
        metrics["lane_index"] = np.flatnonzero(mask.reshape(-1))
    files = {
        "metrics.npz": lambda p: savez(p, metrics),
        "config.json": lambda p: p.write_text(json.dumps(result_config(result, command), indent=2)),
    }
    if result.evaluation is not None:
        evaluation = result.evaluation
        if result.shard is not None:
            evaluation = {name: value[result.lane_mask] for name, value in evaluation.items()}
            evaluation["lane_index"] = metrics["lane_index"]
        files["evaluation.npz"] = lambda p: savez(p, evaluation)
    if result.learned is not None:
        learned = learned_to_files(result.learned)
        files["tables.npz"] = lambda p: savez(p, learned)
    return write_directory(out, files, force, option)


def savez(path: Path, arrays: dict) -> None:
    with open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def load_config(directory: str | os.PathLike) -> dict:
    """The config.json of a result directory (``DamagedFile`` if it is not a result's)."""
    return read_json(Path(directory) / "config.json", (*RESULT_KEYS, "grid"))


def load_result(directory: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """(metrics arrays, config) of a result directory."""
    directory = Path(directory)
    return read_arrays(directory / "metrics.npz", ("steps",)), load_config(directory)


def load_evaluation(directory: str | os.PathLike) -> dict[str, np.ndarray] | None:
    """The greedy evaluation of a result directory (``evaluation.npz``: name -> [G, S, V],
    ``own_steps`` [G, S, V, n]), or None if the run had none."""
    path = Path(directory) / "evaluation.npz"
    if not path.exists():
        return None
    arrays = read_arrays(path)
    missing = [name for name in ("steps", "own_steps") if name not in arrays]
    if missing and "lane_index" not in arrays:  # a shard without lanes has no arrays
        raise DamagedFile(path, f"it has no array {', '.join(map(repr, missing))}")
    return arrays


MERGE_KEYS = ("learner", "map", "seeds", "episodes", "max_steps", "dtype", "grid", "points",
              "block_steps")


class MergeError(ValueError):
    pass


def merge_results(directories: list, out, force: bool = False, option: str = "out") -> Path:
    """Join the partial results of ``run --shard I/N`` (I = 0..N-1, each once) into one result
    equal to the unsharded run, written to ``out`` as ``save_result`` writes one."""
    check_result_dir(out, force, option)
    if not directories:
        raise MergeError("merge needs at least one partial result")
    parts = []
    for directory in directories:
        if not (Path(directory) / "config.json").exists():
            raise MergeError(f"{directory} is not a result directory (no config.json)")
        metrics, config = load_result(directory)
        if config.get("shard") is None:
            raise MergeError(f"{directory} is not a partial result (run with --shard I/N)")
        parts.append((str(directory), metrics, config))
    counts = {c["shard"][1] for _, _, c in parts}
    if len(counts) != 1:
        raise MergeError(f"the parts come from different shard counts: {sorted(counts)}")
    count = counts.pop()
    first = parts[0][2]
    seen: dict[int, str] = {}
    for directory, _, config in parts:
        for key in MERGE_KEYS:
            if config.get(key) != first.get(key):
                raise MergeError(f"{directory} does not match {parts[0][0]}: its {key} differs")
        index = config["shard"][0]
        if index in seen:
            raise MergeError(f"shard {index}/{count} given twice: {seen[index]} and {directory}")
        seen[index] = directory
    missing = sorted(set(range(count)) - set(seen))
    if missing:
        raise MergeError(f"missing shard(s) {', '.join(f'{i}/{count}' for i in missing)}")
    shape = first["metrics_shape"]  # [G, S, E]
    ran = np.concatenate([metrics["lane_index"] for _, metrics, _ in parts])
    if len(ran) != shape[0] * shape[1] or set(ran.tolist()) != set(range(len(ran))):
        raise MergeError(f"the parts' lanes do not cover the grid once each ({len(ran)} lanes "
                         f"for {shape[0] * shape[1]}, {len(set(ran.tolist()))} distinct): were "
                         f"they run by different versions of twoobserve-jax?")
    merged = _merge_partial([metrics for _, metrics, _ in parts], shape)
    evaluations = [load_evaluation(d) for d, _, _ in parts]
    if any(e is not None for e in evaluations) and not all(e is not None for e in evaluations):
        raise MergeError("some parts have evaluation.npz and some not: run every shard with "
                         "the same --eval")
    config = dict(first)
    config.update(
        shard=None, merged_from=[d for d, _, _ in sorted(parts, key=lambda p: p[2]["shard"][0])],
        wall_seconds=max(c["wall_seconds"] for _, _, c in parts),
        compile_seconds=sum(c["compile_seconds"] for _, _, c in parts),
        useful_steps=sum(c["useful_steps"] for _, _, c in parts),
        executed_lane_steps=sum(c["executed_lane_steps"] for _, _, c in parts),
        programs=[p for _, _, c in parts for p in c["programs"]])
    config["utilisation"] = config["useful_steps"] / max(config["executed_lane_steps"], 1)
    files = {"metrics.npz": lambda p: savez(p, merged),
             "config.json": lambda p: p.write_text(json.dumps(config, indent=2))}
    if evaluations[0] is not None:
        evaluation = _merge_partial(evaluations, shape)
        files["evaluation.npz"] = lambda p: savez(p, evaluation)
    with_learned = [(Path(d) / "tables.npz").exists() for d, _, _ in parts]
    if any(with_learned):
        if not all(with_learned):
            missing = [d for (d, _, _), has in zip(parts, with_learned) if not has]
            raise MergeError(f"some parts have tables.npz and {', '.join(missing)} not: run "
                             f"every shard with --save-tables, or none")
        try:
            learned = learned_to_files(shards.merge_lanes(
                [piece for d, metrics, _ in parts for piece in shards.point_pieces(
                    _learned(Path(d) / "tables.npz", *shape[:2]),
                    _lanes_of(metrics["lane_index"], shape))], *shape[:2]))
        except ConfigError as error:
            raise MergeError(str(error)) from None
        files["tables.npz"] = lambda p: savez(p, learned)
    return write_directory(out, files, force, option)


def _merge_partial(parts: list[dict], shape) -> dict[str, np.ndarray]:
    """Partial results' per-lane arrays ([K, ...] each with its ``lane_index``) as whole-grid
    arrays [G, S, ...], by the one merge."""
    pieces = [(arrays["lane_index"], {k: v for k, v in arrays.items() if k != "lane_index"})
              for arrays in parts]
    return shards.merge_lanes(pieces, *shape[:2], whole=True)


def _lanes_of(lane_index: np.ndarray, shape) -> np.ndarray:
    """[G, S] bool: the lanes a partial result ran, from its ``lane_index``."""
    mask = np.zeros(shape[0] * shape[1], bool)
    mask[lane_index] = True
    return mask.reshape(shape[:2])


def _learned(path: Path, n_points: int, n_seeds: int) -> dict:
    arrays = read_arrays(path)
    try:
        return learned_from_files(arrays, n_points, n_seeds)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def learned_to_files(learned: dict) -> dict[str, np.ndarray]:
    """Final tables as the arrays of ``tables.npz``: a stacked field by its name, a field per
    grid point as ``NAME_g``."""
    files = {}
    for name, value in learned.items():
        if isinstance(value, list):
            files.update({f"{name}_{g}": v for g, v in enumerate(value) if v is not None})
        else:
            files[name] = value
    return files


def learned_from_files(arrays: dict, n_points: int, n_seeds: int) -> dict:
    """``learned_to_files``'s inverse."""
    learned: dict = {}
    for name, value in arrays.items():
        # A learner's field names never end in _digits: those are per-point arrays.
        match = re.fullmatch(r"(.+)_(\d+)", name)
        if match and value.shape[:1] == (n_seeds,) and int(match.group(2)) < n_points:
            points = learned.setdefault(match.group(1), [None] * n_points)
            points[int(match.group(2))] = value
        elif not match and value.shape[:2] == (n_points, n_seeds):
            learned[name] = value
        else:
            raise ConfigError(f"tables: {name} has shape {value.shape}, not [G, S, ...] or a "
                              f"grid point's [S, ...]")
    return learned
