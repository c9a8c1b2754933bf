"""Everything a harness run writes besides the tables: each column's standalone report, the
combined ``episodes.csv`` and ``manifest.json`` (what the run ran on)."""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import os
import shutil
from pathlib import Path
from typing import Any

from benchmarks.tables.failures import (
    write_commands,
    write_failures,
)
from benchmarks.tables.methods import (
    PAPER_TABLE2,
)
from benchmarks.tables.plots import (
    write_plots,
)
from benchmarks.tables.table_writers import (
    result_cameras,
    write_table1,
)
from modex_policies.core.sensor import checkpoint_sensor
from modex_policies.evaluation.benchmark import benchmark_version
from modex_policies.evaluation.cache import (
    MethodResult,
    checkpoint_trained_on,
    package_commit,
    run_context,
)
from modex_policies.evaluation.protocol import (
    EvalConfig,
    spec_id,
    split_of,
    trial_specs,
    with_policy_sensor,
)
from modex_policies.evaluation.report import write_report
from modex_policies.evaluation.results import EPISODES, write_episodes, write_json
from modex_policies.evaluation.stats import summarize
from seqgrasp_env.data.manifest import manifest_path, sha256_file
from seqgrasp_env.npzio import atomic_write_bytes

LIBRARIES = ("mujoco", "gymnasium", "torch", "numpy", "stable-baselines3", "ompl", "dm-control")


def write_outputs(
    out: Path,
    by_protocol: dict[str, list[MethodResult]],
    cfgs: dict[str, EvalConfig],
    profile: str,
    table2: dict[str, list[MethodResult]] | None = None,
    labelled: dict[str, list[MethodResult]] | None = None,
) -> None:
    """Every file of a harness run: per protocol the tables (Table 1, Table 2, the labelled
    variants), failures, plots, the ``all`` split and each column's report; the combined
    ``episodes.csv`` and ``manifest.json``."""
    out.mkdir(parents=True, exist_ok=True)
    all_rows = []
    for protocol, results in by_protocol.items():
        cfg = cfgs[protocol]
        variants = (table2 or {}).get(protocol, [])
        if results:  # Table 1 was asked for
            write_table1(out, protocol, results, cfg.stages, cfg.seeds)
            write_failures(out, protocol, results, cfg.stages)
            write_plots(out, protocol, results, cfg.stages, cfg.seeds)
        if variants:
            write_table1(
                out, protocol, variants, cfg.stages, cfg.seeds, table="table2", paper=PAPER_TABLE2
            )
        beside = (labelled or {}).get(protocol, [])
        if beside:
            write_table1(out, protocol, beside, cfg.stages, cfg.seeds, table="variants")
        columns = evaluated_columns(results + variants + beside)
        if protocol == "all":
            write_commands(out, columns)
        for r in columns:
            all_rows += [
                {"method": r.method, "variant": r.name, "protocol": protocol, **row}
                for row in r.rows
            ]
            write_column_report(out, protocol, r, cfg)
    if all_rows:
        write_episodes(
            out / EPISODES, all_rows, list(dict.fromkeys(k for r in all_rows for k in r))
        )
    write_json(out / "manifest.json", run_manifest(by_protocol, cfgs, profile, table2, labelled))


def evaluated_columns(results: list[MethodResult]) -> list[MethodResult]:
    """Each evaluated column once: a Table 2 column that is also a Table 1 column is Table 1's
    (a labelled variant runs its method's file with other test-time settings: a column of
    its own)."""

    def key(r: MethodResult) -> tuple:
        return r.method, r.checkpoint, tuple(sorted(r.test_time.items()))

    columns: list[MethodResult] = []
    for r in results:
        if key(r) not in {key(c) for c in columns}:
            columns.append(r)
    return columns


