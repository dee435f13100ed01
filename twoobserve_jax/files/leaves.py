"""A pytree's leaves in one ``.npz`` file, with named values beside them: the one save and
load behind a checkpoint's program state and the lanes one worker hands another.

The caller flattens and unflattens the pytree (``jax.tree``); this module sees NumPy arrays
only, so that files/ loads no JAX. A save is atomic: a reader sees the old file or the new.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twoobserve_jax.files.outputs import write_atomically
from twoobserve_jax.files.reading import DamagedFile, read_arrays


def save_leaves(path, leaves, **named) -> None:
    """Write ``leaves`` (arrays, in the pytree's order) and ``named`` arrays to ``path``."""
    arrays = {f"leaf_{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)}
    clash = set(arrays) & set(named)
    if clash:
        raise ValueError(f"named values may not be called {sorted(clash)}")
    write_atomically(Path(path), lambda handle: np.savez(handle, **arrays, **named))


def load_leaves(path, names=()) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
    """(the leaves in order, the named arrays ``names``) of a ``save_leaves`` file; a damaged
    file or a missing name is refused by the file's name (``reading.DamagedFile``)."""
    arrays = read_arrays(path, names)
    count = sum(name.startswith("leaf_") for name in arrays)
    missing = [f"leaf_{i}" for i in range(count) if f"leaf_{i}" not in arrays]
    if missing:
        raise DamagedFile(path, f"it has no array {missing[0]!r}")
    return [arrays[f"leaf_{i}"] for i in range(count)], {n: arrays[n] for n in names}
