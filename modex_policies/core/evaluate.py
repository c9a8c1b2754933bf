"""The paper's evaluation protocol on SeqGrasp-v0, as a Diffusion-Policy-style env runner.

Protocol (paper Sec. "Evaluation protocol", Table 1): every OS (f1..f4) at every stage (1..3),
``trials_per_os`` = 20 trials per OS per stage and evaluation seed (80 per stage, 240 per
seed), 3 seeds; the per-stage success rate is reported as mean and std over seeds. A trial is
a success if ``info["is_success"]`` is True at its final step. Seeds are fixed and shared by
every method: the env seed of a trial is :func:`episode_seed` (seed, stage, OS, trial), from
``start_seed`` = 100000 on (Diffusion Policy's test-seed range, disjoint from the expert's data
collection seeds), and the policy's torch/numpy/python RNGs are seeded with the same number
before the trial, so a result does not depend on how trials are spread over worker processes.

Stage 2/3 start states come from the env's bank; the runner asks for
``options={"stage": i, "opposition": os}`` and lets the env pick a compatible start state. If the
env raises ValueError (OS not available for any banked history), the trial is recorded as
invalid and left out of the rates (its count is reported).

Usage::

    python -m modex_policies.evaluate --checkpoint runs/bc/policy.safetensors --out runs/bc/eval

Outputs in ``--out``: ``episodes.csv`` (one row per trial), ``summary.csv`` and ``summary.md``
(per-stage success %, mean and std over seeds), ``metrics.json``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import multiprocessing as mp
import random
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from seqgrasp_env.opposition import os_names

PolicyFactory = Callable[[], Any]  # () -> modex_policies.core.interface.Policy
EnvFactory = Callable[[int], Any]  # stage -> gymnasium.Env


@dataclass
class EvalConfig:
    """Evaluation protocol (defaults: the paper's).

    Attributes:
        env_id: registered Gymnasium id.
        horizon: steps per stage episode; None = the env's default.
        stages: grasp stages to evaluate (paper: 1, 2, 3).
        oppositions: OSes to evaluate (paper: all four).
        trials_per_os: trials per OS per stage per seed (paper: 20).
        seeds: evaluation seeds (paper: 3).
        start_seed: first env seed (Diffusion Policy's test seeds start at 100000).
        workers: worker processes; <= 1 runs in this process.
        torch_threads: torch threads per worker.
        env_kwargs: extra ``gymnasium.make`` keyword arguments.
        show_progress: tqdm bar.
    """

    env_id: str = "SeqGrasp-v0"
    horizon: int | None = None
    stages: tuple[int, ...] = (1, 2, 3)
    oppositions: tuple[str, ...] = tuple(os_names())
    trials_per_os: int = 20
    seeds: tuple[int, ...] = (0, 1, 2)
    start_seed: int = 100_000
    workers: int = 2
    torch_threads: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    show_progress: bool = True

    def __post_init__(self) -> None:
        self.stages, self.seeds = tuple(self.stages), tuple(self.seeds)
        self.oppositions = tuple(self.oppositions)
        if not self.stages or any(s not in (1, 2, 3) for s in self.stages):
            raise ValueError(f"EvalConfig.stages must be a non-empty subset of (1, 2, 3), got {self.stages}")
        bad = [o for o in self.oppositions if o not in os_names()]
        if not self.oppositions or bad:
            raise ValueError(f"EvalConfig.oppositions must be a non-empty subset of {os_names()}, "
                             f"bad {bad}")
        if not 1 <= self.trials_per_os <= 100:
            raise ValueError(f"EvalConfig.trials_per_os must be in 1..100, got {self.trials_per_os}")
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ValueError(f"EvalConfig.seeds must be non-negative and non-empty, got {self.seeds}")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"EvalConfig.horizon must be >= 1, got {self.horizon}")


def episode_seed(start_seed: int, seed: int, stage: int, os_index: int, trial: int) -> int:
    """Env (and policy RNG) seed of one trial; distinct for every (seed, stage, OS, trial)."""
    return start_seed + seed * 10_000 + (stage - 1) * 1_000 + os_index * 100 + trial


@dataclass(frozen=True)
class TrialSpec:
    seed: int
    stage: int
    opposition: str
    trial: int
    env_seed: int


def trial_specs(cfg: EvalConfig) -> list[TrialSpec]:
    """Every trial of the protocol, in a fixed order."""
    return [TrialSpec(seed, stage, os, trial,
                      episode_seed(cfg.start_seed, seed, stage, os_names().index(os), trial))
            for seed in cfg.seeds for stage in cfg.stages for os in cfg.oppositions
            for trial in range(cfg.trials_per_os)]


def make_seqgrasp_env(stage: int, env_id: str = "SeqGrasp-v0", horizon: int | None = None,
                      **env_kwargs: Any):
    """The default env factory: ``gymnasium.make(env_id, stage=..., horizon=...)``."""
    import gymnasium

    import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)

    kwargs = dict(env_kwargs, stage=stage)
    if horizon is not None:
        kwargs["horizon"] = horizon
    return gymnasium.make(env_id, **kwargs)


# ---- one trial ----------------------------------------------------------------------------


def seed_everything(seed: int) -> None:
    import torch

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def run_trial(policy, env, spec: TrialSpec) -> dict[str, Any]:
    """Roll out one stage episode; success = ``info["is_success"]`` at the final step."""
    seed_everything(spec.env_seed)
    policy.reset()
    row = asdict(spec)
    try:
        obs, info = env.reset(seed=spec.env_seed,
                              options={"stage": spec.stage, "opposition": spec.opposition})
    except ValueError as e:
        return {**row, "valid": False, "success": False, "os_respected": False, "steps": 0,
                "error": str(e)}
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        steps += 1
        done = terminated or truncated
    return {**row, "valid": True, "success": bool(info.get("is_success", False)),
            "os_respected": bool(info.get("os_respected", False)), "steps": steps, "error": ""}


# ---- workers ------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(policy_factory: PolicyFactory, env_factory: EnvFactory, torch_threads: int) -> None:
    import torch

    torch.set_num_threads(torch_threads)
    _WORKER.clear()
    _WORKER.update(policy=policy_factory(), env_factory=env_factory, envs={})


def _worker_trial(spec: TrialSpec) -> dict[str, Any]:
    envs = _WORKER["envs"]
    if spec.stage not in envs:
        envs[spec.stage] = _WORKER["env_factory"](spec.stage)
    return run_trial(_WORKER["policy"], envs[spec.stage], spec)


def _close_worker_envs() -> None:
    for env in _WORKER.get("envs", {}).values():
        env.close()
    _WORKER.clear()


# ---- aggregation --------------------------------------------------------------------------


def summarize(results: Sequence[dict[str, Any]], cfg: EvalConfig) -> dict[str, float]:
    """Namespaced metrics: ``eval/stage{i}/success_rate`` (mean over seeds), ``..._std``,
    ``eval/stage{i}/{os}/success_rate``, counts, and ``eval/average/...`` over stages."""
    metrics: dict[str, float] = {}
    per_seed_avg = {s: [] for s in cfg.seeds}
    for stage in cfg.stages:
        rows = [r for r in results if r["stage"] == stage]
        rates = []
        for seed in cfg.seeds:
            valid = [r for r in rows if r["seed"] == seed and r["valid"]]
            rate = float(np.mean([r["success"] for r in valid])) if valid else float("nan")
            rates.append(rate)
            per_seed_avg[seed].append(rate)
            metrics[f"eval/stage{stage}/seed{seed}/success_rate"] = rate
        metrics[f"eval/stage{stage}/success_rate"] = float(np.mean(rates))
        metrics[f"eval/stage{stage}/success_rate_std"] = float(np.std(rates))
        for os in cfg.oppositions:
            valid = [r for r in rows if r["opposition"] == os and r["valid"]]
            metrics[f"eval/stage{stage}/{os}/success_rate"] = (
                float(np.mean([r["success"] for r in valid])) if valid else float("nan"))
        valid = [r for r in rows if r["valid"]]
        # Final-step grasp uses exactly the commanded OS fingers (env info "os_respected").
        metrics[f"eval/stage{stage}/os_respected_rate"] = (
            float(np.mean([r.get("os_respected", False) for r in valid])) if valid else float("nan"))
        metrics[f"eval/stage{stage}/n_episodes"] = float(sum(r["valid"] for r in rows))
        metrics[f"eval/stage{stage}/n_invalid"] = float(sum(not r["valid"] for r in rows))
    averages = [float(np.mean(v)) for v in per_seed_avg.values()]
    metrics["eval/average/success_rate"] = float(np.mean(averages))
    metrics["eval/average/success_rate_std"] = float(np.std(averages))
    return metrics


def summary_rows(metrics: dict[str, float], cfg: EvalConfig) -> list[dict[str, Any]]:
    rows = [{"stage": f"stage {s}", "success_mean_pct": 100 * metrics[f"eval/stage{s}/success_rate"],
             "success_std_pct": 100 * metrics[f"eval/stage{s}/success_rate_std"],
             "n_episodes": int(metrics[f"eval/stage{s}/n_episodes"]),
             "n_invalid": int(metrics[f"eval/stage{s}/n_invalid"])} for s in cfg.stages]
    rows.append({"stage": "average", "success_mean_pct": 100 * metrics["eval/average/success_rate"],
                 "success_std_pct": 100 * metrics["eval/average/success_rate_std"],
                 "n_episodes": sum(r["n_episodes"] for r in rows),
                 "n_invalid": sum(r["n_invalid"] for r in rows)})
    return rows


def markdown_table(rows: list[dict[str, Any]], method: str, n_seeds: int) -> str:
    lines = [f"| {method} | success % (mean +- std over {n_seeds} seeds) | episodes | invalid |",
             "|---|---|---|---|"]
    lines += [f"| {r['stage']} | {r['success_mean_pct']:.2f} +- {r['success_std_pct']:.2f} | "
              f"{r['n_episodes']} | {r['n_invalid']} |" for r in rows]
    return "\n".join(lines) + "\n"


def write_report(out_dir: str | Path, results: Sequence[dict[str, Any]], metrics: dict[str, float],
                 cfg: EvalConfig, method: str = "policy") -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, list(results[0]))
        writer.writeheader()
        writer.writerows(sorted(results, key=lambda r: r["env_seed"]))
    rows = summary_rows(metrics, cfg)
    with (out / "summary.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "summary.md").write_text(markdown_table(rows, method, len(cfg.seeds)))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")


# ---- runner -------------------------------------------------------------------------------


class EvalRunner:
    """``EvalRunner(config).run(policy_factory) -> metrics`` (Diffusion Policy env_runner style).

    Args:
        config: the protocol.
        env_factory: ``stage -> env``; default :func:`make_seqgrasp_env` with the config's
            id, horizon and kwargs. Must be picklable when ``workers > 1`` (a module-level
            function or ``functools.partial``).
    """

    def __init__(self, config: EvalConfig, env_factory: EnvFactory | None = None):
        self.config = config
        self.env_factory = env_factory or functools.partial(
            make_seqgrasp_env, env_id=config.env_id, horizon=config.horizon, **config.env_kwargs)
        self.results: list[dict[str, Any]] = []

    def run(self, policy_factory: PolicyFactory) -> dict[str, float]:
        """Run every trial; ``policy_factory()`` builds a fresh policy in each worker.

        The per-trial rows are kept in ``self.results``.
        """
        specs = trial_specs(self.config)
        bar = tqdm(total=len(specs), desc="eval", unit="ep", disable=not self.config.show_progress)
        results = []
        if self.config.workers <= 1:
            _init_worker(policy_factory, self.env_factory, self.config.torch_threads)
            try:
                for spec in specs:
                    results.append(_worker_trial(spec))
                    bar.update(1)
            finally:
                _close_worker_envs()
        else:
            with ProcessPoolExecutor(self.config.workers, mp_context=mp.get_context("spawn"),
                                     initializer=_init_worker,
                                     initargs=(policy_factory, self.env_factory,
                                               self.config.torch_threads)) as pool:
                futures = [pool.submit(_worker_trial, spec) for spec in specs]
                for fut in as_completed(futures):
                    results.append(fut.result())
                    bar.update(1)
        bar.close()
        self.results = sorted(results, key=lambda r: r["env_seed"])
        return summarize(self.results, self.config)


# ---- CLI ----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m modex_policies.evaluate",
                                description="Per-stage success of a MoDex policy on SeqGrasp-v0")
    p.add_argument("--checkpoint", type=Path, required=True, help="policy .safetensors")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--stages", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--oppositions", nargs="+", default=os_names())
    p.add_argument("--trials", type=int, default=20, help="trials per OS per stage per seed")
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--method", default="MoDex-BC", help="name in the Markdown table")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from modex_policies.core.checkpoint import load_policy

    args = build_parser().parse_args(argv)
    try:
        cfg = EvalConfig(horizon=args.horizon, stages=args.stages, oppositions=args.oppositions,
                         trials_per_os=args.trials, seeds=args.seeds, workers=args.workers,
                         show_progress=not args.no_progress)
        load_policy(args.checkpoint)  # fail fast, with the checkpoint's own error message
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    runner = EvalRunner(cfg)
    metrics = runner.run(functools.partial(load_policy, args.checkpoint))
    write_report(args.out, runner.results, metrics, cfg, method=args.method)
    print((args.out / "summary.md").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
