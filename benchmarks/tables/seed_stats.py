"""A column's success over training seeds and evaluation seeds.

A published column may hold the rows of several training seeds (one checkpoint each, the same
trials for every one); each row then carries ``training_seed``. The headline cell is the mean
over training seeds of each seed's mean over evaluation seeds (the trial counts are equal, so it
is also the mean over every (training seed, evaluation seed) cell). Two spreads stand beside it:

* ``std``: over evaluation seeds, the paper's convention (population std), averaged over
  training seeds: how much the number moves with the trials drawn;
* ``std_train``: the population std over training seeds of their means: how much it moves
  with the training run. ``None`` for a column with one training seed.

A column with one training seed gives exactly :func:`stage_stats` (plus ``std_train`` None).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from modex_policies.evaluation.sequences import held_stats
from modex_policies.evaluation.stats import stage_stats, wilson_interval

TRAINING_SEED = "training_seed"


def training_seeds(rows: list[dict[str, Any]]) -> list[Any]:
    """The distinct training seeds of a column's rows, in first-seen order ([None] if unset)."""
    return list(dict.fromkeys(r.get(TRAINING_SEED) for r in rows)) or [None]


def _by_seed(rows: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    seeds = training_seeds(rows)
    return [[r for r in rows if r.get(TRAINING_SEED) == t] for t in seeds]


def _combine(per_seed: list[dict[str, float]], pooled: list[bool]) -> dict[str, Any]:
    """One column's stats from each training seed's :func:`stage_stats` and the pooled hits."""
    means = [s["mean"] for s in per_seed]
    lo, hi = wilson_interval(int(sum(pooled)), len(pooled))
    return {
        "mean": float(np.mean(means)),
        "std": float(np.mean([s["std"] for s in per_seed])),
        "std_train": float(np.std(means)) if len(per_seed) > 1 else None,
        "n_train": len(per_seed),
        "per_training_seed": means,
        "wilson_lo": 100 * lo,
        "wilson_hi": 100 * hi,
        "n": len(pooled),
    }


def column_stats(rows: list[dict[str, Any]], stage: int | None, seeds) -> dict[str, Any]:
    """Stage success of a column (``stage`` None: the paper's average over stages)."""
    groups = _by_seed(rows)
    if len(groups) == 1:
        return {**stage_stats(rows, stage, seeds), "std_train": None, "n_train": 1}
    sel = [bool(r["success"]) for r in rows if stage is None or r["stage"] == stage]
    return _combine([stage_stats(g, stage, seeds) for g in groups], sel)


def column_held_stats(rows: list[dict[str, Any]], seeds, k: int) -> dict[str, Any]:
    """Full-sequence "at least ``k`` held" of a column, over training and evaluation seeds."""
    groups = _by_seed(rows)
    if len(groups) == 1:
        return {**held_stats(rows, seeds, k), "std_train": None, "n_train": 1}
    hits = [r["stages_completed"] >= k for r in rows]
    return _combine([held_stats(g, seeds, k) for g in groups], hits)


def cell_text(st: dict[str, Any], digits: int = 2) -> str:
    """``mean ± std`` (evaluation seeds); with several training seeds also
    ``[± std_train over k training seeds]``."""
    text = f"{st['mean']:.{digits}f} ± {st['std']:.{digits}f}"
    if st.get("std_train") is not None:
        text += f" [± {st['std_train']:.{digits}f}, {st['n_train']} training seeds]"
    return text
