"""``python -m benchmarks.tables.publish``: add a harness run's rows to a results folder.

Usage::

    python -m benchmarks.tables --profile paper --out runs/v1_paper          # evaluate
    python -m benchmarks.tables.publish runs/v1_paper --into results/v1 \\
        --name shipped --training-seed 0                                      # publish
    python -m benchmarks.tables.publish runs/v1_sd_seed1 --name seqdiffuser-seed1 \\
        --training-seed 1 --training-command "SEED=1 sh scripts/train_seqdiffuser.sh"
    python -m benchmarks.tables --from-results results/v1                    # rebuild tables

A run is published once per training seed of its checkpoints (the shipped files are training
seed 0; a second seed's files are evaluated by the same command with ``--checkpoint
NAME=PATH`` and published with ``--training-seed 1``). Refused: a run of another benchmark
version than the folder's name, a development-split run, a cell already published for that
training seed, a run whose rows do not match its record. Files are written atomically.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from benchmarks.tables.store import (
    ResultsError,
    cell_key,
    read_run,
    run_folders,
    write_run_files,
)


@dataclass
class PublishCommand:
    """Copy a harness run's cells (run.json, rows.jsonl.gz) into a results folder."""

    run: tyro.conf.Positional[Path]
    """The harness run's --out folder."""
    into: Path = Path("results/v1")
    """The results folder (its name is the benchmark version)."""
    name: str = ""
    """The published run's folder name (letters, digits, - and _)."""
    training_seed: int = 0
    """The training seed of the run's checkpoints (the shipped files: 0)."""
    training_command: str = ""
    """The command that trained the run's checkpoints, as scripts/retrain_on_manifest.sh names
    it (required for a training seed other than 0: such a file stays out of git, so its command
    is what reproduces it; the shipped files' commands are in checkpoints/README.md)."""


def published_cells(into: Path, training_seed: int) -> dict[tuple, tuple[str, dict, list]]:
    """Cells already published for ``training_seed``: key -> (run folder, cell, rows)."""
    if not (into / "runs").is_dir():
        return {}
    cells = {}
    for folder in run_folders(into):
        record, rows = read_run(folder)
        if record.get("training_seed") == training_seed:
            for c in record["cells"]:
                key = cell_key(c)
                cells[key] = (folder.name, c, rows.get(key, []))
    return cells


def drop_republished(record: dict, rows: dict, taken: dict) -> tuple[dict, list[str]]:
    """The run without the cells published before with the same checkpoint and the very same
    rows (a harness run re-reads the reference columns of Table 2 from its cache); a clash
    with other rows is an error."""
    keep, dropped, clash = [], [], []
    for c in record["cells"]:
        key = cell_key(c)
        if key not in taken:
            keep.append(c)
            continue
        run, old, old_rows = taken[key]
        same_file = old["facts"].get("checkpoint_sha256") == c["facts"].get("checkpoint_sha256")
        if same_file and old_rows == rows.get(key, []):
            dropped.append(f"{'/'.join(map(str, key))} (as in {run})")
        else:
            clash.append(f"{'/'.join(map(str, key))} (in {run})")
    if clash:
        raise ResultsError("already published for this training seed: " + ", ".join(clash))
    return {**record, "cells": keep}, dropped


def check_publishable(cmd: PublishCommand, record: dict) -> None:
    if not cmd.name or not all(ch.isalnum() or ch in "-_" for ch in cmd.name):
        raise ResultsError(f"--name {cmd.name!r}: give letters, digits, - and _ only")
    if record.get("benchmark") != cmd.into.name:
        raise ResultsError(
            f"{cmd.run} is a benchmark {record.get('benchmark')!r} run; {cmd.into} holds "
            f"{cmd.into.name!r} results"
        )
    if cmd.training_seed != 0 and not cmd.training_command.strip():
        raise ResultsError(
            f"--training-seed {cmd.training_seed}: give --training-command (the file stays out "
            "of git, so its command is what reproduces it)"
        )
    if record.get("split") != "evaluation":
        raise ResultsError(f"{cmd.run} ran on the {record.get('split')!r} split, not evaluation")
    if (cmd.into / "runs" / cmd.name).exists():
        raise ResultsError(f"{cmd.into / 'runs' / cmd.name} exists: choose another --name")


def publish(cmd: PublishCommand, log=print) -> Path:
    record, rows = read_run(cmd.run)  # checks the rows against the record
    check_publishable(cmd, record)
    record, dropped = drop_republished(record, rows, published_cells(cmd.into, cmd.training_seed))
    if dropped:
        log("left out, published before with the same file and rows: " + ", ".join(dropped))
    if not record["cells"]:
        raise ResultsError(f"{cmd.run}: every cell is published already")
    dest = cmd.into / "runs" / cmd.name
    dest.mkdir(parents=True)
    published = {
        **record,
        "training_seed": cmd.training_seed,
        "training_command": cmd.training_command.strip() or None,
    }
    write_run_files(dest, published, rows)
    read_run(dest)
    return dest


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.cli(PublishCommand, args=argv, prog="python -m benchmarks.tables.publish")
    try:
        dest = publish(cmd)
    except (ResultsError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"published {cmd.run} as {dest} (training seed {cmd.training_seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
