"""Safe files: atomic writes (any file, ``.npz`` in particular) and checked ``.npz`` reads
(no pickles, clear errors). Shared by the bank, the collector, the loaders and the checkpoints."""

from __future__ import annotations

import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Write a file through ``write(fileobj)`` into a temporary file in the same folder, fsync,
    then rename it onto ``path``: a crash (even SIGKILL) leaves the old file or the new one,
    never half a file. The file gets mode 0644 (``mkstemp`` creates 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """:func:`atomic_write` of a bytes object."""
    atomic_write(path, lambda fh: fh.write(data))


def atomic_savez(path: str | os.PathLike, **arrays) -> None:
    """A compressed ``.npz`` written with :func:`atomic_write` (a file object, so numpy adds no
    ``.npz`` suffix)."""
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))


def load_checked(
    path: str | os.PathLike,
    kind: str,
    required,
    version_key: str,
    version: int | tuple[int, ...],
    keep: Callable[[str], bool] | None = None,
) -> dict[str, np.ndarray]:
    """Read ``path`` into a dict; ValueError naming the file if it is corrupt, truncated,
    lacks ``required`` keys (a foreign file) or has a ``version_key`` value that is not
    ``version`` (one, or a tuple of the versions the caller reads).

    ``keep(name)`` selects the arrays to decompress (``version_key`` is always read); the
    ``required`` check still covers every name in the file, so a header-only read of a large
    file gives the same errors at a fraction of the cost (a damaged array left out is only
    found by a full read)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            names = list(f.files)
            data = {k: f[k] for k in names if keep is None or k == version_key or keep(k)}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{kind} {path} is corrupt or truncated: {exc}") from None
    missing = [k for k in required if k not in names]
    if missing:
        article = "an" if kind[0].lower() in "aeiou" else "a"
        raise ValueError(f"{path} is not {article} {kind} (missing {missing})")
    versions = version if isinstance(version, tuple) else (version,)
    if int(data[version_key]) not in versions:
        raise ValueError(
            f"{path}: {kind} version {int(data[version_key])}, this package reads "
            f"version {' or '.join(map(str, versions))}"
        )
    return data
