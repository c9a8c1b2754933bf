"""The one reader and writer of an evaluation's files: ``episodes.csv`` (one row per trial),
``metrics.json`` (the namespaced metrics), ``provenance.json`` (what the result was produced
on), and the reader of a training run's ``log.csv`` (:func:`read_log`, the trainers' own
:func:`modex_policies.core.csvlog.read_log`, re-exported here).

Every file is written atomically (a kill leaves the old file or the new one, never half of one).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from modex_policies.core.csvlog import read_log
from modex_policies.evaluation.benchmark import benchmark_version
from modex_policies.evaluation.protocol import EvalConfig, split_of
from seqgrasp_env.bank import default_bank_path, default_eval_bank_path
from seqgrasp_env.data.manifest import manifest_id, sha256_file, software_stack
from seqgrasp_env.npzio import atomic_write_bytes
from seqgrasp_env.pointcloud import PointCloudConfig

__all__ = [
    "EPISODES",
    "METRICS",
    "PROVENANCE",
    "TRIAL_KEY",
    "eval_cameras",
    "provenance",
    "read_episodes",
    "read_log",
    "read_metrics",
    "read_provenance",
    "write_csv",
    "write_episodes",
    "write_json",
    "write_rows",
]

EPISODES, METRICS, PROVENANCE = "episodes.csv", "metrics.json", "provenance.json"
#: The columns that identify a trial of the evaluation (what it starts from), not its outcome.
TRIAL_KEY = ("seed", "stage", "opposition", "trial", "env_seed", "history")


def write_csv(path: Path, rows: Sequence[dict[str, Any]], fields: Sequence[str]) -> None:
    """``rows`` as CSV with header ``fields`` (``csv`` module dialect: ``\\r\\n`` lines)."""
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, list(fields))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(Path(path), text.getvalue().encode())


def write_rows(path: Path, rows: Sequence[Sequence[Any]]) -> None:
    """Plain CSV rows (the first one the header), as ``csv.writer`` writes them."""
    text = io.StringIO(newline="")
    csv.writer(text).writerows(rows)
    atomic_write_bytes(Path(path), text.getvalue().encode())


def write_episodes(
    path: Path, rows: Sequence[dict[str, Any]], fields: Sequence[str] | None = None
) -> None:
    """``episodes.csv``: one row per trial, in the given order; columns ``fields``, by default
    the first row's (the rows of one evaluation share theirs)."""
    write_csv(path, rows, list(rows[0]) if fields is None else fields)


def write_json(path: Path, data: dict[str, Any]) -> None:
    """``metrics.json`` / ``provenance.json`` / a manifest: sorted keys, indent 2."""
    atomic_write_bytes(Path(path), (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


def _file(path: str | Path, name: str) -> Path:
    """``path`` itself when it names a file (``.../episodes.csv``), else the folder's ``name``
    (also for a folder that does not exist, so the error names the file it lacks)."""
    path = Path(path)
    return path / name if path.is_dir() or not path.suffix else path


def read_episodes(
    path: str | Path, required: Sequence[str] = (), what: str = "an evaluation's episodes.csv"
) -> list[dict[str, str]]:
    """The rows of an ``episodes.csv`` (strings, as written): ``path`` is the file or the
    evaluation folder holding it. A missing file, an empty one or one without the ``required``
    columns is an error naming ``what`` it should have been."""
    path = _file(path, EPISODES)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist (expected {what})")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    missing = [c for c in required if rows and c not in rows[0]]
    if not rows or missing:
        raise ValueError(
            f"{path} is not {what} "
            f"({'no rows' if not rows else 'missing columns ' + ', '.join(missing)})"
        )
    return rows


def _read_json(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} missing: not an evaluation folder of python -m modex_policies.evaluate"
        )
    try:
        data = json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path}: corrupt {what} ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"{path}: corrupt {what} (not a JSON object)")
    return data


def read_metrics(path: str | Path) -> dict[str, float]:
    """An evaluation's ``metrics.json`` (the file or its folder)."""
    return _read_json(_file(path, METRICS), METRICS)


def read_provenance(path: str | Path) -> dict[str, Any]:
    """An evaluation's ``provenance.json`` (the file or its folder)."""
    return _read_json(_file(path, PROVENANCE), PROVENANCE)


def provenance(cfg: EvalConfig) -> dict[str, Any]:
    """What a result was produced on: the manifest id, the protocol and the start-state bank."""

    # Named from the bank the envs really get (env_kwargs may override cfg.bank).
    bank = Path(cfg.make_kwargs().get("init_state_bank") or default_bank_path())
    names = {
        default_eval_bank_path().resolve(): "evaluation",
        default_bank_path().resolve(): "training",
    }
    return {
        "benchmark": benchmark_version(),
        "manifest": manifest_id(),
        "protocol": cfg.protocol,
        "split": split_of(cfg),
        "bank": names.get(bank.resolve(), "custom"),
        "bank_path": str(bank),
        "bank_sha256": sha256_file(bank) if bank.exists() else "missing",
        "seeds": list(cfg.seeds),
        "trials_per_os": cfg.trials_per_os,
        "start_seed": cfg.start_seed,
        "point_cloud_cameras": list(eval_cameras(cfg)),
        "n_action_steps_override": cfg.n_action_steps,
        **({"test_time": dict(cfg.test_time)} if cfg.test_time else {}),
        # single trials can differ across MuJoCo / NumPy versions and CPUs
        "software": software_stack(),
    }


def eval_cameras(cfg: EvalConfig) -> tuple[str, ...]:
    """The cameras the evaluation envs render clouds with (the policy's, else the default)."""

    pc = cfg.env_kwargs.get("point_cloud_config") or PointCloudConfig()
    return tuple(pc.cameras)
