"""DPPO fine-tuning speed: rollout env steps/s, update samples/s, wall time per iteration, and
the policy decision against the env time it must fit in, all measured in one run.

Usage::

    python -m benchmarks.speed.finetune_speed [--init checkpoints/modex_bc_cpu.safetensors]
        [--profile cpu] [--iterations 3] [--threads 2]

Goals: the cpu profile's full run <= 2 h on 2 cores; a policy decision (DDIM 10,
batch 1) <= 15 ms; at batch = number of envs, the decision <= 1/4 of the env time per decision
(N envs x Ta env steps). The iterations run in a temporary folder and write nothing else.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import tyro

from benchmarks.speed.policy_speed import time_call as median_seconds
from modex_policies.modex.dppo import get_dppo_profile
from modex_policies.modex.finetune import DPPOTrainer

ROOT = Path(__file__).resolve().parents[2]


@dataclasses.dataclass(frozen=True)
class Config:
    """DPPO fine-tuning speed: rollout, update and decision latency."""

    init: Path = ROOT / "checkpoints" / "modex_bc_cpu.safetensors"
    """Pre-trained MoDex-BC checkpoint the fine-tuning starts from."""
    profile: str = "cpu"
    """DPPO profile."""
    iterations: int = 3
    """Fine-tuning iterations timed (the medians are printed)."""
    threads: int = 2
    """Torch threads."""


@dataclasses.dataclass
class Timings:
    """Per-iteration seconds and counts, and the decision latencies (seconds)."""

    rollouts: list[float]
    updates: list[float]
    pairs: list[int]
    env_steps: list[int]
    decide_1: float
    decide_n: float
    deterministic_1: float
    n_action_steps: int


def decision_times(tr: DPPOTrainer, ro, cfg) -> tuple[float, float, float]:
    """Median seconds of a stochastic decision at batch 1 and at batch ``n_envs``, and of a
    deterministic one at batch 1, on observations of the last rollout."""
    a = tr.actor
    obs1 = {k: v[0, :1] for k, v in ro.obs.items()}
    obs_n = {k: v[0] for k, v in ro.obs.items()}

    def decide(obs):
        with torch.no_grad():
            a.sample_chain(
                tr._condition(obs),
                eta=cfg.ddim_eta,
                min_std=cfg.min_sampling_std,
                noise_clip=cfg.noise_clip,
            )

    d1 = median_seconds(lambda: decide(obs1), 20)
    dn = median_seconds(lambda: decide(obs_n), 20)
    det1 = median_seconds(lambda: a.predict_chunk(obs1), 20)
    return d1, dn, det1


def measure(args: Config, cfg) -> Timings:
    """Run ``args.iterations`` fine-tuning iterations in a temporary folder and time them."""
    with tempfile.TemporaryDirectory() as tmp:
        tr = DPPOTrainer(cfg, args.init, tmp, show_progress=False)
        try:
            rollouts, updates, pairs, env_steps = [], [], [], []
            for _ in range(args.iterations):
                ro = tr.rollout()
                t0 = time.perf_counter()
                tr.update(ro)
                updates.append(time.perf_counter() - t0)
                rollouts.append(ro.seconds)
                env_steps.append(ro.env_steps)
                pairs.append(int(ro.valid.sum()) * cfg.ft_denoising_steps * cfg.update_epochs)
                tr.iteration += 1
            d1, dn, det1 = decision_times(tr, ro, cfg)
            ta = tr.actor.config.n_action_steps
        finally:
            tr.close()
    return Timings(rollouts, updates, pairs, env_steps, d1, dn, det1, ta)


def report(args: Config, cfg, t: Timings) -> None:
    """Print the markdown table of :func:`measure`'s timings against the goals."""
    n, ta = cfg.n_envs, t.n_action_steps
    roll = float(np.median(t.rollouts))
    upd = float(np.median(t.updates))
    decisions = int(np.ceil(cfg.max_episode_steps / ta))
    env_per_decision = (roll - decisions * t.decide_n) / decisions
    it = roll + upd
    full = get_dppo_profile(args.profile).iterations
    print(
        f"profile {args.profile}: {n} envs, Ta {ta}, K' {cfg.ft_denoising_steps}, "
        f"{args.threads} threads, {args.iterations} iterations (medians)"
    )
    print("| quantity | value |\n|---|---|")
    print(f"| rollout env steps/s | {np.median(t.env_steps) / roll:.0f} |")
    print(
        f"| update (decision, denoising step) samples/s, all epochs | "
        f"{np.median(t.pairs) / upd:.0f} |"
    )
    print(f"| wall per iteration | {it:.2f} s (rollout {roll:.2f} + update {upd:.2f}) |")
    print(f"| full run of {full} iterations | {full * it / 3600:.2f} h (goal <= 2 h) |")
    print(f"| decision, batch 1, stochastic chain (fine-tuning) | {1e3 * t.decide_1:.1f} ms |")
    print(
        f"| decision, batch 1, deterministic (evaluation) | {1e3 * t.deterministic_1:.1f} ms "
        "(goal <= 15 ms) |"
    )
    print(f"| decision, batch {n} | {1e3 * t.decide_n:.1f} ms |")
    print(f"| env time per decision ({n} envs x {ta} steps) | {1e3 * env_per_decision:.1f} ms |")
    print(
        f"| decision / env time per decision | {t.decide_n / env_per_decision:.2f} (goal <= 0.25) |"
    )


def main(argv: list[str] | None = None) -> None:
    args = tyro.cli(Config, args=argv)
    cfg = get_dppo_profile(args.profile).replace(
        iterations=args.iterations, num_threads=args.threads, n_critic_warmup_itr=0
    )
    report(args, cfg, measure(args, cfg))


if __name__ == "__main__":
    main()
