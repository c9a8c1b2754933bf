"""Safe ``.npz`` files: atomic writes and checked reads (no pickles, clear errors)."""

from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np


def atomic_savez(path: str | os.PathLike, **arrays) -> None:
    """Write a compressed ``.npz`` to a temporary file, fsync, then rename onto ``path``:
    a crash leaves either the old file or the new one, never half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:  # a file object: numpy adds no ".npz" suffix
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def load_checked(path: str | os.PathLike, kind: str, required, version_key: str,
                 version: int) -> dict[str, np.ndarray]:
    """Read ``path`` into a dict; ValueError naming the file if it is corrupt, truncated,
    lacks ``required`` keys (a foreign file) or has another ``version_key`` value."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{kind} {path} is corrupt or truncated: {exc}") from None
    missing = [k for k in required if k not in data]
    if missing:
        article = "an" if kind[0].lower() in "aeiou" else "a"
        raise ValueError(f"{path} is not {article} {kind} (missing {missing})")
    if int(data[version_key]) != version:
        raise ValueError(f"{path}: {kind} version {int(data[version_key])}, this package reads "
                         f"version {version}")
    return data
