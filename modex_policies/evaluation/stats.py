"""Statistics of evaluation rows: the Wilson interval, paired differences, the namespaced
metrics of one evaluation (``metrics.json``) and the per-stage summaries of the tables."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from modex_policies.evaluation.protocol import EvalConfig


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (default 95 %) of a binomial proportion; (nan, nan) for n = 0.

    Reported beside the seed std: with 80 trials per stage and seed, the std over 3 seeds says
    how much the seeds disagree, the interval how well the pooled 240 trials pin the rate."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return float(max(centre - half, 0.0)), float(min(centre + half, 1.0))


def paired_difference(both: int, only_a: int, only_b: int, neither: int) -> dict:
    """Success difference b - a of two paired binary outcomes (e.g. two policies, same trials).

    ``newcombe``: Newcombe (1998) method 10, the hybrid score interval for the difference of
    paired proportions (non-degenerate with few or no discordant pairs); ``wald``: the
    discordant-pair Wald interval; ``p_mcnemar``: McNemar's exact two-sided test."""
    n = both + only_a + only_b + neither
    diff = (only_b - only_a) / n
    pa, pb = (both + only_a) / n, (both + only_b) / n
    la, ua = wilson_interval(both + only_a, n)
    lb, ub = wilson_interval(both + only_b, n)
    den = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    # phi of the 2x2 table, with Newcombe's correction of a positive AD - BC by N/2
    ad_bc = both * neither - only_a * only_b
    ad_bc = max(ad_bc - n / 2, 0.0) if ad_bc > 0 else ad_bc
    phi = ad_bc / math.sqrt(den) if den > 0 else 0.0
    # theta = pb - pa: lower bound from pb's lower and pa's upper Wilson limits
    delta = math.sqrt(max((pb - lb) ** 2 - 2 * phi * (pb - lb) * (ua - pa) + (ua - pa) ** 2, 0))
    eps = math.sqrt(max((ub - pb) ** 2 - 2 * phi * (ub - pb) * (pa - la) + (pa - la) ** 2, 0))
    se = math.sqrt(max(only_a + only_b - (only_b - only_a) ** 2 / n, 0.0)) / n
    k, m = min(only_a, only_b), only_a + only_b
    p = min(1.0, 2 * sum(math.comb(m, i) for i in range(k + 1)) / 2**m) if m else 1.0
    return {
        "n": n,
        "diff": diff,
        "newcombe": (diff - delta, diff + eps),
        "wald": (diff - 1.959964 * se, diff + 1.959964 * se),
        "p_mcnemar": p,
        "discordant": m,
        "only_a": only_a,
        "only_b": only_b,
    }


def summarize(results: Sequence[dict[str, Any]], cfg: EvalConfig) -> dict[str, float]:
    """Namespaced metrics: ``eval/stage{i}/success_rate`` (mean over seeds), ``..._std``,
    ``eval/stage{i}/{os}/success_rate``, counts, and ``eval/average/...`` over stages."""
    metrics: dict[str, float] = {}
    per_seed_avg = {s: [] for s in cfg.seeds}
    for stage in cfg.stages:
        rows = [r for r in results if r["stage"] == stage]
        rates = []
        for seed in cfg.seeds:
            trials = [r for r in rows if r["seed"] == seed]  # refused trials count as failures
            rate = float(np.mean([r["success"] for r in trials])) if trials else float("nan")
            rates.append(rate)
            per_seed_avg[seed].append(rate)
            metrics[f"eval/stage{stage}/seed{seed}/success_rate"] = rate
        metrics[f"eval/stage{stage}/success_rate"] = float(np.mean(rates))
        metrics[f"eval/stage{stage}/success_rate_std"] = float(np.std(rates))
        lo, hi = wilson_interval(int(sum(r["success"] for r in rows)), len(rows))
        metrics[f"eval/stage{stage}/wilson95_low"] = lo
        metrics[f"eval/stage{stage}/wilson95_high"] = hi
        for os_ in cfg.oppositions:
            trials = [r for r in rows if r["opposition"] == os_]
            metrics[f"eval/stage{stage}/{os_}/success_rate"] = (
                float(np.mean([r["success"] for r in trials])) if trials else float("nan")
            )
        # Final-step grasp uses exactly the commanded OS fingers (env info "os_respected").
        metrics[f"eval/stage{stage}/os_respected_rate"] = (
            float(np.mean([r.get("os_respected", False) for r in rows])) if rows else float("nan")
        )
        metrics[f"eval/stage{stage}/n_episodes"] = float(len(rows))
        metrics[f"eval/stage{stage}/n_invalid"] = float(sum(not r["valid"] for r in rows))
    averages = [float(np.mean(v)) for v in per_seed_avg.values()]
    metrics["eval/average/success_rate"] = float(np.mean(averages))
    metrics["eval/average/success_rate_std"] = float(np.std(averages))
    staged = [r for r in results if r["stage"] in cfg.stages]
    lo, hi = wilson_interval(int(sum(r["success"] for r in staged)), len(staged))
    metrics["eval/average/wilson95_low"], metrics["eval/average/wilson95_high"] = lo, hi
    return metrics


