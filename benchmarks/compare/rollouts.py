"""Paired rollouts for DPPO diagnostics: a policy on the very episode starts of given fine-tuning
iterations, and a run's log against them.

A fine-tuning run's episode starts (stage, OS, history, object, pose) and its chain noise are
pure functions of (seed, iteration, n_envs) (``modex_policies.modex.finetune``), so rolling out
another policy at the same iterations gives a paired comparison: the same starts and the same
noise, only the policy differs (binomial noise of a 320-episode rate ~2.7 points, shared starts
remove the start-difficulty part of a difference). This is how the MoDex fine-tuning runs were
compared with the policy they started from (docs/methods/modex.md).

``perturb`` adds ``EPS * sign(N(0, 1))`` to every fine-tuned parameter (a fixed seed): one
Adam-like step of size EPS in a random direction, to measure how far the policy's success moves
under updates that carry no signal; ``unet_parts`` restricts it to parts of the U-Net, as the
fine-tuning flag of that name restricts training. Nothing is trained and no env seed of the
evaluation range is used (the fine-tuning seeds start at 2**33).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import torch

from modex_policies.evaluation.results import read_log
from modex_policies.modex.dppo import get_dppo_profile
from modex_policies.modex.finetune import DPPOTrainer

STAGES = (1, 2, 3)


def perturb_(params: list[torch.nn.Parameter], eps: float, seed: int = 0) -> None:
    """In place: every parameter += eps * sign(N(0, 1)), from a seeded generator."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in params:
            p.add_(eps * torch.sign(torch.randn(p.shape, generator=gen, dtype=p.dtype)))


def paired_rollouts(
    init: Path,
    iterations: range,
    profile: str = "cpu",
    seed: int = 0,
    n_envs: int | None = None,
    perturb: float = 0.0,
    perturb_seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    unet_parts: tuple[str, ...] = (),
) -> list[dict[str, Any]]:
    """Per iteration: ``{"iteration", "success": [bool] * n_envs, "stages": [int] * n_envs,
    "returns": [float] * n_envs}``, the rows of ``python -m benchmarks.compare rollouts --out
    FILE.json`` (older files lack ``returns``). ``unet_parts`` restricts ``perturb`` to those U-Net
    parts (:data:`~modex_policies.modex.dppo.UNET_PARTS`; empty: all of it)."""
    cfg = get_dppo_profile(profile).replace(seed=seed, bc_loss_coeff=0.0, unet_parts=unet_parts)
    if n_envs is not None:
        cfg = cfg.replace(n_envs=n_envs)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        trainer = DPPOTrainer(cfg, init, tmp, show_progress=False, env_kwargs=env_kwargs)
        try:
            if perturb:
                perturb_(trainer.trainable, perturb, perturb_seed)
            for it in iterations:
                trainer.iteration = it
                ro = trainer.rollout()
                out.append(
                    {
                        "iteration": it,
                        "success": [bool(s) for s in ro.success],
                        "stages": [int(s) for s in ro.stages],
                        "returns": [float(r) for r in ro.returns],
                    }
                )
        finally:
            trainer.close()
    return out


def _rates(pairs: list[tuple[bool, int]]) -> dict[str, float]:
    """Success % over all episodes and by stage, from (success, stage) pairs."""
    rates = {"all": 100 * sum(s for s, _ in pairs) / max(len(pairs), 1)}
    for st in STAGES:
        sel = [s for s, g in pairs if g == st]
        rates[f"stage{st}"] = 100 * sum(sel) / len(sel) if sel else float("nan")
    return rates


def rates_of_rollouts(rows: list[dict[str, Any]], iterations: set[int] | None = None) -> dict:
    pairs = [
        (s, g)
        for r in rows
        if iterations is None or r["iteration"] in iterations
        for s, g in zip(r["success"], r["stages"], strict=True)
    ]
    return {**_rates(pairs), "episodes": len(pairs)}


def rates_of_log(log: Path, iterations: set[int]) -> dict:
    """The same rates from a fine-tuning run's ``log.csv`` (per-iteration rates x counts)."""
    columns = [f"{c}_stage{st}" for c in ("episodes", "success") for st in STAGES]
    logged = read_log(log, "fine-tuning log", ("iteration", "episodes", "success", *columns))
    rows = [r for r in logged if int(r["iteration"]) in iterations]
    if not rows:
        raise ValueError(f"{log} has no rows for iterations {sorted(iterations)[:3]}...")
    n = sum(int(r["episodes"]) for r in rows)
    rates = {
        "all": 100 * sum(float(r["success"]) * int(r["episodes"]) for r in rows) / n,
        "episodes": n,
    }
    for st in STAGES:
        k = sum(int(r[f"episodes_stage{st}"]) for r in rows)
        won = sum(
            float(r[f"success_stage{st}"]) * int(r[f"episodes_stage{st}"])
            for r in rows
            if int(r[f"episodes_stage{st}"])
        )
        rates[f"stage{st}"] = 100 * won / k if k else float("nan")
    return rates


def _load_rollouts(path: Path) -> list[dict[str, Any]]:
    try:
        rows = json.loads(Path(path).read_text())
    except (ValueError, OSError) as e:
        raise ValueError(f"{path} is not a paired-rollout file ({e})") from e
    if not (
        isinstance(rows, list)
        and all(
            isinstance(r, dict) and {"iteration", "success", "stages"} <= r.keys() for r in rows
        )
    ):
        raise ValueError(
            f"{path} is not a paired-rollout file (a list of rows with iteration, "
            "success and stages)"
        )
    return rows


def compare_log_with_rollouts(
    log: Path, base: Path, lo: int | None = None, hi: int | None = None
) -> str:
    """A run's log against paired base rollouts, on the iterations both cover (or lo..hi)."""
    rows = _load_rollouts(base)
    its = {r["iteration"] for r in rows}
    if lo is not None:
        its = {i for i in its if lo <= i <= (hi if hi is not None else i)}
    run, ref = rates_of_log(log, its), rates_of_rollouts(rows, its)
    if run["episodes"] != ref["episodes"]:
        raise ValueError(
            f"{log} and {base} cover different episodes on iterations "
            f"{min(its)}-{max(its)} ({run['episodes']} vs {ref['episodes']})"
        )
    fmt = lambda r: " | ".join(f"{r[k]:.1f}" for k in ("all", "stage1", "stage2", "stage3"))  # noqa: E731
    return (
        f"iterations {min(its)}-{max(its)} ({run['episodes']} paired episodes)\n"
        f"| policy | all | stage 1 | stage 2 | stage 3 |\n|---|---|---|---|---|\n"
        f"| {log} | {fmt(run)} |\n| {base} | {fmt(ref)} |\n"
    )
