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
(:func:`step_generator`), and the state (the trainer base,
:class:`~modex_policies.core.workspace.Workspace`) holds model, EMA, optimiser, LR scheduler
and the torch / numpy / python RNG states; a run killed and resumed from its last checkpoint
ends with the same weights as an uninterrupted run with the same seed and threads.

Output folder: ``train_state.safetensors`` (resumable; safetensors + JSON, never unpickled; a
``train_state.pt`` of the earlier torch format still resumes and is replaced at the next
checkpoint), ``policy.safetensors`` (EMA weights unless ``use_ema`` is off; what evaluation
loads), ``log.csv`` and ``tb/`` (one row per ``log_every`` steps), ``config.json`` (both
configs, for reading).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from modex_policies.core.checkpoint import cameras_metadata, save_policy
from modex_policies.core.ema import EMA
from modex_policies.core.registry import get_method
from modex_policies.core.train_config import TrainConfig
from modex_policies.core.workspace import Workspace
from seqgrasp_env.data.dataset import dataset_cameras
from seqgrasp_env.data.episodes import Episode

STATE_FILE = "train_state.safetensors"
#: The torch-format state this trainer wrote before (still resumed: read with weights_only).
LEGACY_STATE_FILE = "train_state.pt"
POLICY_FILE = "policy.safetensors"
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


def saved_configs(policy_cls: type, state: dict[str, Any], steps: int) -> tuple[Any, TrainConfig]:
    """The policy and loop configs a BC state was saved with, ``steps`` the new target."""
    extra = state["extra"]
    policy_config = policy_cls.config_class.from_dict(json.loads(extra["policy_config"]))
    saved = json.loads(extra["train_config"])
    saved["steps"] = steps
    return policy_config, TrainConfig(**saved)


# ---- trainer ---------------------------------------------------------------------------------


class BCTrainer(Workspace):
    """BC training loop with periodic, exactly resumable checkpoints, for any registered method.

    Args:
        policy_config: the method's config; ignored on resume (the checkpoint's config is used).
        train_config: the loop; on resume the checkpoint's config is used, except ``steps``.
        episodes: demonstrations.
        out_dir: output folder (a fresh run into a folder holding a run is refused).
        method: registry name of the method trained (its policy class and checkpoint label);
            on resume the checkpoint's method is used.
        resume: continue from the state in ``out_dir`` if it has one.
        show_progress: tqdm bar.
        overwrite: delete the run already in ``out_dir`` (its state, log, policy) first.
    """

    STATE_FILE = STATE_FILE
    LEGACY_STATE_FILE = LEGACY_STATE_FILE
    LOG_FIELDS = LOG_FIELDS
    LOG_KEY = "step"
    TB_PREFIX = "bc"

    def __init__(
        self,
        policy_config: Any,
        train_config: TrainConfig,
        episodes: list[Episode],
        out_dir: str | Path,
        method: str = "modex-bc",
        resume: bool = False,
        show_progress: bool = True,
        overwrite: bool = False,
    ):
        self.out_dir = Path(out_dir)
        state = self.read_state(self.out_dir) if self.claim(out_dir, resume, overwrite) else None
        if state is not None:
            method = str(state["extra"]["method"])
        self.method = get_method(method).name
        policy_cls = get_method(method).load_class()
        if state is not None:
            policy_config, train_config = saved_configs(policy_cls, state, train_config.steps)
        self.cfg = train_config
        torch.set_num_threads(train_config.num_threads)
        adapt = getattr(policy_cls, "config_for_episodes", None)
        if adapt is not None:
            policy_config = adapt(policy_config, episodes)
        self.policy_config = policy_config
        self.show_progress = show_progress
        self._build(policy_cls, episodes)
        self.step = 0
        self._elapsed_before = 0.0  # wall seconds of earlier segments of a resumed run
        if state is not None:
            self.load_state_dict(state)
        self.write_config({"policy": self.policy_config.to_dict(), "train": self.cfg.to_dict()})

    def _build(self, policy_cls: type, episodes: list[Episode]) -> None:
        """Policy (seeded), samples, normaliser, EMA, optimiser and LR schedule."""
        cfg = self.cfg
        torch.manual_seed(cfg.seed)  # model initialisation
        self.policy = policy_cls(self.policy_config)
        self.windows = self.policy.training_windows(episodes)
        self.policy.fit_normalizer(episodes)
        # The sensor of the training clouds travels with the checkpoint (evaluated on the same).
        # Methods that train on other records (SeqDiffuser's grasp set) see no env cloud.
        self.sensor_metadata = cameras_metadata(
            dataset_cameras(episodes) if isinstance(episodes, list) else None
        )
        self.ema = (
            EMA(self.policy, cfg.ema_power, cfg.ema_inv_gamma, cfg.ema_max_decay)
            if cfg.use_ema
            else None
        )
        self.optimizer = torch.optim.AdamW(
            self.policy.parameters(), lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay
        )
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer,
            lambda s: warmup_cosine(s, cfg.warmup_steps, cfg.steps, cfg.lr_schedule),
        )

    # ---- state ---------------------------------------------------------------------------

    def extra_state(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "method": self.method,
            "policy_config": self.policy_config.to_json(),
            "train_config": json.dumps(self.cfg.to_dict()),
        }

    def load_extra_state(self, extra: dict[str, Any]) -> None:
        self.step = int(extra["step"])
        rows = self.rewind_log(self.step)
        # elapsed_s counts the whole run: a resumed segment continues from the checkpoint's row
        # (the time spent after that checkpoint, before the kill, is not counted).
        self._elapsed_before = float(rows[-1]["elapsed_s"]) if rows else 0.0

    @classmethod
    def convert_legacy(cls, old: dict[str, Any]) -> dict[str, Any]:
        """A ``train_state.pt`` of the torch format (model / ema / optimizer / scheduler keys)
        in this format's layout; its tensors and values unchanged."""
        attributes = {"policy": old["model"], "optimizer": old["optimizer"]}
        if old.get("ema") is not None:
            attributes["ema"] = old["ema"]
        attributes["scheduler"] = old["scheduler"]
        extra = {k: old[k] for k in ("step", "method", "policy_config", "train_config")}
        return {
            "trainer": cls.__name__,
            "attributes": attributes,
            "extra": extra,
            "rng": old["rng"],
        }

    @property
    def export_policy(self) -> torch.nn.Module:
        """The weights evaluation uses: EMA if enabled (DP3), else the trained ones."""
        return self.ema.model if self.ema is not None else self.policy

    def save_checkpoint(self) -> None:
        # The policy first, the state last: the state is the resume point, so a kill between
        # the two resumes from the previous state and writes this policy again.
        save_policy(
            self.export_policy,
            self.out_dir / POLICY_FILE,
            method=self.method,
            extra_metadata={"train_step": str(self.step), **self.sensor_metadata},
        )
        self.save_state()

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
        bar = tqdm(
            total=self.cfg.steps,
            initial=self.step,
            desc="bc",
            unit="step",
            disable=not self.show_progress,
            dynamic_ncols=True,
        )
        self.open_log(self.step)
        try:
            self._loop(end, losses, bar)
        finally:
            bar.close()
            self.close_log()
        return {"loss": float(np.mean(losses)) if losses else float("nan"), "step": self.step}

    def _loop(self, end: int, losses: list[float], bar: tqdm) -> None:
        t0, window_t, window_n = time.perf_counter(), time.perf_counter(), 0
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
                self.log(row)
                bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.1e}")
                window_t, window_n = now, 0
            if self.step % self.cfg.checkpoint_every == 0 or self.step == self.cfg.steps:
                self.save_checkpoint()
