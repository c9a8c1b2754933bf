"""The paper's evaluation protocol on SeqGrasp-v0, as a Diffusion-Policy-style env runner.

Protocol (paper Sec. "Evaluation protocol", Table 1): every OS (f1..f4) at every stage (1..3),
``trials_per_os`` = 20 trials per OS per stage and evaluation seed (80 per stage, 240 per
seed), 3 seeds; the per-stage success rate is reported as mean and std over seeds. A trial is
a success if ``info["is_success"]`` is True at its final step. Seeds are fixed and shared by
every method: the env seed of a trial is :func:`episode_seed` (seed, stage, OS, trial), from
``start_seed`` = 100000 on (Diffusion Policy's test-seed range, disjoint from the expert's data
collection seeds), and the policy's torch/numpy/python RNGs are seeded with the same number
before the trial, so a result does not depend on how trials are spread over worker processes.

Stage 2/3 start states come from the env's bank, in one of two named protocol variants
(:mod:`seqgrasp_env.protocol`): ``feasible`` (the default, the headline) draws the trial's grasp
history from the fixed feasible list by the trial's seed and asks the env for a start state with
exactly that history (``options={"stage": i, "opposition": os, "history": h}``); ``all`` lets
the env draw any banked start state whose history lacks the OS (``{"stage", "opposition"}``).
A trial that cannot run (the env refuses the options, e.g. no banked state with that history)
counts as a failure: the denominator is always every trial of the protocol (80 per stage per
seed); the refused trials are counted (``n_invalid``) and listed in ``episodes.csv``, and
``EvalConfig(strict=True)`` (``--strict``, the paper profile) refuses to report with any.

Usage::

    python -m modex_policies.evaluate --checkpoint checkpoints/modex_bc_cpu.safetensors --out runs/eval
    python -m modex_policies.evaluate --checkpoint ... --out ... --backend vector --num-envs 2

Outputs in ``--out``: ``episodes.csv`` (one row per trial), ``summary.csv`` and ``summary.md``
(per-stage success %, mean and std over seeds), ``metrics.json``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import multiprocessing as mp
import random
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector.utils import create_empty_array
from tqdm import tqdm

from seqgrasp_env.data.episode_files import format_sequence, parse_sequence
from seqgrasp_env.opposition import os_names
from seqgrasp_env.protocol import PROTOCOLS, feasible_histories

PolicyFactory = Callable[[], Any]  # () -> modex_policies.core.interface.Policy
EnvFactory = Callable[[int], Any]  # stage -> gymnasium.Env
#: Where trials run: worker processes, or batched on gymnasium.vector envs.
BACKENDS = ("pool", "vector", "ray")


@dataclass
class EvalConfig:
    """Evaluation protocol (defaults: the paper's).

    Attributes:
        env_id: registered Gymnasium id.
        horizon: steps per stage episode (``gym.make``'s ``max_episode_steps``); None = the
            registered one (150).
        stages: grasp stages to evaluate (paper: 1, 2, 3).
        oppositions: OSes to evaluate (paper: all four).
        trials_per_os: trials per OS per stage per seed (paper: 20).
        seeds: evaluation seeds (paper: 3).
        start_seed: first env seed (Diffusion Policy's test seeds start at 100000).
        workers: worker processes of the ``pool`` backend; <= 1 runs in this process.
        backend: ``"pool"`` (default: one trial at a time per worker process, ``policy.act``;
            per-trial RNG seeding makes results independent of the worker count) or
            ``"vector"`` (``num_envs`` envs in a ``gymnasium.vector.AsyncVectorEnv``, one
            batched ``policy.act_batch`` per step; the policy RNG is seeded once per stage, so
            outcomes are reproducible for a given ``num_envs`` but not equal to ``pool``'s).
            ``"ray"``: the same per-trial tasks as ``pool`` on ``workers`` Ray actors
            (``ray.util.ActorPool``), so its rows equal ``pool``'s for the same specs; a local
            ``ray.init(num_cpus=workers)`` unless ``ray_address`` names a cluster.
        num_envs: envs of the ``vector`` backend (one per core is a good start).
        ray_address: the ``ray`` backend's cluster (``ray.init(address=...)``, e.g. ``"auto"``
            or ``"ray://head:10001"``); None starts a local Ray with ``workers`` CPUs.
        torch_threads: torch threads per worker (pool, ray) or of this process (vector).
        env_kwargs: extra ``gymnasium.make`` keyword arguments.
        protocol: ``"feasible"`` or ``"all"`` (how stage 2/3 start states are drawn, above).
        bank: where stage 2/3 start states come from: ``"evaluation"`` (default; the packaged
            evaluation bank, collected with seeds of its own range, never training data),
            ``"training"`` (the env's default bank, built from the training dataset) or the
            path of a bank ``.npz``. An ``init_state_bank`` in ``env_kwargs`` takes precedence.
        strict: raise instead of reporting when a trial could not run (the paper profile).
        show_progress: tqdm bar.
        n_action_steps: a test-time Ta for chunked policies (actions executed per predicted
            chunk; None: the policy's own), set by the runner on every policy it builds, whatever
            the factory or backend. Recorded in the provenance and the summary.
            Choose it on development trials (``bank="training"`` and a ``start_seed`` outside
            100000 .. 199999), never on the evaluation seeds.
    """

    env_id: str = "SeqGrasp-v0"
    horizon: int | None = None
    stages: tuple[int, ...] = (1, 2, 3)
    oppositions: tuple[str, ...] = tuple(os_names())
    trials_per_os: int = 20
    seeds: tuple[int, ...] = (0, 1, 2)
    start_seed: int = 100_000
    workers: int = 2
    backend: str = "pool"
    num_envs: int = 2
    ray_address: str | None = None
    torch_threads: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    protocol: str = "feasible"
    bank: str = "evaluation"
    strict: bool = False
    show_progress: bool = True
    n_action_steps: int | None = None

    def __post_init__(self) -> None:
        self.stages, self.seeds = tuple(self.stages), tuple(self.seeds)
        self.oppositions = tuple(self.oppositions)
        if not self.stages or any(s not in (1, 2, 3) for s in self.stages):
            raise ValueError(
                f"EvalConfig.stages must be a non-empty subset of (1, 2, 3), got {self.stages}"
            )
        bad = [o for o in self.oppositions if o not in os_names()]
        if not self.oppositions or bad:
            raise ValueError(
                f"EvalConfig.oppositions must be a non-empty subset of {os_names()}, bad {bad}"
            )
        if not 1 <= self.trials_per_os <= 100:
            raise ValueError(
                f"EvalConfig.trials_per_os must be in 1..100, got {self.trials_per_os}"
            )
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ValueError(
                f"EvalConfig.seeds must be non-negative and non-empty, got {self.seeds}"
            )
        if self.protocol not in PROTOCOLS:
            raise ValueError(
                f"EvalConfig.protocol must be one of {PROTOCOLS}, got {self.protocol!r}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"EvalConfig.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.num_envs < 1:
            raise ValueError(f"EvalConfig.num_envs must be >= 1, got {self.num_envs}")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"EvalConfig.horizon must be >= 1, got {self.horizon}")
        if self.start_seed < 0:
            raise ValueError(f"EvalConfig.start_seed must be >= 0, got {self.start_seed}")
        if self.n_action_steps is not None and self.n_action_steps < 1:
            raise ValueError(
                f"EvalConfig.n_action_steps must be >= 1 or None, got {self.n_action_steps}"
            )
        if self.bank not in ("evaluation", "training") and not Path(self.bank).is_file():
            raise ValueError(
                f"EvalConfig.bank must be 'evaluation', 'training' or an existing "
                f"bank file, got {self.bank!r}"
            )

    def make_kwargs(self) -> dict[str, Any]:
        """``gymnasium.make`` keyword arguments of every evaluation env (the bank resolved)."""
        from seqgrasp_env.bank import default_eval_bank_path

        kwargs = dict(self.env_kwargs)
        if self.bank != "training":
            path = default_eval_bank_path() if self.bank == "evaluation" else Path(self.bank)
            kwargs.setdefault("init_state_bank", str(path))
        return kwargs


def episode_seed(start_seed: int, seed: int, stage: int, os_index: int, trial: int) -> int:
    """Env (and policy RNG) seed of one trial; distinct for every (seed, stage, OS, trial)."""
    return start_seed + seed * 10_000 + (stage - 1) * 1_000 + os_index * 100 + trial


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its evaluation seed, stage, OS, index, env seed and (feasible protocol,
    stages 2/3) the grasp history its start state must have, ``"f2->f1"`` style ("" = any)."""

    seed: int
    stage: int
    opposition: str
    trial: int
    env_seed: int
    history: str = ""


def trial_history(protocol: str, stage: int, opposition: str, env_seed: int) -> str:
    """The start-state history of a trial: drawn uniformly from the feasible list by the
    trial's env seed (feasible protocol), or "" (stage 1, or the env's choice under ``all``)."""
    if protocol == "all" or stage == 1:
        return ""
    options = feasible_histories(stage, opposition)
    pick = np.random.default_rng([env_seed, 0x4157]).integers(len(options))
    return format_sequence(options[int(pick)])


def trial_specs(cfg: EvalConfig) -> list[TrialSpec]:
    """Every trial of the protocol, in a fixed order."""
    specs = []
    for seed in cfg.seeds:
        for stage in cfg.stages:
            for os_ in cfg.oppositions:
                for trial in range(cfg.trials_per_os):
                    env_seed = episode_seed(
                        cfg.start_seed, seed, stage, os_names().index(os_), trial
                    )
                    specs.append(
                        TrialSpec(
                            seed,
                            stage,
                            os_,
                            trial,
                            env_seed,
                            trial_history(cfg.protocol, stage, os_, env_seed),
                        )
                    )
    return specs


def sensor_kwargs(cameras: tuple[str, ...] | None) -> dict[str, Any]:
    """Env keyword arguments that render a policy's point clouds with the cameras it was trained
    on (``policy.point_cloud_cameras``, set by ``load_policy``); ``None`` (no checkpoint, e.g.
    the expert) keeps the env's default sensor."""
    if cameras is None:
        return {}
    from seqgrasp_env.pointcloud import PointCloudConfig

    return {"point_cloud_config": PointCloudConfig(cameras=tuple(cameras))}


def with_policy_sensor(config: EvalConfig, cameras: tuple[str, ...] | None) -> EvalConfig:
    """``config`` with the evaluation envs' cloud sensor set to a policy's own ``cameras``
    (an explicit ``point_cloud_config`` in ``config.env_kwargs`` takes precedence)."""
    return replace(config, env_kwargs={**sensor_kwargs(cameras), **config.env_kwargs})


def checkpoint_sensor(checkpoint: str | Path | None) -> tuple[str, ...] | None:
    """The cloud cameras of a checkpoint file's policy, read from its header (``None`` without a
    checkpoint, or for a file that cannot be read: loading it reports that error)."""
    from modex_policies.core.checkpoint import (
        CheckpointError,
        checkpoint_cameras,
        checkpoint_metadata,
    )

    if checkpoint is None:
        return None
    try:
        return checkpoint_cameras(checkpoint_metadata(checkpoint))
    except (CheckpointError, OSError):
        return None


def make_seqgrasp_env(
    stage: int, env_id: str = "SeqGrasp-v0", horizon: int | None = None, **env_kwargs: Any
):
    """The default env factory: ``gymnasium.make(env_id, stage=..., max_episode_steps=horizon)``
    (``None`` keeps the registered horizon)."""
    import gymnasium

    import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)

    return gymnasium.make(env_id, stage=stage, max_episode_steps=horizon, **env_kwargs)


# ---- one trial ----------------------------------------------------------------------------


def seed_everything(seed: int) -> None:
    import torch

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def run_trial(policy, env, spec: TrialSpec) -> dict[str, Any]:
    """Roll out one stage episode; success = ``info["is_success"]`` at the final step."""
    seed_everything(spec.env_seed)
    if getattr(policy, "requires_env", False):  # a privileged method reads the simulator
        policy.bind(env)
    policy.reset()
    try:
        obs, info = env.reset(seed=spec.env_seed, options=trial_options(spec))
    except ValueError as e:
        return invalid_row(spec, e)
    start_history = format_sequence(info.get("history", []))
    steps, table_steps, done = 0, 0, False
    try:
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            steps += 1
            table_steps += bool(info.get("hand_table", False))
            done = terminated or truncated
    except Exception as e:  # noqa: BLE001 - the protocol: a trial that raises is a listed failure
        # (the policy's or the env's error); the caller rebuilds the env (``crashed``).
        return {
            **invalid_row(spec, f"{type(e).__name__} at step {steps}: {e}"),
            "crashed": True,
            "steps": steps,
            "start_history": start_history,
        }
    # A policy may say how its trial went beyond success (SeqDiffuser: grasp vs planner failure).
    return outcome_row(
        spec, info, steps, note=str(getattr(policy, "trial_note", "")), hand_table_steps=table_steps
    )


def trial_options(spec: TrialSpec) -> dict[str, Any]:
    """The env's ``reset`` options of a trial."""
    options = {"stage": spec.stage, "opposition": spec.opposition}
    if spec.history:
        options["history"] = parse_sequence(spec.history)
    return options


def outcome_row(
    spec: TrialSpec,
    final_info: dict[str, Any],
    steps: int,
    note: str = "",
    hand_table_steps: int | None = None,
) -> dict[str, Any]:
    """One ``episodes.csv`` row: success is ``info["is_success"]`` at the trial's final step;
    ``note`` is the policy's ``trial_note`` (e.g. SeqDiffuser's planner failure), if any;
    ``hand_table_steps`` counts the steps with a hand-table contact (``info["hand_table"]``);
    ``start_history`` is the history the start state really had (``info["history"]``; under
    ``all`` the trial's ``history`` is "" and the env drew it)."""
    held = np.asarray(final_info.get("held", []), dtype=bool)
    return {
        **asdict(spec),
        "start_history": format_sequence(final_info.get("history", [])),
        "valid": True,
        "success": bool(final_info.get("is_success", False)),
        "os_respected": bool(final_info.get("os_respected", False)),
        "steps": steps,
        "error": "",
        "note": note,
        # What the failure breakdown of the benchmark tables reads (final step).
        # None (not NaN, which equals nothing) when an env does not report it.
        "target_dz": (
            None if final_info.get("target_dz") is None else float(final_info["target_dz"])
        ),
        "target_held": bool(final_info.get("target_held", False)),
        "held_all": bool(held.all()) if held.size else True,
        "hand_table_steps": hand_table_steps,
    }


def invalid_row(spec: TrialSpec, error: Exception | str) -> dict[str, Any]:
    """A trial that could not run: the env refused its reset options (e.g. no compatible start
    state), or the policy or the env raised mid-episode (``run_trial``). It counts as a failure
    in every rate and is listed; a strict protocol refuses to report it."""
    return {
        **asdict(spec),
        "start_history": "",
        "valid": False,
        "success": False,
        "os_respected": False,
        "steps": 0,
        "error": str(error),
        "note": "",
        "target_dz": None,
        "target_held": False,
        "held_all": False,
        "hand_table_steps": None,
    }


# ---- workers ------------------------------------------------------------------------------


def map_on_workers(
    initializer: Callable[..., None],
    initargs: tuple,
    task: Callable[[Any], Any],
    items: Sequence[Any],
    workers: int,
    on_result: Callable[[Any], None],
    teardown: Callable[[], None],
) -> None:
    """``task(item)`` for every item, ``on_result`` per result as it finishes: in this process
    for ``workers <= 1`` (``initializer(*initargs)`` first, ``teardown()`` after, even on error),
    else on ``workers`` spawned processes each initialised once (spawn: a fork would inherit
    MuJoCo/torch thread state). The stage-trial pool and the full-sequence pool both run on it."""
    if workers <= 1:
        initializer(*initargs)
        try:
            for item in items:
                on_result(task(item))
        finally:
            teardown()
        return
    with ProcessPoolExecutor(
        workers, mp_context=mp.get_context("spawn"), initializer=initializer, initargs=initargs
    ) as pool:
        for fut in as_completed([pool.submit(task, item) for item in items]):
            on_result(fut.result())


_WORKER: dict[str, Any] = {}


def _init_worker(
    policy_factory: PolicyFactory, env_factory: EnvFactory, torch_threads: int
) -> None:
    import torch

    torch.set_num_threads(torch_threads)
    _WORKER.clear()
    _WORKER.update(policy=policy_factory(), env_factory=env_factory, envs={})


def _worker_trial(spec: TrialSpec) -> dict[str, Any]:
    envs = _WORKER["envs"]
    if spec.stage not in envs:
        envs[spec.stage] = _WORKER["env_factory"](spec.stage)
    row = run_trial(_WORKER["policy"], envs[spec.stage], spec)
    if row.pop("crashed", False):  # its state is suspect: the next trial gets a fresh env
        envs.pop(spec.stage).close()
    return row


def _close_worker_envs() -> None:
    for env in _WORKER.get("envs", {}).values():
        env.close()
    _WORKER.clear()


# ---- aggregation --------------------------------------------------------------------------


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
    """Success difference b - a of two paired binary outcomes (e.g. two policies on the same trials).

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
    with (out / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, list(results[0]))
        writer.writeheader()
        writer.writerows(sorted(results, key=lambda r: r["env_seed"]))
    rows = summary_rows(metrics, cfg)
    with (out / "summary.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    prov = provenance(cfg)
    from modex_policies.core.checkpoint import NOT_RECORDED

    notes = ""
    if trained_on is not None:
        prov["policy_trained_on_manifest"] = trained_on
        if trained_on == NOT_RECORDED:
            notes = " The checkpoint does not record the manifest it was trained under."
        elif trained_on != prov["manifest"]:
            notes = f" The policy was trained under manifest `{trained_on}`."
    if cfg.n_action_steps is not None:
        notes += f" Test-time Ta = {cfg.n_action_steps} (not the checkpoint's)."
    if cfg.start_seed != EvalConfig.start_seed:
        notes += f" Env seeds from {cfg.start_seed} (not the evaluation seeds)."
    (out / "summary.md").write_text(
        f"Protocol `{cfg.protocol}`, start states from the {prov['bank']} bank "
        f"(sha256 {prov['bank_sha256'][:12]}), manifest `{prov['manifest']}`, clouds from "
        f"{' + '.join(prov['point_cloud_cameras'])}.{notes}\n\n"
        + markdown_table(rows, method, len(cfg.seeds))
        + note_breakdown(results)
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    (out / "provenance.json").write_text(json.dumps(prov, indent=2, sort_keys=True) + "\n")


def provenance(cfg: EvalConfig) -> dict[str, Any]:
    """What a result was produced on: the manifest id, the protocol and the start-state bank."""
    from seqgrasp_env.bank import default_bank_path, default_eval_bank_path
    from seqgrasp_env.data.manifest import manifest_id, sha256_file, software_stack

    # Named from the bank the envs really get (env_kwargs may override cfg.bank).
    bank = Path(cfg.make_kwargs().get("init_state_bank") or default_bank_path())
    names = {
        default_eval_bank_path().resolve(): "evaluation",
        default_bank_path().resolve(): "training",
    }
    return {
        "manifest": manifest_id(),
        "protocol": cfg.protocol,
        "bank": names.get(bank.resolve(), "custom"),
        "bank_path": str(bank),
        "bank_sha256": sha256_file(bank) if bank.exists() else "missing",
        "seeds": list(cfg.seeds),
        "trials_per_os": cfg.trials_per_os,
        "start_seed": cfg.start_seed,
        "point_cloud_cameras": list(eval_cameras(cfg)),
        "n_action_steps_override": cfg.n_action_steps,
        # single trials can differ across MuJoCo / NumPy versions and CPUs
        "software": software_stack(),
    }


def eval_cameras(cfg: EvalConfig) -> tuple[str, ...]:
    """The cameras the evaluation envs render clouds with (the policy's, else the default)."""
    from seqgrasp_env.pointcloud import PointCloudConfig

    pc = cfg.env_kwargs.get("point_cloud_config") or PointCloudConfig()
    return tuple(pc.cameras)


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
            make_seqgrasp_env, env_id=config.env_id, horizon=config.horizon, **config.make_kwargs()
        )
        self.results: list[dict[str, Any]] = []

    def run(self, policy_factory: PolicyFactory) -> dict[str, float]:
        """Run every trial; ``policy_factory()`` builds a fresh policy in each worker.

        The per-trial rows are kept in ``self.results``.
        """
        self.results = sorted(
            self.run_specs(policy_factory, trial_specs(self.config)), key=lambda r: r["env_seed"]
        )
        refused = [r for r in self.results if not r["valid"]]
        if refused and self.config.strict:
            listed = "; ".join(
                f"seed {r['env_seed']} stage {r['stage']} {r['opposition']} "
                f"history {r['history'] or '-'}: {r['error']}"
                for r in refused[:5]
            )
            raise RuntimeError(
                f"{len(refused)} of {len(self.results)} trials could not run and "
                f"the protocol is strict (e.g. {listed})"
            )
        return summarize(self.results, self.config)

    def run_specs(
        self,
        policy_factory: PolicyFactory,
        specs: Sequence[TrialSpec],
        on_trial: Callable[[dict], None] | None = None,
        desc: str = "eval",
    ) -> list[dict[str, Any]]:
        """Run exactly ``specs`` (any subset of the protocol's, e.g. those a cache lacks) on
        the configured backend; ``on_trial(row)`` runs in this process as each trial ends (in
        completion order), so a caller can persist rows one by one."""
        bar = tqdm(total=len(specs), desc=desc, unit="ep", disable=not self.config.show_progress)
        if self.config.n_action_steps is not None:
            policy_factory = functools.partial(
                _build_with_action_steps, policy_factory, self.config.n_action_steps
            )

        def done(row: dict[str, Any]) -> None:
            bar.update(1)
            if on_trial is not None:
                on_trial(row)

        try:
            if self.config.backend == "vector":
                return run_vector_trials(
                    policy_factory,
                    self.env_factory,
                    list(specs),
                    self.config.num_envs,
                    self.config.torch_threads,
                    on_trial=done,
                )
            if self.config.backend == "ray":
                return self._run_ray(policy_factory, list(specs), done)
            return self._run_pool(policy_factory, list(specs), done)
        finally:
            bar.close()

    def _run_pool(
        self, policy_factory: PolicyFactory, specs: list[TrialSpec], done: Callable[[dict], None]
    ) -> list[dict]:
        results: list[dict] = []

        def collect(row: dict) -> None:
            results.append(row)
            done(row)

        map_on_workers(
            _init_worker,
            (policy_factory, self.env_factory, self.config.torch_threads),
            _worker_trial,
            specs,
            self.config.workers,
            collect,
            _close_worker_envs,
        )
        return results

    def _run_ray(
        self, policy_factory: PolicyFactory, specs: list[TrialSpec], done: Callable[[dict], None]
    ) -> list[dict]:
        """The pool backend's tasks on Ray actors: each actor holds one policy and its envs
        (``_init_worker``) and runs ``_worker_trial`` per spec; ``ActorPool`` hands out specs."""
        try:
            import ray
            from ray.util import ActorPool
        except ImportError as e:
            raise RuntimeError("the ray backend needs ray: pip install 'seqgrasp[bench]'") from e
        cfg = self.config
        started = not ray.is_initialized()
        if started:
            if cfg.ray_address is None:
                ray.init(
                    num_cpus=max(cfg.workers, 1),
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                )
            else:
                ray.init(address=cfg.ray_address, log_to_driver=False)
        n = max(1, min(cfg.workers, len(specs)))
        actor = ray.remote(num_cpus=1)(_RayTrialWorker)
        actors = [
            actor.remote(policy_factory, self.env_factory, cfg.torch_threads) for _ in range(n)
        ]
        results = []
        try:
            for row in ActorPool(actors).map_unordered(lambda a, spec: a.run.remote(spec), specs):
                results.append(row)
                done(row)
        finally:
            for a in actors:
                ray.kill(a)
            if started:
                ray.shutdown()
        return results


class _RayTrialWorker:
    """A Ray actor running trials like a pool worker process (same initialiser, same trial)."""

    def __init__(self, policy_factory: PolicyFactory, env_factory: EnvFactory, torch_threads: int):
        _init_worker(policy_factory, env_factory, torch_threads)

    def run(self, spec: TrialSpec) -> dict[str, Any]:
        return _worker_trial(spec)


# ---- vector backend -----------------------------------------------------------------------


class TrialSlot(gymnasium.Wrapper):
    """One env of a vector rollout: a slot that runs one trial after another.

    ``reset`` takes its options from ``trial_options`` (set per env with
    ``VectorEnv.set_attr``, since a vector reset passes one options dict to every env); a reset
    the env refuses with ``ValueError`` is reported in ``info["trial_error"]`` instead of
    killing the worker; after its episode ends the slot stands still (``step`` returns the last
    observation, reward 0, truncated) until it is reset, so a lock-step vector env can go on
    with the other slots.
    """

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self.trial_options: dict[str, Any] | None = None
        self._done = True
        self._last_obs = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        try:
            obs, info = self.env.reset(seed=seed, options=options or self.trial_options)
        except ValueError as e:
            self._done = True
            if self._last_obs is None:
                self._last_obs = create_empty_array(self.observation_space, n=None, fn=np.zeros)
            return self._last_obs, {"trial_error": str(e)}
        self._done, self._last_obs = False, obs
        return obs, info

    def step(self, action):
        if self._done:
            return self._last_obs, 0.0, False, True, {"idle": True}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._done, self._last_obs = terminated or truncated, obs
        return obs, reward, terminated, truncated, info


def _slot_env(env_factory: EnvFactory, stage: int) -> TrialSlot:
    return TrialSlot(env_factory(stage))


def make_trial_vector_env(env_factory: EnvFactory, stage: int, num_envs: int):
    """``num_envs`` :class:`TrialSlot` envs of ``stage`` in one ``gymnasium.vector`` env
    (async, one process per env, with autoreset off: the runner resets slots itself)."""
    fns = [functools.partial(_slot_env, env_factory, stage)] * num_envs
    mode = gymnasium.vector.AutoresetMode.DISABLED
    if num_envs == 1:
        return gymnasium.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    return gymnasium.vector.AsyncVectorEnv(fns, context="spawn", autoreset_mode=mode)


def _info_at(infos: dict[str, Any], key: str, i: int, default: Any = None) -> Any:
    """Env ``i``'s value of ``key`` in a vector env's merged info dict (``_key`` is the mask)."""
    if key in infos and infos.get(f"_{key}", np.ones(i + 1, bool))[i]:
        return infos[key][i]
    return default


def run_vector_trials(
    policy_factory: PolicyFactory,
    env_factory: EnvFactory,
    specs: Sequence[TrialSpec],
    num_envs: int,
    torch_threads: int = 1,
    on_trial: Callable[[dict], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``specs`` on ``gymnasium.vector`` envs, ``num_envs`` trials at a time per stage.

    Every slot runs one trial after another; all slots step together through one
    ``policy.act_batch`` call, and a slot whose trial ended is reset to the next trial (its
    policy state too, ``policy.reset(env_ids=[i])``). Rows as :func:`run_trial`'s.
    """
    import torch

    torch.set_num_threads(torch_threads)
    policy = policy_factory()
    if getattr(policy, "requires_env", False):
        raise ValueError(
            f"{type(policy).__name__} reads its env's simulator and runs on the "
            "pool backend only (the vector backend's envs live in other processes)"
        )
    rows: list[dict[str, Any]] = []

    def record(row: dict[str, Any]) -> None:
        rows.append(row)
        if on_trial is not None:
            on_trial(row)

    for stage in sorted({s.stage for s in specs}):
        group = [s for s in specs if s.stage == stage]
        n = min(num_envs, len(group))
        envs = make_trial_vector_env(env_factory, stage, n)
        try:
            seed_everything(group[0].env_seed)
            policy.reset()
            _run_stage_group(envs, policy, group, record)
        finally:
            envs.close()
    return rows


def _run_stage_group(envs, policy, group: list[TrialSpec], record) -> None:
    n = envs.num_envs
    pending = list(reversed(group))  # pop() takes them in protocol order
    current: list[TrialSpec | None] = [None] * n
    steps = np.zeros(n, dtype=np.int64)
    table_steps = np.zeros(n, dtype=np.int64)
    obs = None

    def start(slots: np.ndarray):
        """Reset the given slots to their next trials (again where a reset was refused)."""
        nonlocal obs
        todo = [int(i) for i in slots]
        while todo and pending:
            todo = todo[: len(pending)]
            for i in todo:
                current[i] = pending.pop()
            mask = np.zeros(n, dtype=bool)
            mask[todo] = True
            envs.set_attr(
                "trial_options",
                [trial_options(current[i]) if current[i] else None for i in range(n)],
            )
            seeds = [current[i].env_seed if mask[i] else None for i in range(n)]
            obs, infos = envs.reset(seed=seeds, options={"reset_mask": mask})
            refused = []
            for i in todo:
                error = _info_at(infos, "trial_error", i)
                if error is not None:
                    record(invalid_row(current[i], error))
                    current[i] = None
                    refused.append(i)
            started = [i for i in todo if i not in refused]
            if started:
                policy.reset(env_ids=started)
                steps[started] = 0
                table_steps[started] = 0
            todo = refused

    start(np.arange(n))
    while any(c is not None for c in current):
        actions = policy.act_batch(obs)
        obs, _, terminated, truncated, infos = envs.step(actions)
        ended = []
        for i, spec in enumerate(current):
            if spec is None:
                continue
            steps[i] += 1
            table_steps[i] += bool(_info_at(infos, "hand_table", i, False))
            if terminated[i] or truncated[i]:
                # The final step's fields that run_trial's rows carry (the failure breakdown).
                final = {
                    k: v
                    for k in (
                        "is_success",
                        "os_respected",
                        "target_dz",
                        "target_held",
                        "held",
                        "history",
                    )
                    if (v := _info_at(infos, k, i)) is not None
                }
                record(
                    outcome_row(spec, final, int(steps[i]), hand_table_steps=int(table_steps[i]))
                )
                current[i] = None
                ended.append(i)
        if ended and pending:
            start(np.array(ended))


# ---- CLI ----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m modex_policies.evaluate",
        description="Per-stage success of a policy checkpoint of any registered method on "
        "SeqGrasp-v0 (the paper's protocol)",
    )
    p.add_argument(
        "--checkpoint", type=Path, help="policy .safetensors (its method is read from it)"
    )
    p.add_argument(
        "--method",
        default=None,
        help="a registered method that needs no checkpoint, e.g. expert (the ceiling)",
    )
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--stages", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--oppositions", nargs="+", default=os_names())
    p.add_argument("--trials", type=int, default=20, help="trials per OS per stage per seed")
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="feasible",
        help="stage-2/3 start states: feasible (fixed history list, the headline) or "
        "all (any banked state whose history lacks the OS)",
    )
    p.add_argument(
        "--bank",
        default="evaluation",
        help="stage 2/3 start states: 'evaluation' (the packaged evaluation bank), "
        "'training' (the env's default bank) or a bank .npz path",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse to report if any trial could not run (the paper profile)",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="pool",
        help="pool: trials spread over --workers processes (bit-reproducible for any "
        "worker count); vector: --num-envs envs in a gymnasium AsyncVectorEnv; "
        "ray: pool's trials as Ray tasks (--ray-address for a cluster)",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        help="Ray cluster address for --backend ray (default: a local ray.init)",
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--num-envs", type=int, default=2)
    p.add_argument(
        "--title",
        default=None,
        help="name in the Markdown table (default: the method's display name)",
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--start-seed",
        type=int,
        default=EvalConfig.start_seed,
        help="first env seed (default 100000: the evaluation seeds; development "
        "trials, e.g. choosing --n-action-steps, use another range with "
        "--bank training)",
    )
    p.add_argument(
        "--n-action-steps",
        type=int,
        default=None,
        help="test-time Ta of a chunked policy (default: the checkpoint's)",
    )
    return p


def apply_action_steps(policy, n_action_steps: int | None):
    """A test-time Ta on a built policy (``None``: unchanged); returns the policy.

    Raises:
        ValueError: a Ta for a policy that does not execute chunks, or one longer than its chunk.
    """
    from modex_policies.core.interface import ChunkedPolicy

    if n_action_steps is None:
        return policy
    if not isinstance(policy, ChunkedPolicy):
        raise ValueError(f"n_action_steps: {type(policy).__name__} does not execute action chunks")
    policy.set_action_steps(n_action_steps)
    return policy


def _build_with_action_steps(policy_factory: PolicyFactory, n_action_steps: int):
    """``policy_factory()`` with a test-time Ta (module level: picklable for the workers)."""
    return apply_action_steps(policy_factory(), n_action_steps)


def main(argv: list[str] | None = None) -> int:
    from modex_policies.core.checkpoint import load_policy, trained_on_manifest
    from modex_policies.core.registry import get_method

    args = build_parser().parse_args(argv)
    try:
        cfg = EvalConfig(
            horizon=args.horizon,
            stages=args.stages,
            oppositions=args.oppositions,
            trials_per_os=args.trials,
            seeds=args.seeds,
            workers=args.workers,
            backend=args.backend,
            num_envs=args.num_envs,
            ray_address=args.ray_address,
            protocol=args.protocol,
            bank=args.bank,
            strict=args.strict,
            show_progress=not args.no_progress,
            start_seed=args.start_seed,
            n_action_steps=args.n_action_steps,
        )
        if (args.checkpoint is None) == (args.method is None):
            raise ValueError("give exactly one of --checkpoint PATH or --method NAME")
        if args.checkpoint is not None:
            # fail fast, with the checkpoint's own error message
            loaded = apply_action_steps(load_policy(args.checkpoint), cfg.n_action_steps)
            spec = get_method(loaded.method)
            factory = functools.partial(load_policy, args.checkpoint)  # the runner sets Ta
            cfg = with_policy_sensor(cfg, loaded.point_cloud_cameras)
        else:
            spec = get_method(args.method)
            if args.n_action_steps is not None:
                raise ValueError("--n-action-steps applies to a --checkpoint policy")
            if spec.needs_checkpoint:
                raise ValueError(
                    f"method {spec.name!r} is loaded from a checkpoint: pass --checkpoint PATH"
                )
            factory = spec.load_class()
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    runner = EvalRunner(cfg)
    try:
        metrics = runner.run(factory)
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    title = args.title or spec.title
    trained_on = None if args.checkpoint is None else trained_on_manifest(args.checkpoint)
    write_report(
        args.out,
        runner.results,
        metrics,
        cfg,
        method=f"{title} ({cfg.protocol})",
        trained_on=trained_on,
    )
    print((args.out / "summary.md").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
