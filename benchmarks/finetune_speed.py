"""DPPO fine-tuning speed: rollout env steps/s, update samples/s, wall time per iteration, and
the policy decision against the env time it must fit in, all measured in one run.

Usage::

    python benchmarks/finetune_speed.py [--init checkpoints/modex_bc_cpu.safetensors]
        [--profile cpu] [--iterations 3] [--threads 2]

Goals (issue #11): the cpu profile's full run <= 2 h on 2 cores; a policy decision (DDIM 10,
batch 1) <= 15 ms; at batch = number of envs, the decision <= 1/4 of the env time per decision
(N envs x Ta env steps). The iterations run in a temporary folder and write nothing else.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.policy_speed import time_call as median_seconds
from modex_policies.modex.dppo import get_dppo_profile
from modex_policies.modex.finetune import DPPOTrainer

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--init", type=Path, default=ROOT / "checkpoints" / "modex_bc_cpu.safetensors")
    p.add_argument("--profile", default="cpu")
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    cfg = get_dppo_profile(args.profile).replace(
        iterations=args.iterations, num_threads=args.threads, n_critic_warmup_itr=0
    )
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
        finally:
            tr.close()
    n, ta = cfg.n_envs, a.config.n_action_steps
    roll = float(np.median(rollouts))
    decisions = int(np.ceil(cfg.max_episode_steps / ta))
    env_per_decision = (roll - decisions * dn) / decisions
    it = roll + float(np.median(updates))
    print(
        f"profile {args.profile}: {n} envs, Ta {ta}, K' {cfg.ft_denoising_steps}, "
        f"{args.threads} threads, {args.iterations} iterations (medians)"
    )
    print("| quantity | value |\n|---|---|")
    print(f"| rollout env steps/s | {np.median(env_steps) / roll:.0f} |")
    print(
        f"| update (decision, denoising step) samples/s, all epochs | "
        f"{np.median(pairs) / np.median(updates):.0f} |"
    )
    print(
        f"| wall per iteration | {it:.2f} s (rollout {roll:.2f} + update {np.median(updates):.2f}) |"
    )
    print(
        f"| full run of {get_dppo_profile(args.profile).iterations} iterations | "
        f"{get_dppo_profile(args.profile).iterations * it / 3600:.2f} h (goal <= 2 h) |"
    )
    print(f"| decision, batch 1, stochastic chain (fine-tuning) | {1e3 * d1:.1f} ms |")
    print(
        f"| decision, batch 1, deterministic (evaluation) | {1e3 * det1:.1f} ms (goal <= 15 ms) |"
    )
    print(f"| decision, batch {n} | {1e3 * dn:.1f} ms |")
    print(f"| env time per decision ({n} envs x {ta} steps) | {1e3 * env_per_decision:.1f} ms |")
    print(f"| decision / env time per decision | {dn / env_per_decision:.2f} (goal <= 0.25) |")


if __name__ == "__main__":
    main()
