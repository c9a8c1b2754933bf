"""The behaviour-cloning training loop every method of the zoo can use (method-neutral).

A method plugs in through the registry (:mod:`modex_policies.core.registry`): its policy class
is an ``nn.Module`` built as ``cls(config)`` with

* ``config_class`` (``from_dict``) and ``config.to_json()`` / ``to_dict()``,
* ``fit_normalizer(episodes)``: fits the statistics it keeps as buffers,
* ``training_windows(episodes)``: its samples (:class:`~seqgrasp_env.data.episodes.StepWindows`
  or anything with ``__len__`` and ``batch(indices)``),
* ``compute_loss(batch, generator) -> (loss, metrics)``,
* optionally ``config_for_episodes(config, episodes) -> config`` (classmethod), to adapt data
  dimensions (e.g. the number of cloud points) before the network is built.

The loop is DP3's / Diffusion Policy's: AdamW, linear warm-up then cosine decay, EMA of the
weights. Exact resumption: the batch drawn at step s is a pure function of (seed, s)
(:func:`batch_indices`), the method's noise at step s comes from a generator seeded by (seed, s)
(:func:`step_generator`), and the state file holds model, EMA, optimiser, LR scheduler and the
torch / numpy / python RNG states; a run killed and resumed from its last checkpoint ends with
the same weights as an uninterrupted run with the same seed and threads.

Output folder: ``train_state.pt`` (resumable), ``policy.safetensors`` (EMA weights unless
``use_ema`` is off; what evaluation loads), ``log.csv`` (one row per ``log_every`` steps),
``config.json`` (both configs, for reading).
"""

from __future__ import annotations

import json
import math
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from modex_policies.core.checkpoint import (
    cameras_metadata,
    load_train_state,
    save_policy,
    save_train_state,
)
from modex_policies.core.csvlog import append_row, rewind
from modex_policies.core.ema import EMA
from modex_policies.core.registry import get_method
from modex_policies.core.train_config import TrainConfig
from seqgrasp_env.data.dataset import dataset_cameras
from seqgrasp_env.data.episodes import Episode

STATE_FILE = "train_state.pt"
POLICY_FILE = "policy.safetensors"
LOG_FILE = "log.csv"
LOG_FIELDS = ("step", "loss", "lr", "ema_decay", "samples_per_s", "elapsed_s")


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


def warmup_cosine(step: int, warmup: int, total: int, schedule: str = "cosine") -> float:
    """LR multiplier: linear warm-up over ``warmup`` steps, then cosine to 0 at ``total``
    (diffusers ``get_cosine_schedule_with_warmup``, as DP3 uses), or 1 (``constant``)."""
    if step < warmup:
        return step / max(1, warmup)
    if schedule == "constant":
        return 1.0
    progress = (step - warmup) / max(1, total - warmup)
    return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0))))


# ---- RNG state -------------------------------------------------------------------------------


