"""The harness's figures: per-OS success heatmaps and per-stage bars with the paper's number."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.tables.methods import PAPER_TABLE1
from benchmarks.tables.seed_stats import column_stats
from modex_policies.evaluation.cache import (
    MethodResult,
)
from seqgrasp_env.opposition import os_names


def _pyplot():
    import matplotlib  # here, not at the top: only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def os_grid(r: MethodResult, stages, oses) -> np.ndarray:
    """Success % per (stage, OS), pooled over seeds (NaN where the column has no trial)."""
    grid = np.full((len(stages), len(oses)), np.nan)
    for i, s in enumerate(stages):
        for j, o in enumerate(oses):
            rows = [x for x in r.rows if x["stage"] == s and x["opposition"] == o]
            if rows:
                grid[i, j] = 100 * np.mean([x["success"] for x in rows])
    return grid


def write_heatmap(out: Path, protocol: str, ok: list[MethodResult], stages) -> None:
    """One panel per column, the stage axis labelled once (on the first panel)."""
    plt, oses = _pyplot(), os_names()
    fig, axes = plt.subplots(
        1, len(ok), figsize=(2.4 * len(ok) + 1.6, 0.75 * len(stages) + 1.4), squeeze=False,
        sharey=True,
    )  # fmt: skip
    for ax, r in zip(axes[0], ok, strict=True):
        grid = os_grid(r, stages, oses)
        im = ax.imshow(grid, vmin=0, vmax=100, cmap="viridis", aspect="auto")
        for (i, j), v in np.ndenumerate(grid):
            if v == v:
                color = "white" if v < 60 else "black"
                ax.text(j, i, f"{v:.0f}", ha="center", va="center", color=color, fontsize=8)
        ax.set_xticks(range(len(oses)), oses)
        ax.set_title(r.title, fontsize=9)
    axes[0][0].set_yticks(range(len(stages)), [f"stage {s}" for s in stages])
    fig.supxlabel("commanded opposition space", fontsize=9, y=-0.08)
    fig.colorbar(im, ax=axes[0].tolist(), label="success %", shrink=0.9)
    fig.savefig(out / f"heatmap_{protocol}.png", dpi=120, bbox_inches="tight")
    plt.close(fig)


def _spread(values: list[float | None]) -> list[float] | None:
    """Error-bar half-widths, or None where there is no spread to draw (one seed)."""
    vals = [0.0 if v is None else v for v in values]
    return vals if any(v > 0 for v in vals) else None


def write_bars(out: Path, protocol: str, ok: list[MethodResult], stages, seeds) -> None:
    """Per-stage bars: ours, the std over evaluation seeds (black) and over training seeds
    (grey, where a column has several), and the paper's number as a marker (its own draw)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(1.2 * len(ok) * len(stages) / 2 + 3, 3.2))
    width = 0.8 / len(ok)
    paper_label = "paper (its own evaluation draw)"
    for i, r in enumerate(ok):
        st = [column_stats(r.rows, s, seeds) for s in stages]
        x = np.arange(len(stages)) + i * width
        ax.bar(x, [v["mean"] for v in st], width, label=r.title)
        eval_err = _spread([v["std"] for v in st]) if len(seeds) > 1 else None
        if eval_err:
            ax.errorbar(x - width / 6, [v["mean"] for v in st], yerr=eval_err, fmt="none",
                        ecolor="black", capsize=2, lw=1)  # fmt: skip
        train_err = _spread([v.get("std_train") for v in st])
        if train_err:
            ax.errorbar(x + width / 6, [v["mean"] for v in st], yerr=train_err, fmt="none",
                        ecolor="grey", capsize=2, lw=2)  # fmt: skip
        paper = PAPER_TABLE1.get(r.name, {})
        px = [xi for xi, s in zip(x, stages, strict=True) if s in paper]
        if px:
            ax.plot(px, [paper[s][0] for s in stages if s in paper], "kD", ms=4,
                    label=paper_label)  # fmt: skip
            paper_label = "_nolegend_"
    ax.set_xticks(np.arange(len(stages)) + 0.4 - width / 2, [f"stage {s}" for s in stages])
    ax.set_ylabel("success %")
    ax.set_ylim(0, 105)
    spread = "bars: std over evaluation seeds (black), training seeds (grey)"
    ax.set_title(f"protocol {protocol}" + (f"; {spread}" if len(seeds) > 1 else ""), fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.savefig(out / f"bars_{protocol}.png", dpi=120, bbox_inches="tight")
    plt.close(fig)


def write_plots(out: Path, protocol: str, results: list[MethodResult], stages, seeds) -> None:
    ok = [r for r in results if r.status == "ok"]
    if ok:
        write_heatmap(out, protocol, ok, stages)
        write_bars(out, protocol, ok, stages, seeds)