def run_manifest(
    by_protocol: dict[str, list[MethodResult]],
    cfgs: dict[str, EvalConfig],
    profile: str,
    table2: dict[str, list[MethodResult]] | None,
    labelled: dict[str, list[MethodResult]] | None = None,
) -> dict[str, Any]:
    """``manifest.json``: what a harness run ran on (code, context, trials, methods)."""
    any_cfg = next(iter(cfgs.values()))
    specs = {p: [spec_id(s) for s in trial_specs(c)] for p, c in cfgs.items()}
    return {
        "benchmark": benchmark_version(),
        "profile": profile,
        "commit": package_commit(),
        "context": {p: run_context(c) for p, c in cfgs.items()},
        "seeds": list(any_cfg.seeds),
        "stages": list(any_cfg.stages),
        "oppositions": list(any_cfg.oppositions),
        "trials_per_os": any_cfg.trials_per_os,
        "start_seed": any_cfg.start_seed,
        "split": split_of(any_cfg),
        "episode_specs_sha256": {
            p: hashlib.sha256(json.dumps(ids).encode()).hexdigest() for p, ids in specs.items()
        },
        # seed/stage/OS/trial/env seed/history of every trial, in protocol order
        "episode_specs": specs,
        # the frozen manifest: env defaults, dataset and bank digests (seqgrasp_env/assets)
        "frozen_manifest": _frozen_manifest(),
        "methods": {p: [_result_entry(r) for r in rs] for p, rs in by_protocol.items()},
        "table2": {p: [_result_entry(r) for r in rs] for p, rs in (table2 or {}).items()},
        **(
            {"variants": {p: [_result_entry(r) for r in rs] for p, rs in labelled.items()}}
            if labelled
            else {}
        ),
        "libraries": {n: _version(n) for n in LIBRARIES},
    }


def write_column_report(out: Path, protocol: str, r: MethodResult, cfg: EvalConfig) -> None:
    """``OUT/reports/<column>_<protocol>/``: the column's rows in the report a standalone
    ``python -m modex_policies.evaluate`` run writes (summary.md/.csv, metrics.json,
    episodes.csv, provenance.json), so a checkpoint's ``*.eval.md`` can be made from a harness
    run without evaluating it twice (the harness rows are the standalone rows). Nothing for a
    column without rows, except that an earlier run's report of a column that now has none is
    replaced by its status (a stale 100 % never stands beside this run's "failed")."""
    folder = out / "reports" / f"{r.name}_{protocol}"
    if r.status != "ok" or not r.rows:
        if folder.exists():
            replace_with_status(folder, f"{r.title} ({protocol})", r.status, r.error)
        return
    ckpt = Path(r.checkpoint) if r.checkpoint else None
    cfg = with_policy_sensor(cfg, checkpoint_sensor(ckpt))
    if r.test_time:  # a labelled variant's report says which settings it ran with
        cfg = dataclasses.replace(cfg, test_time=tuple(r.test_time.items()))
    write_report(
        folder,
        r.rows,
        summarize(r.rows, cfg),
        cfg,
        method=f"{r.title} ({protocol})",
        trained_on=checkpoint_trained_on(ckpt),
    )


def replace_with_status(folder: Path, column: str, status: str, error: str) -> None:
    """``folder`` (an earlier report) replaced by one ``summary.md`` giving the column's status:
    the old folder is first renamed away (atomic), so no reader sees its rates as current."""
    stale = folder.with_name(f".{folder.name}.stale-{os.getpid()}")
    folder.rename(stale)
    shutil.rmtree(stale)
    folder.mkdir()
    reason = f": {error}" if error else ""
    text = (
        f"**{column}: {status}**{reason}\n\nNo rates: this run has no rows for the column "
        "(an earlier run's report of it was removed).\n"
    )
    atomic_write_bytes(folder / "summary.md", text.encode())


def _frozen_manifest() -> dict[str, Any]:
    path = manifest_path()
    return json.loads(path.read_text()) if path.exists() else {}


def _result_entry(r: MethodResult) -> dict[str, Any]:
    path = Path(r.checkpoint) if r.checkpoint else None
    return {
        "name": r.name,
        "method": r.method,
        "checkpoint": r.checkpoint,
        "point_cloud_cameras": list(result_cameras(r)),
        "checkpoint_sha256": sha256_file(path) if path and path.exists() else None,
        # the manifest the policy was trained under (the results ran on "frozen_manifest")
        "trained_on_manifest": checkpoint_trained_on(path),
        "status": r.status,
        "error": r.error,
        "wall_s": round(r.wall_s, 1),
        **({"test_time": r.test_time} if r.test_time else {}),
    }


def _version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"
