"""MoDex policy speed: ms per action chunk (batch 1, and per env at batch 16), training samples/s.

Usage::

    python benchmarks/policy_speed.py [--profile cpu] [--threads 2] [--repeats 30]

Goal (issue 4): <= 15 ms per chunk at batch 1 with the CPU profile. A chunk is the full
10-step DDIM chain plus the observation encoders, through ``predict_chunk`` (what ``act``
calls once every T_a steps).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from modex_policies.modex.config import get_profile
from modex_policies.modex.policy import ModexPolicy
from seqgrasp_env.data.episodes import StepWindows, synthetic_episodes


def time_call(fn, repeats: int, warmup: int = 3) -> float:
    """Median seconds of ``fn()``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--profile", default="cpu")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--train-steps", type=int, default=10)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    prof = get_profile(args.profile)
    cfg = prof.policy
    episodes = synthetic_episodes(n_episodes=4, length=40, n_points=cfg.n_points)
    windows = StepWindows(episodes, cfg.n_obs_steps, cfg.horizon)
    torch.manual_seed(0)
    policy = ModexPolicy(cfg)
    policy.fit_normalizer(episodes)
    policy.eval()
    n_params = sum(q.numel() for q in policy.parameters())

    rows = []
    for b in (1, 16):
        obs = windows.batch(np.arange(b))["obs"]
        sec = time_call(lambda: policy.predict_chunk(obs), args.repeats)
        rows.append(
            (
                f"predict_chunk, batch {b}",
                f"{1e3 * sec:.2f} ms/chunk",
                f"{1e3 * sec / b:.2f} ms/env",
            )
        )

    batch_size = prof.train.batch_size
    policy.train()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)

    def train_step():
        batch = windows.batch(np.random.randint(0, len(windows), batch_size))
        loss, _ = policy.compute_loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    sec = time_call(train_step, args.train_steps, warmup=2)
    rows.append(
        (
            f"train step, batch {batch_size}",
            f"{1e3 * sec:.0f} ms/step",
            f"{batch_size / sec:.0f} samples/s",
        )
    )

    print(
        f"profile {args.profile}: down_dims {cfg.down_dims}, {n_params / 1e6:.2f} M params, "
        f"M = {cfg.n_points}, T_p = {cfg.horizon}, DDIM {cfg.num_inference_steps} steps, "
        f"{args.threads} torch threads"
    )
    print("| what | time | rate |\n|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")


if __name__ == "__main__":
    main()
