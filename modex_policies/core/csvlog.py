"""Append-only CSV training logs that a resumed run rewinds to its checkpoint (every trainer of
the zoo: BC, DPPO, PPO)."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from seqgrasp_env.npzio import atomic_write_bytes


def append_row(path: Path, fields: Sequence[str], row: dict[str, Any]) -> None:
    """Append one row (missing fields empty), writing the header first if the file is new."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fields)
        if new:
            writer.writeheader()
        writer.writerow(row)


def read_rows(path: Path) -> list[dict[str, str]]:
    """Every row of a log (strings, as written); [] when there is no log yet."""
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def rewind(path: Path, fields: Sequence[str], key: str, upto: float) -> list[dict[str, str]]:
    """Keep only the rows whose ``key`` is <= ``upto`` (the checkpoint a run resumes from):
    the rows after it will be logged again. Returns the rows kept ([] without a log)."""
    if not path.exists():
        return []
    rows = [r for r in read_rows(path) if float(r[key]) <= upto]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fields)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(path, text.getvalue().encode())  # a kill keeps one whole log
    return rows


def read_log(path: str | Path, what: str = "training log", required: Sequence[str] = ()):
    """The rows of a training log that must exist, with the columns a reader needs.

    The one reader of every trainer's ``log.csv`` (curves, comparisons, resume): a missing file,
    an empty log or a missing column is a ``FileNotFoundError`` / ``ValueError`` naming the file.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "log.csv"
    if not path.exists():
        raise FileNotFoundError(f"{what} {path} does not exist")
    rows = read_rows(path)
    if not rows:
        raise ValueError(f"{what} {path} has no rows")
    missing = [c for c in required if c not in rows[0]]
    if missing:
        raise ValueError(f"{what} {path} lacks the column(s) {', '.join(missing)}")
    return rows
