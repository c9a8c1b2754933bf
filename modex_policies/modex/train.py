"""Behaviour-cloning pre-training of MoDex-BC (trainer layer, STYLE.md 6).

Usage::

    python -m modex_policies.train --profile cpu --synthetic --steps 2000 --out runs/bc_cpu
    python -m modex_policies.train --profile cpu --dataset seqgrasp/expert-v0 --out runs/bc
    python -m modex_policies.train --out runs/bc --resume        # after a crash or SIGKILL

The loop is DP3's: AdamW, linear warm-up then cosine decay, EMA of the weights (power 0.75),
epsilon-prediction DDPM loss. Exact resumption: the batch drawn at step s is a pure function of
(seed, s) (:func:`batch_indices`), the diffusion noise of step s comes from a generator seeded
by (seed, s) (:func:`step_generator`), and the checkpoint holds model, EMA, optimiser, LR
scheduler and the torch / numpy / python RNG states; so a run killed and resumed from its last
checkpoint ends with the same weights as an uninterrupted run with the same seed and threads.

Output folder: ``train_state.pt`` (resumable), ``policy.safetensors`` (EMA weights unless
``use_ema`` is off; what evaluation loads), ``log.csv`` (one row per ``log_every`` steps),
``config.json`` (both configs, for reading).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from modex_policies.core.checkpoint import load_train_state, save_policy, save_train_state
from modex_policies.modex.config import PROFILES, ModexConfig, TrainConfig, get_profile
from modex_policies.core.ema import EMA
from modex_policies.modex.policy import ModexPolicy
from seqgrasp_env.data.episodes import Episode, StepWindows, synthetic_episodes

STATE_FILE = "train_state.pt"
POLICY_FILE = "policy.safetensors"
LOG_FILE = "log.csv"
LOG_FIELDS = ("step", "loss", "lr", "ema_decay", "samples_per_s", "elapsed_s")


# ---- data ----------------------------------------------------------------------------------------


def load_training_episodes(dataset: str | None, synthetic: bool, seed: int = 0) -> list[Episode]:
    """The demonstrations to train on: synthetic ones, or a Minari dataset (path or id).

    Raises:
        ValueError: neither or both sources given.
        RuntimeError: ``seqgrasp_env.data.dataset.load_episodes`` is not available yet.
    """
    if synthetic == (dataset is not None):
        raise ValueError("give exactly one of --synthetic or --dataset PATH_OR_ID")
    if synthetic:
        return synthetic_episodes(n_episodes=8, length=40, n_points=64, seed=seed)
    try:
        from seqgrasp_env.data.dataset import load_episodes  # added by the env side; import lazily
    except ImportError as e:
        raise RuntimeError(
            "cannot load a real dataset: seqgrasp_env.data.dataset.load_episodes(path_or_dataset_id) "
            f"is not available ({e}); use --synthetic until the dataset loader exists") from None
    episodes = load_episodes(dataset)
    if not episodes:
        raise ValueError(f"dataset {dataset!r} holds no episodes")
    return episodes


def batch_indices(seed: int, step: int, batch_size: int, n: int) -> np.ndarray:
    """Sample indices of training step ``step``: a pure function of (seed, step).

    Samples are drawn without replacement in epochs: sample position p = step * batch + j lies
    in epoch p // n, whose order is a permutation seeded by (seed, epoch).
    """
    pos = step * batch_size + np.arange(batch_size, dtype=np.int64)
    epochs, offsets = np.divmod(pos, n)
    out = np.empty(batch_size, dtype=np.int64)
    for epoch in np.unique(epochs):
        perm = np.random.default_rng([seed, int(epoch)]).permutation(n)
        mask = epochs == epoch
        out[mask] = perm[offsets[mask]]
    return out


def step_generator(seed: int, step: int) -> torch.Generator:
    """Generator for step ``step``'s diffusion timesteps and noise."""
    state = np.random.SeedSequence([seed, step, 0x5EED]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def warmup_cosine(step: int, warmup: int, total: int) -> float:
    """LR multiplier: linear warm-up over ``warmup`` steps, then cosine to 0 at ``total``
    (diffusers ``get_cosine_schedule_with_warmup``, as DP3 uses)."""
    if step < warmup:
        return step / max(1, warmup)
    progress = (step - warmup) / max(1, total - warmup)
    return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0))))


# ---- RNG state -------------------------------------------------------------------------------


