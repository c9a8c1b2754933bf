"""The harness's figures: per-OS success heatmaps and per-stage bars."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.tables.seed_stats import column_stats
from modex_policies.evaluation.cache import (
    MethodResult,
)
from seqgrasp_env.opposition import os_names


def write_plots(out: Path, protocol: str, results: list[MethodResult], stages, seeds) -> None:
    import matplotlib  # here, not at the top: only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in results if r.status == "ok"]
    if not ok:
        return
    oses = os_names()
    fig, axes = plt.subplots(1, len(ok), figsize=(2.6 * len(ok) + 1, 2.8), squeeze=False)
    for ax, r in zip(axes[0], ok, strict=True):
        grid = np.full((len(stages), len(oses)), np.nan)
        for i, s in enumerate(stages):
            for j, o in enumerate(oses):
                rows = [x for x in r.rows if x["stage"] == s and x["opposition"] == o]
                if rows:
                    grid[i, j] = 100 * np.mean([x["success"] for x in rows])
        im = ax.imshow(grid, vmin=0, vmax=100, cmap="viridis")
        for i in range(len(stages)):
            for j in range(len(oses)):
                if grid[i, j] == grid[i, j]:
                    ax.text(
                        j,
                        i,
                        f"{grid[i, j]:.0f}",
                        ha="center",
                        va="center",
                        color="white" if grid[i, j] < 60 else "black",
                        fontsize=8,
                    )
        ax.set_xticks(range(len(oses)), oses)
        ax.set_yticks(range(len(stages)), [f"stage {s}" for s in stages])
        ax.set_title(r.title, fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), label="success %")
    fig.savefig(out / f"heatmap_{protocol}.png", dpi=120, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(1.2 * len(ok) * len(stages) / 2 + 3, 3))
    width = 0.8 / len(ok)
    for i, r in enumerate(ok):
        st = [column_stats(r.rows, s, seeds) for s in stages]
        ax.bar(
            np.arange(len(stages)) + i * width,
            [x["mean"] for x in st],
            width,
            yerr=[x["std"] for x in st],
            label=r.title,
            capsize=2,
        )
    ax.set_xticks(np.arange(len(stages)) + 0.4 - width / 2, [f"stage {s}" for s in stages])
    ax.set_ylabel("success %")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"protocol {protocol}")
    fig.savefig(out / f"bars_{protocol}.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
