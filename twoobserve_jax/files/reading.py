"""Reading the files a command is given (results, checkpoints, saved tables): a damaged or
incomplete file is refused with ``DamagedFile`` naming it and what is wrong, never a
traceback from deep inside NumPy, zipfile or json."""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np


class DamagedFile(ValueError):
    """A file a command reads is damaged or incomplete (exit status 2)."""

    def __init__(self, path, what: str):
        self.path = Path(path)
        super().__init__(f"{path} is damaged or incomplete: {what}")


def read_json(path, keys=()) -> dict:
    """A JSON object from ``path`` that has every key of ``keys``."""
    try:
        value = json.loads(Path(path).read_text())
    except UnicodeDecodeError:
        raise DamagedFile(path, "it is not text") from None
    except json.JSONDecodeError as error:
        raise DamagedFile(path, f"not valid JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(value, dict):
        raise DamagedFile(path, f"a JSON object was expected, it holds a {type(value).__name__}")
    missing = [key for key in keys if key not in value]
    if missing:
        raise DamagedFile(path, f"it has no {', '.join(repr(k) for k in missing)}")
    return value


def read_arrays(path, names=()) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` file ``path``, which must hold each of ``names``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise DamagedFile(path, "it is a single array, not an .npz archive")
            arrays = {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, zlib.error, EOFError) as error:
        raise DamagedFile(path, f"not a complete .npz archive ({error})") from None
    except ValueError as error:  # NumPy's word for a file it cannot read as arrays
        raise DamagedFile(path, str(error)) from None
    missing = [name for name in names if name not in arrays]
    if missing:
        raise DamagedFile(path, f"it has no array {', '.join(repr(n) for n in missing)}")
    return arrays