def capture_rng_state() -> dict[str, Any]:
    """torch / numpy / python global RNG states, in types ``torch.load(weights_only=True)`` reads."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    return {"torch": torch.get_rng_state(),
            "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss),
                      float(gauss)],
            "python": random.getstate()}


def restore_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))


# ---- trainer ---------------------------------------------------------------------------------


class Trainer:
    """BC pre-training loop with periodic, exactly resumable checkpoints.

    Args:
        policy_config: the network; ignored on resume (the checkpoint's config is used).
        train_config: the loop; on resume the checkpoint's config is used, except ``steps``.
        episodes: demonstrations.
        out_dir: output folder.
        resume: continue from ``out_dir/train_state.pt`` if it exists.
        show_progress: tqdm bar.
    """

    def __init__(self, policy_config: ModexConfig, train_config: TrainConfig,
                 episodes: list[Episode], out_dir: str | Path, resume: bool = False,
                 show_progress: bool = True):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        state = None
        if resume and (self.out_dir / STATE_FILE).exists():
            state = load_train_state(self.out_dir / STATE_FILE)
            policy_config = ModexConfig.from_dict(json.loads(state["policy_config"]))
            saved = json.loads(state["train_config"])
            saved["steps"] = train_config.steps
            train_config = TrainConfig(**saved)
        self.cfg = train_config
        torch.set_num_threads(train_config.num_threads)
        n_points = episodes[0].observations["point_cloud"].shape[1]
        if n_points != policy_config.n_points:
            policy_config = dataclasses.replace(policy_config, n_points=n_points)
        self.policy_config = policy_config
        self.windows = StepWindows(episodes, policy_config.n_obs_steps, policy_config.horizon)
        self.show_progress = show_progress

        torch.manual_seed(train_config.seed)  # model initialisation
        self.policy = ModexPolicy(policy_config)
        self.policy.fit_normalizer(episodes)
        self.ema = EMA(self.policy, train_config.ema_power, train_config.ema_inv_gamma,
                       train_config.ema_max_decay) if train_config.use_ema else None
        self.optimizer = torch.optim.AdamW(self.policy.parameters(), lr=train_config.lr,
                                           betas=train_config.betas,
                                           weight_decay=train_config.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer,
            lambda s: warmup_cosine(s, train_config.warmup_steps, train_config.steps))
        self.step = 0
        if state is not None:
            self._restore(state)
        self._write_config()

    # ---- state ---------------------------------------------------------------------------

    def _restore(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["model"])
        if self.ema is not None:
            self.ema.load_state_dict(state["ema"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        restore_rng_state(state["rng"])
        self.step = int(state["step"])
        self._truncate_log(self.step)

    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "policy_config": self.policy_config.to_json(),
            "train_config": json.dumps(self.cfg.to_dict()),
            "model": self.policy.state_dict(),
            "ema": self.ema.state_dict() if self.ema is not None else None,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": capture_rng_state(),
        }

    @property
    def export_policy(self) -> ModexPolicy:
        """The weights evaluation uses: EMA if enabled (DP3), else the trained ones."""
        return self.ema.model if self.ema is not None else self.policy

    def save_checkpoint(self) -> None:
        save_train_state(self.state_dict(), self.out_dir / STATE_FILE)
        save_policy(self.export_policy, self.out_dir / POLICY_FILE, {"train_step": str(self.step)})

    def _write_config(self) -> None:
        text = json.dumps({"policy": self.policy_config.to_dict(), "train": self.cfg.to_dict()},
                          indent=2)
        (self.out_dir / "config.json").write_text(text + "\n")

    # ---- log -------------------------------------------------------------------------------

    def _truncate_log(self, step: int) -> None:
        """Drop rows logged after the checkpoint we resume from (they will be logged again)."""
        path = self.out_dir / LOG_FILE
        if not path.exists():
            return
        with path.open() as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, LOG_FIELDS)
            writer.writeheader()
            writer.writerows(rows)

    def _log(self, row: dict[str, Any]) -> None:
        path = self.out_dir / LOG_FILE
        new = not path.exists()
        with path.open("a", newline="") as f:
            writer = csv.DictWriter(f, LOG_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)

    # ---- loop ------------------------------------------------------------------------------

    def train_step(self) -> dict[str, float]:
        """One optimiser step on the batch of (seed, step)."""
        idx = batch_indices(self.cfg.seed, self.step, self.cfg.batch_size, len(self.windows))
        batch = self.windows.batch(idx)
        self.policy.train()
        loss, metrics = self.policy.compute_loss(batch, generator=step_generator(self.cfg.seed, self.step))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        if self.ema is not None:
            self.ema.update(self.policy)
        self.step += 1
        metrics["lr"] = self.optimizer.param_groups[0]["lr"]
        metrics["ema_decay"] = self.ema.decay if self.ema is not None else 0.0
        return metrics

    def run(self, stop_at: int | None = None) -> dict[str, float]:
        """Train until ``cfg.steps`` (or ``stop_at``, for tests that simulate a crash).

        Returns:
            mean loss over the steps run, under ``"loss"`` (NaN if none ran), and ``"step"``.
        """
        end = self.cfg.steps if stop_at is None else min(stop_at, self.cfg.steps)
        losses: list[float] = []
        t0, window_t, window_n = time.perf_counter(), time.perf_counter(), 0
        bar = tqdm(total=self.cfg.steps, initial=self.step, desc="bc", unit="step",
                   disable=not self.show_progress, dynamic_ncols=True)
        while self.step < end:
            metrics = self.train_step()
            losses.append(metrics["loss"])
            window_n += 1
            bar.update(1)
            if self.step % self.cfg.log_every == 0 or self.step == self.cfg.steps:
                now = time.perf_counter()
                row = {"step": self.step, "loss": np.mean(losses[-window_n:]), "lr": metrics["lr"],
                       "ema_decay": metrics["ema_decay"],
                       "samples_per_s": window_n * self.cfg.batch_size / max(now - window_t, 1e-9),
                       "elapsed_s": now - t0}
                self._log(row)
                bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.1e}")
                window_t, window_n = now, 0
            if self.step % self.cfg.checkpoint_every == 0 or self.step == self.cfg.steps:
                self.save_checkpoint()
        bar.close()
        return {"loss": float(np.mean(losses)) if losses else float("nan"), "step": self.step}


# ---- CLI -----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m modex_policies.train", description=__doc__.split("\n")[0])
    p.add_argument("--profile", choices=sorted(PROFILES), default="cpu",
                   help="config profile: paper (DP3 sizes), cpu (trains here), test (unit tests)")
    p.add_argument("--steps", type=int, help="optimiser steps (profile default if omitted)")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", help="Minari dataset path or id (seqgrasp_env.data.dataset)")
    src.add_argument("--synthetic", action="store_true", help="train on synthetic_episodes()")
    p.add_argument("--resume", action="store_true", help="continue from OUT/train_state.pt")
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--log-every", type=int)
    p.add_argument("--num-threads", type=int)
    p.add_argument("--no-os-conditioning", action="store_true", help="ablation: no f_i in the chunk")
    p.add_argument("--no-history", action="store_true", help="ablation: no grasp-history context")
    p.add_argument("--prediction-type", choices=["epsilon", "sample"],
                   help="what the network predicts (profile default if omitted)")
    p.add_argument("--no-progress", action="store_true")
    return p


def configs_from_args(args: argparse.Namespace) -> tuple[ModexConfig, TrainConfig]:
    profile = get_profile(args.profile)
    policy = dataclasses.replace(profile.policy, use_os_conditioning=not args.no_os_conditioning,
                                 use_history=not args.no_history)
    if getattr(args, "prediction_type", None):
        policy = dataclasses.replace(policy, prediction_type=args.prediction_type)
    overrides = {"steps": args.steps, "batch_size": args.batch_size, "seed": args.seed,
                 "checkpoint_every": args.checkpoint_every, "log_every": args.log_every,
                 "num_threads": args.num_threads}
    train = dataclasses.replace(profile.train, **{k: v for k, v in overrides.items() if v is not None})
    return policy, train


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        policy_cfg, train_cfg = configs_from_args(args)
        episodes = load_training_episodes(args.dataset, args.synthetic, seed=args.seed)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    state_path = args.out / STATE_FILE
    if args.resume and args.steps is None and state_path.exists():
        # Resuming without --steps continues to the step count the run was started with.
        saved = json.loads(load_train_state(state_path)["train_config"])
        train_cfg = dataclasses.replace(train_cfg, steps=int(saved["steps"]))
    trainer = Trainer(policy_cfg, train_cfg, episodes, args.out, resume=args.resume,
                      show_progress=not args.no_progress)
    if trainer.step >= trainer.cfg.steps:
        print(f"already trained to step {trainer.step} (>= --steps {trainer.cfg.steps})")
        return 0
    result = trainer.run()
    print(f"trained to step {result['step']}: mean loss {result['loss']:.4f}; "
          f"policy in {args.out / POLICY_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
