"""An evaluation's human-readable report: ``summary.csv`` / ``summary.md`` (per-stage success,
mean and std over seeds, Wilson interval, OS respected, invalid trials) beside the files of
:mod:`modex_policies.evaluation.results`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from modex_policies.evaluation.protocol import EvalConfig
from modex_policies.evaluation.results import (
    EPISODES,
    METRICS,
    PROVENANCE,
    provenance,
    write_csv,
    write_episodes,
    write_json,
)
from seqgrasp_env.npzio import atomic_write_bytes


def summary_rows(metrics: dict[str, float], cfg: EvalConfig) -> list[dict[str, Any]]:
    rows = [
        {
            "stage": f"stage {s}",
            "success_mean_pct": 100 * metrics[f"eval/stage{s}/success_rate"],
            "success_std_pct": 100 * metrics[f"eval/stage{s}/success_rate_std"],
            "wilson95_pct": (
                100 * metrics[f"eval/stage{s}/wilson95_low"],
                100 * metrics[f"eval/stage{s}/wilson95_high"],
            ),
            "os_respected_pct": 100 * metrics[f"eval/stage{s}/os_respected_rate"],
            "n_episodes": int(metrics[f"eval/stage{s}/n_episodes"]),
            "n_invalid": int(metrics[f"eval/stage{s}/n_invalid"]),
        }
        for s in cfg.stages
    ]
    rows.append(
        {
            "stage": "average",
            "success_mean_pct": 100 * metrics["eval/average/success_rate"],
            "success_std_pct": 100 * metrics["eval/average/success_rate_std"],
            "wilson95_pct": (
                100 * metrics["eval/average/wilson95_low"],
                100 * metrics["eval/average/wilson95_high"],
            ),
            "os_respected_pct": float(np.mean([r["os_respected_pct"] for r in rows])),
            "n_episodes": sum(r["n_episodes"] for r in rows),
            "n_invalid": sum(r["n_invalid"] for r in rows),
        }
    )
    return rows


def markdown_table(rows: list[dict[str, Any]], method: str, n_seeds: int) -> str:
    lines = [
        f"| {method} | success % (mean +- std over {n_seeds} seeds) | Wilson 95 % (pooled) "
        "| OS respected % | episodes | invalid |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['stage']} | {r['success_mean_pct']:.2f} +- {r['success_std_pct']:.2f} | "
        f"{r['wilson95_pct'][0]:.1f}-{r['wilson95_pct'][1]:.1f} | "
        f"{r['os_respected_pct']:.1f} | {r['n_episodes']} | {r['n_invalid']} |"
        for r in rows
    ]
    return "\n".join(lines) + "\n"


def note_breakdown(results: Sequence[dict[str, Any]]) -> str:
    """Markdown table of the policies' trial notes per stage: how many trials ended with each
    note kind (the text before ``:``; ``""`` = none) and how many of those succeeded.
    Empty when no trial has a note (most methods)."""
    kinds = sorted({str(r.get("note", "")).split(":")[0] for r in results})
    if kinds == [""] or not kinds:
        return ""
    label = {"": "no note (executed)"}
    lines = [
        "| stage | " + " | ".join(label.get(k, k) for k in kinds) + " |",
        "|---|" + "---|" * len(kinds),
    ]
    for stage in sorted({r["stage"] for r in results}):
        cells = []
        for k in kinds:
            rows = [
                r
                for r in results
                if r["stage"] == stage and str(r.get("note", "")).split(":")[0] == k
            ]
            cells.append(f"{len(rows)} ({sum(bool(r['success']) for r in rows)} succeeded)")
        lines.append(f"| {stage} | " + " | ".join(cells) + " |")
    return "\nTrial notes (the policy's own account of each trial):\n\n" + "\n".join(lines) + "\n"


def write_report(
    out_dir: str | Path,
    results: Sequence[dict[str, Any]],
    metrics: dict[str, float],
    cfg: EvalConfig,
    method: str = "policy",
    trained_on: str | None = None,
) -> None:
    """episodes.csv, summary.csv/.md, metrics.json, provenance.json; ``trained_on``: the
    manifest id the evaluated checkpoint was trained under (``None``: no checkpoint)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_episodes(out / EPISODES, sorted(results, key=lambda r: r["env_seed"]), list(results[0]))
    rows = summary_rows(metrics, cfg)
    write_csv(out / "summary.csv", rows, list(rows[0]))
    prov = provenance(cfg)
    if trained_on is not None:
        prov["policy_trained_on_manifest"] = trained_on
    summary = (
        invalid_note(results)
        + f"Protocol `{cfg.protocol}`, start states from the {prov['bank']} bank "
        f"(sha256 {prov['bank_sha256'][:12]}), manifest `{prov['manifest']}`, clouds from "
        f"{' + '.join(prov['point_cloud_cameras'])}.{_notes(prov, cfg, trained_on)}\n\n"
        + markdown_table(rows, method, len(cfg.seeds))
        + note_breakdown(results)
    )
    atomic_write_bytes(out / "summary.md", summary.encode())
    write_json(out / METRICS, metrics)
    write_json(out / PROVENANCE, prov)


def invalid_note(results: Sequence[dict[str, Any]]) -> str:
    """The summary's first line when trials could not run (else ""): how many, and the first
    error, so a rate that counts them as failures is never read as the policy's."""
    bad = [r for r in results if not r["valid"]]
    if not bad:
        return ""
    error = str(bad[0].get("error", ""))
    error = error if len(error) <= 160 else error[:157] + "..."
    return (
        f"**{len(bad)} of {len(results)} trials could not run** (failures in every rate below; "
        f"listed in episodes.csv; e.g. {error})\n\n"
    )


def _notes(prov: dict[str, Any], cfg: EvalConfig, trained_on: str | None) -> str:
    """The summary's sentences on what differs from a plain evaluation of a checkpoint."""
    # Inside the function: the checkpoint module imports torch; a report needs only a constant.
    from modex_policies.core.checkpoint import NOT_RECORDED

    notes = ""
    if trained_on is not None:
        if trained_on == NOT_RECORDED:
            notes = " The checkpoint does not record the manifest it was trained under."
        elif trained_on != prov["manifest"]:
            notes = f" The policy was trained under manifest `{trained_on}`."
    if cfg.n_action_steps is not None:
        notes += f" Test-time Ta = {cfg.n_action_steps} (not the checkpoint's)."
    if cfg.test_time:
        settings = ", ".join(f"{k} = {v!r}" for k, v in cfg.test_time)
        notes += f" Test-time settings: {settings} (not the checkpoint's)."
    if cfg.start_seed != EvalConfig.start_seed:
        notes += f" Env seeds from {cfg.start_seed} (not the evaluation seeds)."
    return notes