def paired_counts(a: Sequence[bool], b: Sequence[bool]) -> tuple[int, int, int, int]:
    """``(both, only_a, only_b, neither)`` of two paired binary outcome lists (same length)."""
    both = sum(x and y for x, y in zip(a, b, strict=True))
    only_a = sum(x and not y for x, y in zip(a, b, strict=True))
    only_b = sum(y and not x for x, y in zip(a, b, strict=True))
    return both, only_a, only_b, len(a) - both - only_a - only_b


def mean_and_standard_error(xs: list[float]) -> tuple[float, float]:
    """Mean and its standard error (sample std / sqrt(n); nan for one value)."""
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return m, float("nan")
    var = sum((x - m) ** 2 for x in xs) / (len(xs) - 1)
    return m, math.sqrt(var / len(xs))


def stage_stats(rows: list[dict[str, Any]], stage: int | None, seeds) -> dict[str, float]:
    """Success % mean and std over seeds (refused trials count as failures), pooled Wilson 95 %
    interval, and n, for one stage (``None``: all stages, averaged per seed over stages)."""
    sel = [r for r in rows if stage is None or r["stage"] == stage]
    per_seed = []
    for seed in seeds:
        srows = [r for r in sel if r["seed"] == seed]
        if stage is None:  # the paper's "Average": mean of the per-stage rates
            stages = sorted({r["stage"] for r in srows})
            per_seed.append(
                np.mean([np.mean([r["success"] for r in srows if r["stage"] == s]) for s in stages])
                if stages
                else np.nan
            )
        else:
            per_seed.append(np.mean([r["success"] for r in srows]) if srows else np.nan)
    lo, hi = wilson_interval(int(sum(bool(r["success"]) for r in sel)), len(sel))
    return {
        "mean": 100 * float(np.mean(per_seed)),
        "std": 100 * float(np.std(per_seed)),
        "wilson_lo": 100 * lo,
        "wilson_hi": 100 * hi,
        "n": len(sel),
    }


def os_respected_pct(rows: list[dict[str, Any]], stage: int | None) -> float:
    """% of the trials whose final grasp used exactly the commanded OS (a trial that could not
    run counts as not respected, as in the success rate and :func:`summarize`)."""
    sel = [r for r in rows if stage is None or r["stage"] == stage]
    return 100 * float(np.mean([bool(r["os_respected"]) for r in sel])) if sel else float("nan")


def paired_bootstrap(
    a: Sequence[bool], b: Sequence[bool], resamples: int = 10_000, seed: int = 0
) -> dict[str, float]:
    """Mean of a - b (percentage points) over paired trials and its bootstrap 95 % interval
    (``resamples`` resamples of the trials, from a seeded generator)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    rng = np.random.default_rng(seed)
    boot = d[rng.integers(len(d), size=(resamples, len(d)))].mean(1)
    return {
        "diff": 100 * float(d.mean()),
        "lo": 100 * float(np.percentile(boot, 2.5)),
        "hi": 100 * float(np.percentile(boot, 97.5)),
    }
