"""The results folder: the per-trial rows of every published cell, and the one reader of them.

A harness run writes its cells beside its tables (``OUT/run.json``, ``OUT/rows.jsonl.gz``);
``python -m benchmarks.tables.publish`` copies a run into ``results/<benchmark version>/runs/``
with the training seed of its checkpoints; ``python -m benchmarks.tables --from-results
results/v1`` rebuilds every results table from those rows alone (:mod:`benchmarks.tables.rebuild`).
The schema is documented in ``results/README.md``:

* ``run.json``: ``format``, ``benchmark`` (v1), ``frozen_manifest`` (the manifest id the trials
  ran on), ``commit`` (of the code that ran them), ``profile``, ``split``, ``seeds``, ``stages``,
  ``oppositions``, ``trials_per_os``, ``episode_specs_sha256`` (per protocol), ``training_seed``
  and ``training_command`` (set when published: the seed and the command that trained the run's
  checkpoints) and ``cells``: one entry per (kind, protocol, name) with the method,
  title, checkpoint path and sha256, status, error, number of rows and ``facts`` (trained-on
  manifest, cameras, T_a / T_p, a labelled variant's ``test_time`` settings);
* ``rows.jsonl.gz``: one JSON object per trial, its cell's ``kind``, ``protocol`` and ``name``
  and then the trial row exactly as the evaluation wrote it (seed, stage, opposition, trial,
  env_seed, history, start_history, valid, success, os_respected, steps, error, note, ...).
"""

from __future__ import annotations

import gzip
import io
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.tables.table_writers import checkpoint_action_steps, result_cameras
from modex_policies.evaluation.cache import MethodResult, checkpoint_trained_on, shown_path
from seqgrasp_env.data.manifest import sha256_file
from seqgrasp_env.npzio import atomic_write_bytes

FORMAT = 1
RUN_FILE, ROWS_FILE = "run.json", "rows.jsonl.gz"
#: What a cell measures: stage trials on SeqGrasp-v0 (Tables 1 and 2), on SeqGrasp-Robust-v0, on
#: the model with the held-out meshes (their nominal side and the unseen targets), and full
#: sequences (sequential spawn and clutter), and the selection benchmark's arms (the arm in the
#: cell's ``protocol`` field: selector, random, fixed).
KINDS = (
    "stage", "robust", "unseen-nominal", "unseen", "sequence", "sequence-clutter", "selection"
)  # fmt: skip
CELL_KEY = ("kind", "protocol", "name")
#: Run facts that must agree across the runs of one results folder (like-for-like cells).
SHARED_FACTS = ("benchmark", "frozen_manifest", "seeds", "stages", "oppositions", "trials_per_os")
RUN_FACTS = (*SHARED_FACTS, "commit", "profile", "split", "episode_specs_sha256")

Cell = tuple[str, str, MethodResult]  # (kind, protocol, result)


@dataclass
class Part:
    """One training seed's published cell: its seed, cell record, run folder name and rows."""

    seed: Any
    cell: dict[str, Any]
    run: str
    rows: list[dict[str, Any]]


class ResultsError(ValueError):
    """A results folder or run that cannot be read as published rows (names the file)."""


# ---------------------------------------------------------------------------- writing
def live_facts(r: MethodResult, ran_on: str | None) -> dict[str, Any]:
    """The facts the tables print about a live column's checkpoint, read from the file."""
    path = Path(r.checkpoint) if r.checkpoint else None
    have = path is not None and path.exists()
    steps = checkpoint_action_steps(path) if have else None
    return {
        "checkpoint_sha256": sha256_file(path) if have else None,
        "trained_on_manifest": checkpoint_trained_on(path),
        "cameras": list(result_cameras(r)) if have or path is None else [],
        "action_steps": list(steps) if steps else None,
        "ran_on_manifest": ran_on,
        **({"test_time": r.test_time} if r.test_time else {}),  # a labelled variant's
    }


def cell_record(kind: str, protocol: str, r: MethodResult, ran_on: str | None) -> dict:
    facts = r.facts or live_facts(r, ran_on)
    return {
        "kind": kind,
        "protocol": protocol,
        "name": r.name,
        "method": r.method,
        "title": r.title,
        "checkpoint": shown_path(Path(r.checkpoint)) if r.checkpoint else None,
        "status": r.status,
        "error": r.error,
        "n_rows": len(r.rows),
        "facts": facts,
    }


def unique_cells(cells: Iterable[Cell]) -> list[Cell]:
    """Each (kind, protocol, name) once: Table 2's reference columns are Table 1's cells."""
    seen: dict[tuple[str, str, str], Cell] = {}
    for kind, protocol, r in cells:
        seen.setdefault((kind, protocol, r.name), (kind, protocol, r))
    return list(seen.values())