def capture_rng_state() -> dict[str, Any]:
    """torch / numpy / python global RNG states, in types ``torch.load(weights_only=True)`` reads."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": [
            kind,
            torch.from_numpy(keys.astype(np.int64)),
            int(pos),
            int(has_gauss),
            float(gauss),
        ],
        "python": random.getstate(),
    }


def restore_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))


# ---- trainer ---------------------------------------------------------------------------------


class BCTrainer:
    """BC training loop with periodic, exactly resumable checkpoints, for any registered method.

    Args:
        policy_config: the method's config; ignored on resume (the checkpoint's config is used).
        train_config: the loop; on resume the checkpoint's config is used, except ``steps``.
        episodes: demonstrations.
        out_dir: output folder.
        method: registry name of the method trained (its policy class and checkpoint label);
            on resume the checkpoint's method is used.
        resume: continue from ``out_dir/train_state.pt`` if it exists.
        show_progress: tqdm bar.
    """

    def __init__(
        self,
        policy_config: Any,
        train_config: TrainConfig,
        episodes: list[Episode],
        out_dir: str | Path,
        method: str = "modex-bc",
        resume: bool = False,
        show_progress: bool = True,
    ):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        state = None
        if resume and (self.out_dir / STATE_FILE).exists():
            state = load_train_state(self.out_dir / STATE_FILE)
            method = str(state.get("method", method))
        self.method = get_method(method).name
        policy_cls = get_method(method).load_class()
        if state is not None:
            policy_config = policy_cls.config_class.from_dict(json.loads(state["policy_config"]))
            saved = json.loads(state["train_config"])
            saved["steps"] = train_config.steps
            train_config = TrainConfig(**saved)
        self.cfg = train_config
        torch.set_num_threads(train_config.num_threads)
        adapt = getattr(policy_cls, "config_for_episodes", None)
        if adapt is not None:
            policy_config = adapt(policy_config, episodes)
        self.policy_config = policy_config
        self.show_progress = show_progress

        torch.manual_seed(train_config.seed)  # model initialisation
        self.policy = policy_cls(policy_config)
        self.windows = self.policy.training_windows(episodes)
        self.policy.fit_normalizer(episodes)
        # The sensor of the training clouds travels with the checkpoint (evaluated on the same).
        # Methods that train on other records (SeqDiffuser's grasp set) see no env cloud.
        self.sensor_metadata = cameras_metadata(
            dataset_cameras(episodes) if isinstance(episodes, list) else None
        )
        self.ema = (
            EMA(
                self.policy,
                train_config.ema_power,
                train_config.ema_inv_gamma,
                train_config.ema_max_decay,
            )
            if train_config.use_ema
            else None
        )
        self.optimizer = torch.optim.AdamW(
            self.policy.parameters(),
            lr=train_config.lr,
            betas=train_config.betas,
            weight_decay=train_config.weight_decay,
        )
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer,
            lambda s: warmup_cosine(
                s, train_config.warmup_steps, train_config.steps, train_config.lr_schedule
            ),
        )
        self.step = 0
        self._elapsed_before = 0.0  # wall seconds of earlier segments of a resumed run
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
        rows = self._truncate_log(self.step)
        # elapsed_s counts the whole run: a resumed segment continues from the checkpoint's row
        # (the time spent after that checkpoint, before the kill, is not counted).
        self._elapsed_before = float(rows[-1]["elapsed_s"]) if rows else 0.0

    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "method": self.method,
            "policy_config": self.policy_config.to_json(),
            "train_config": json.dumps(self.cfg.to_dict()),
            "model": self.policy.state_dict(),
            "ema": self.ema.state_dict() if self.ema is not None else None,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": capture_rng_state(),
        }

    @property
    def export_policy(self) -> torch.nn.Module:
        """The weights evaluation uses: EMA if enabled (DP3), else the trained ones."""
        return self.ema.model if self.ema is not None else self.policy

    def save_checkpoint(self) -> None:
        save_train_state(self.state_dict(), self.out_dir / STATE_FILE)
        save_policy(
            self.export_policy,
            self.out_dir / POLICY_FILE,
            method=self.method,
            extra_metadata={"train_step": str(self.step), **self.sensor_metadata},
        )

    def _write_config(self) -> None:
        text = json.dumps(
            {"policy": self.policy_config.to_dict(), "train": self.cfg.to_dict()}, indent=2
        )
        (self.out_dir / "config.json").write_text(text + "\n")

    # ---- log -------------------------------------------------------------------------------

    def _truncate_log(self, step: int) -> list[dict[str, str]]:
        """Drop rows logged after the checkpoint we resume from (they will be logged again);
        returns the rows kept."""
        return rewind(self.out_dir / LOG_FILE, LOG_FIELDS, "step", step)

    def _log(self, row: dict[str, Any]) -> None:
        append_row(self.out_dir / LOG_FILE, LOG_FIELDS, row)

    # ---- loop ------------------------------------------------------------------------------

    def train_step(self) -> dict[str, float]:
        """One optimiser step on the batch of (seed, step)."""
        idx = batch_indices(self.cfg.seed, self.step, self.cfg.batch_size, len(self.windows))
        batch = self.windows.batch(idx)
        self.policy.train()
        loss, metrics = self.policy.compute_loss(
            batch, generator=step_generator(self.cfg.seed, self.step)
        )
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
        bar = tqdm(
            total=self.cfg.steps,
            initial=self.step,
            desc="bc",
            unit="step",
            disable=not self.show_progress,
            dynamic_ncols=True,
        )
        while self.step < end:
            metrics = self.train_step()
            losses.append(metrics["loss"])
            window_n += 1
            bar.update(1)
            if self.step % self.cfg.log_every == 0 or self.step == self.cfg.steps:
                now = time.perf_counter()
                row = {
                    "step": self.step,
                    "loss": np.mean(losses[-window_n:]),
                    "lr": metrics["lr"],
                    "ema_decay": metrics["ema_decay"],
                    "samples_per_s": window_n * self.cfg.batch_size / max(now - window_t, 1e-9),
                    "elapsed_s": self._elapsed_before + now - t0,
                }
                self._log(row)
                bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.1e}")
                window_t, window_n = now, 0
            if self.step % self.cfg.checkpoint_every == 0 or self.step == self.cfg.steps:
                self.save_checkpoint()
        bar.close()
        return {"loss": float(np.mean(losses)) if losses else float("nan"), "step": self.step}
