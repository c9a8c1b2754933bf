"""MoDex policy speed: ms per action chunk (batch 1, and per env at batch 16), training samples/s.

Usage::

    python -m benchmarks.speed.policy_speed [--profile cpu] [--threads 2] [--repeats 30]

Goal: <= 15 ms per chunk at batch 1 with the CPU profile. A chunk is the full
10-step DDIM chain plus the observation encoders, through ``predict_chunk`` (what ``act``
calls once every T_a steps).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch
import tyro

from modex_policies.modex.config import get_profile
from modex_policies.modex.policy import ModexPolicy
from seqgrasp_env.data.episodes import StepWindows, synthetic_episodes


@dataclasses.dataclass(frozen=True)
class Config:
    """MoDex policy speed: action chunks and training steps."""

    profile: str = "cpu"
    """MoDex profile whose policy config is timed."""
    threads: int = 2
    """Torch threads."""
    repeats: int = 30
    """Timed calls per chunk measurement (the median is printed)."""
    train_steps: int = 10
    """Timed training steps (the median is printed)."""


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


def chunk_rows(policy: ModexPolicy, windows: StepWindows, repeats: int) -> list[tuple[str, ...]]:
    """Table rows of ``predict_chunk`` at batch 1 and 16 (ms per chunk and per env)."""
    rows = []
    for b in (1, 16):
        obs = windows.batch(np.arange(b))["obs"]
        sec = time_call(lambda obs=obs: policy.predict_chunk(obs), repeats)
        rows.append(
            (
                f"predict_chunk, batch {b}",
                f"{1e3 * sec:.2f} ms/chunk",
                f"{1e3 * sec / b:.2f} ms/env",
            )
        )
    return rows


def train_row(
    policy: ModexPolicy, windows: StepWindows, batch_size: int, steps: int
) -> tuple[str, ...]:
    """Table row of one AdamW training step at ``batch_size`` (ms per step, samples/s)."""
    policy.train()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)

    def train_step():
        batch = windows.batch(np.random.randint(0, len(windows), batch_size))
        loss, _ = policy.compute_loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    sec = time_call(train_step, steps, warmup=2)
    return (
        f"train step, batch {batch_size}",
        f"{1e3 * sec:.0f} ms/step",
        f"{batch_size / sec:.0f} samples/s",
    )


def main(argv: list[str] | None = None) -> None:
    args = tyro.cli(Config, args=argv)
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
    rows = chunk_rows(policy, windows, args.repeats)
    rows.append(train_row(policy, windows, prof.train.batch_size, args.train_steps))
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