def gzip_bytes(text: str) -> bytes:
    """Deterministic gzip (no timestamp or name in the header): equal rows, equal bytes."""
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", mtime=0, filename="") as f:
        f.write(text.encode())
    return buf.getvalue()


def cell_key(cell: dict[str, Any]) -> tuple:
    """A cell's (kind, protocol, name)."""
    return tuple(cell[k] for k in CELL_KEY)


def write_run_files(folder: Path, record: dict[str, Any], rows: dict[tuple, list[dict]]) -> None:
    """``folder/rows.jsonl.gz`` (each cell's rows, in the record's cell order, each row led by
    its cell key) and ``folder/run.json``, both atomic."""
    lines = [
        json.dumps({**dict(zip(CELL_KEY, cell_key(c), strict=True)), **row})
        for c in record["cells"]
        for row in rows[cell_key(c)]
    ]
    atomic_write_bytes(folder / ROWS_FILE, gzip_bytes("".join(line + "\n" for line in lines)))
    atomic_write_bytes(folder / RUN_FILE, (json.dumps(record, indent=1) + "\n").encode())


def write_run(
    out: Path, cells: Iterable[Cell], manifest: dict[str, Any], tables: dict[str, list[str]]
) -> None:
    """``OUT/run.json`` and ``OUT/rows.jsonl.gz``: a harness run's cells in the results format
    (``manifest``: the run's ``manifest.json``; ``tables``: "table1" / "table2" column names)."""
    cells = unique_cells(cells)
    context = next(iter((manifest.get("context") or {}).values()), {})
    ran_on = context.get("manifest")  # the id of the frozen manifest the trials ran on
    record = {
        "format": FORMAT,
        **{k: manifest.get(k) for k in RUN_FACTS if k != "frozen_manifest"},
        "frozen_manifest": ran_on,
        "row_code": context.get("row_code"),  # digest of the code that produced the rows
        "training_seed": None,
        # each table's columns in the run's order (Table 2 shares MoDex-BC / MoDex with Table 1)
        "tables": tables,
        "cells": [cell_record(k, p, r, ran_on) for k, p, r in cells],
    }
    write_run_files(out, record, {(k, p, r.name): r.rows for k, p, r in cells})


# ---------------------------------------------------------------------------- reading
def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ResultsError(f"{path} missing: not a harness run or published run folder")
    try:
        data = json.loads(path.read_text())
    except ValueError as e:
        raise ResultsError(f"{path}: corrupt JSON ({e})") from e
    if not isinstance(data, dict) or data.get("format") != FORMAT or "cells" not in data:
        raise ResultsError(f"{path}: not a results run record (format {FORMAT} with cells)")
    return data


