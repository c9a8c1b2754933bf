"""Success over training seeds: one evaluation folder per training seed -> mean +- std.

Usage::

    python -m benchmarks.training_seeds runs/modex_bc_cpu_seed0/eval_feasible \\
        runs/modex_bc_cpu_seed1/eval_feasible [--out runs/x.md]

Each folder is the output of ``python -m modex_policies.evaluate`` (its ``metrics.json`` and
``provenance.json``) for one training seed, all on the same protocol and evaluation seeds
(refused otherwise: a mean over different trial sets would not mean anything). Per stage it
prints each training seed's success (the mean over its evaluation seeds), the mean and the
population std over training seeds (the spread due to training, the evaluation's own
convention of ``np.std``), and the std over every (training seed, evaluation seed) cell (both
sources of spread).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from modex_policies.evaluation.guards import check_writable
from modex_policies.evaluation.results import read_metrics, read_provenance
from seqgrasp_env.npzio import atomic_write_bytes

STAGES = (1, 2, 3)


def load_run(folder: Path) -> dict:
    """``metrics.json`` and the protocol facts of one evaluation folder (clear errors)."""
    metrics_path = Path(folder) / "metrics.json"
    metrics, prov = read_metrics(folder), read_provenance(folder)
    seeds = sorted(
        int(k.split("/")[2][4:])
        for k in metrics
        if k.startswith("eval/stage1/seed") and k.endswith("/success_rate")
    )
    if not seeds:
        raise ValueError(f"{metrics_path} has no per-seed success rates")
    cells = np.array(
        [[metrics[f"eval/stage{s}/seed{e}/success_rate"] for e in seeds] for s in STAGES]
    )  # (stages, evaluation seeds)
    return {"folder": str(folder), "cells": cells, "seeds": seeds, "protocol": _protocol(prov)}


def _protocol(prov: dict) -> tuple:
    """What must agree across training seeds: protocol, bank, manifest, evaluation seeds and
    trials (``provenance.json`` of ``modex_policies.evaluate``)."""
    return (
        prov.get("protocol"),
        prov.get("bank_sha256"),
        prov.get("manifest"),
        json.dumps(prov.get("seeds")),
        prov.get("start_seed"),
        prov.get("trials_per_os"),
    )


def aggregate(runs: list[dict]) -> dict:
    """Per stage (and the average over stages): each run's mean, the mean and std over runs,
    the std over all (run, evaluation seed) cells."""
    if len(runs) < 2:
        raise ValueError("need the evaluation folders of at least two training seeds")
    folders = [Path(r["folder"]).resolve() for r in runs]
    if len(set(folders)) != len(folders):
        raise ValueError("the same evaluation folder was given twice")
    first = runs[0]
    for r in runs[1:]:
        if r["protocol"] != first["protocol"] or r["seeds"] != first["seeds"]:
            raise ValueError(
                f"{r['folder']} was evaluated on another protocol, bank, manifest "
                f"or seed set than {first['folder']}: {r['protocol']} vs "
                f"{first['protocol']}"
            )
    cells = np.stack([r["cells"] for r in runs])  # (runs, stages, evaluation seeds)
    cells = np.concatenate([cells, cells.mean(axis=1, keepdims=True)], axis=1)  # + average row
    per_run = cells.mean(axis=2)  # (runs, stages + 1)
    return {
        "per_run": per_run,
        "mean": per_run.mean(axis=0),
        "std_training": per_run.std(axis=0),
        "std_cells": cells.transpose(1, 0, 2).reshape(cells.shape[1], -1).std(axis=1),
        "n_runs": len(runs),
        "n_eval_seeds": len(first["seeds"]),
    }


def render(runs: list[dict], agg: dict, title: str) -> str:
    rows = [
        f"{title}: success % over {agg['n_runs']} training seeds x {agg['n_eval_seeds']} "
        "evaluation seeds (population std; protocol "
        f"`{runs[0]['protocol'][0]}`, manifest `{runs[0]['protocol'][2]}`).",
        "",
    ]
    head = (
        "| stage | "
        + " | ".join(f"run {i}" for i in range(len(runs)))
        + " | mean +- std over training seeds | std over all cells |"
    )
    rows += [head, "|" + "---|" * (len(runs) + 3)]
    for j, name in enumerate([f"stage {s}" for s in STAGES] + ["average"]):
        cells = " | ".join(f"{100 * agg['per_run'][i, j]:.2f}" for i in range(len(runs)))
        rows.append(
            f"| {name} | {cells} | **{100 * agg['mean'][j]:.2f} +- "
            f"{100 * agg['std_training'][j]:.2f}** | {100 * agg['std_cells'][j]:.2f} |"
        )
    rows += ["", "Runs: " + "; ".join(f"run {i} = `{r['folder']}`" for i, r in enumerate(runs))]
    return "\n".join(rows) + "\n"


@dataclass
class TrainingSeedsCommand:
    """Success over training seeds: one evaluation folder per training seed -> mean +- std."""

    folders: tyro.conf.Positional[tuple[Path, ...]]
    """One evaluation folder per training seed."""
    title: str = "MoDex-BC"
    """Name in the table's caption."""
    out: Path | None = None
    """Also write the Markdown table here."""


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.cli(TrainingSeedsCommand, args=argv, prog="python -m benchmarks.training_seeds")
    try:
        if cmd.out:
            check_writable(cmd.out, "file", "--out")
        runs = [load_run(f) for f in cmd.folders]
        text = render(runs, aggregate(runs), cmd.title)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(text, end="")
    if cmd.out:
        atomic_write_bytes(cmd.out, text.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
