"""Learning curves of a DPPO fine-tuning run (``log.csv`` of :mod:`modex_policies.modex.finetune`).

Usage::

    python -m modex_policies.modex.curves runs/modex_cpu_seed0/log.csv \
        --out runs/modex_cpu_seed0/curve.png

Each iteration rolls out only a few episodes per stage, so success is pooled over a sliding
window of iterations (successes / episodes in the window, not a mean of per-iteration rates).
These are the fine-tuning rollouts (stochastic chain, training-bank starts), not the evaluation
protocol.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from modex_policies.core.csvlog import read_log

#: The columns the figure plots.
CURVE_COLUMNS = (
    "env_steps",
    *(f"{c}_stage{st}" for c in ("episodes", "success") for st in (1, 2, 3)),
    "return_mean",
    "approx_kl",
    "clip_fraction",
)


def read_curves(path: str | Path) -> dict[str, np.ndarray]:
    """Every column of a fine-tuning log as a float array (empty and ``nan`` cells: NaN), read
    through the trainers' one log reader (:func:`modex_policies.core.csvlog.read_log`)."""
    rows = read_log(path, "fine-tuning log", CURVE_COLUMNS)
    return {
        k: np.array([float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows])
        for k in rows[0]
    }


def pooled_success(log: dict[str, np.ndarray], stage: int, window: int) -> np.ndarray:
    """Success of ``stage`` pooled over the last ``window`` iterations at every iteration."""
    n = log[f"episodes_stage{stage}"]
    wins = np.nan_to_num(log[f"success_stage{stage}"]) * n
    kernel = np.ones(window)
    num = np.convolve(wins, kernel)[: len(n)]
    den = np.convolve(n, kernel)[: len(n)]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def trailing_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at every index (fewer at the start, no zero padding)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def plot_learning_curve(
    log_path: str | Path, out: str | Path, window: int = 25, title: str | None = None
) -> Path:
    import matplotlib  # here, not at the top: only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = read_curves(log_path)
    steps = log["env_steps"] / 1e3
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for stage in (1, 2, 3):
        axes[0].plot(steps, 100 * pooled_success(log, stage, window), label=f"stage {stage}")
    axes[0].set(
        xlabel="env steps (x1000)",
        ylabel=f"success % (pooled, {window} iterations)",
        title="rollout success by stage",
    )
    axes[0].legend()
    axes[1].plot(steps, trailing_mean(log["return_mean"], window))
    axes[1].set(
        xlabel="env steps (x1000)",
        ylabel="episode return (r_base)",
        title=f"return ({window}-iteration mean)",
    )
    axes[2].plot(steps, log["approx_kl"], label="approx KL")
    axes[2].plot(steps, log["clip_fraction"], label="clip fraction")
    axes[2].set(xlabel="env steps (x1000)", yscale="log", title="update diagnostics")
    axes[2].legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


@dataclass
class CurvesCommand:
    """Learning curves of a DPPO fine-tuning run."""

    log: tyro.conf.Positional[Path]
    """log.csv of a fine-tuning run (or its folder)."""
    out: Path
    """PNG to write."""
    window: int = 25
    """Iterations pooled per point."""
    title: str | None = None
    """Figure title."""


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.cli(CurvesCommand, args=argv, prog="python -m modex_policies.modex.curves")
    try:
        print(plot_learning_curve(cmd.log, cmd.out, cmd.window, cmd.title))
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