def _read_rows(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise ResultsError(f"{path} missing (the run's per-trial rows)")
    try:
        text = gzip.decompress(path.read_bytes()).decode()
        return [json.loads(line) for line in text.splitlines() if line]
    except (OSError, EOFError, ValueError) as e:
        raise ResultsError(f"{path}: corrupt rows file ({type(e).__name__}: {e})") from e


def read_run(folder: Path) -> tuple[dict[str, Any], dict[tuple, list[dict[str, Any]]]]:
    """A run's record and its rows by cell key; every cell's row count is checked."""
    folder = Path(folder)
    record = _read_json(folder / RUN_FILE)
    by_cell: dict[tuple, list[dict[str, Any]]] = {}
    for row in _read_rows(folder / ROWS_FILE):
        key = tuple(row.pop(k, None) for k in CELL_KEY)
        by_cell.setdefault(key, []).append(row)
    cells = {cell_key(c): c for c in record["cells"]}
    for key, cell in cells.items():
        if key[0] not in KINDS:
            raise ResultsError(f"{folder / RUN_FILE}: cell {key} has unknown kind {key[0]!r}")
        n = len(by_cell.get(key, []))
        if n != cell["n_rows"]:
            raise ResultsError(
                f"{folder}: cell {'/'.join(map(str, key))} lists {cell['n_rows']} rows, "
                f"{ROWS_FILE} holds {n}"
            )
    stray = set(by_cell) - set(cells)
    if stray:
        raise ResultsError(
            f"{folder / ROWS_FILE}: rows of cells not in {RUN_FILE}: {sorted(stray)}"
        )
    return record, by_cell


def run_folders(results_dir: Path) -> list[Path]:
    runs = Path(results_dir) / "runs"
    folders = sorted(p for p in runs.iterdir() if p.is_dir()) if runs.is_dir() else []
    if not folders:
        raise ResultsError(f"{runs} holds no published run (python -m benchmarks.tables.publish)")
    return folders


def published_training_commands(results_dir: Path | str, manifest: str) -> list[str]:
    """The training commands of the runs published in ``results_dir`` whose trials ran on
    ``manifest`` and whose every file was trained on it (none where the folder holds no run
    yet): what a retraining need not redo."""
    runs = Path(results_dir) / "runs"
    if not runs.is_dir():
        return []
    commands = []
    for folder in sorted(p for p in runs.iterdir() if p.is_dir()):
        record = _read_json(folder / RUN_FILE)
        trained = {c["facts"].get("trained_on_manifest") for c in record["cells"]}
        # ran on the manifest, and every file of the run trained on it (an older file's rows,
        # published with its command, are no result of this manifest's step)
        if record.get("training_command") and record.get("frozen_manifest") == manifest:
            if trained == {manifest}:
                commands.append(record["training_command"])
    return list(dict.fromkeys(commands))


def _check_alike(records: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The facts every run shares (refused where two runs differ: not like for like)."""
    first_name, first = next(iter(records.items()))
    for name, rec in records.items():
        for k in SHARED_FACTS:
            if rec.get(k) != first.get(k):
                raise ResultsError(
                    f"runs {first_name} and {name} differ in {k} ({first.get(k)!r} vs "
                    f"{rec.get(k)!r}): their cells are not comparable in one table"
                )
        for protocol, digest in (rec.get("episode_specs_sha256") or {}).items():
            other = (first.get("episode_specs_sha256") or {}).get(protocol, digest)
            if other != digest:
                raise ResultsError(
                    f"runs {first_name} and {name} ran different {protocol} trials "
                    "(episode_specs_sha256 differs)"
                )
        if rec.get("split") != "evaluation":
            raise ResultsError(f"run {name} is on the {rec.get('split')!r} split, not evaluation")
    return {k: first.get(k) for k in SHARED_FACTS}


def _merged_facts(parts: list[Part]) -> dict[str, Any]:
    """One column's facts over its training seeds (cameras and T_a must agree)."""
    facts = [p.cell["facts"] for p in parts]
    for k in ("cameras", "action_steps", "test_time"):
        if len({json.dumps(f.get(k)) for f in facts}) > 1:
            raise ResultsError(f"training seeds of one column differ in {k}: {facts}")
    trained = list(dict.fromkeys(f.get("trained_on_manifest") for f in facts))
    return {
        **facts[0],
        "trained_on_manifest": trained[0] if len(trained) == 1 else ", ".join(map(str, trained)),
        "checkpoints": [
            {"training_seed": p.seed, "sha256": p.cell["facts"].get("checkpoint_sha256"),
             "run": p.run}
            for p in parts
        ],
    }  # fmt: skip


def _column(parts: list[Part]) -> MethodResult:
    """A column from its training seeds' cells; each row tagged with its ``training_seed``."""
    seeds = [p.seed for p in parts]
    first = parts[0].cell
    if len(set(map(str, seeds))) != len(seeds):
        raise ResultsError(
            f"cell {first['kind']}/{first['protocol']}/{first['name']} is published twice for "
            f"one training seed (runs {[p.run for p in parts]}, seeds {seeds})"
        )
    result = MethodResult(first["method"], first["title"], first["checkpoint"], name=first["name"])
    bad = [p for p in parts if p.cell["status"] != "ok"]
    if bad:
        result.status = bad[0].cell["status"]
        result.error = f"training seed {bad[0].seed}: {bad[0].cell['error']}"
    result.rows = [{**row, "training_seed": p.seed} for p in parts for row in p.rows]
    result.facts = _merged_facts(parts)
    result.test_time = dict(result.facts.get("test_time") or {})
    return result


def load_results(results_dir: Path) -> tuple[dict[str, Any], dict[tuple, MethodResult], dict]:
    """Every published cell of a results folder, its training seeds combined into one column:
    ``(shared facts, {(kind, protocol, name): column}, {run: record})``."""
    records: dict[str, dict[str, Any]] = {}
    parts: dict[tuple, list[Part]] = {}
    for folder in run_folders(results_dir):
        record, by_cell = read_run(folder)
        records[folder.name] = record
        for cell in record["cells"]:
            key = cell_key(cell)
            part = Part(record.get("training_seed"), cell, folder.name, by_cell.get(key, []))
            parts.setdefault(key, []).append(part)
    shared = _check_alike(records)
    return shared, {key: _column(ps) for key, ps in parts.items()}, records
