"""Append-only CSV training logs that a resumed run rewinds to its checkpoint (every trainer of
the zoo: BC, DPPO, PPO)."""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any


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


def rewind(path: Path, fields: Sequence[str], key: str, upto: float) -> None:
    """Keep only the rows whose ``key`` is <= ``upto`` (the checkpoint a run resumes from):
    the rows after it will be logged again."""
    if not path.exists():
        return
    rows = [r for r in read_rows(path) if float(r[key]) <= upto]
    tmp = path.with_name(path.name + ".tmp")  # rename over the log: a kill keeps one whole log
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fields)
        writer.writeheader()
        writer.writerows(rows)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
