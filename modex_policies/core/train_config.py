"""The configuration of the behaviour-cloning training loop (:mod:`modex_policies.core.training`).

Defaults are DP3's / Diffusion Policy's training loop (YanjieZe/3D-Diffusion-Policy
``config/dp3.yaml``; real-stanford/diffusion_policy ``model/diffusion/ema_model.py``), which
MoDex-BC follows; other methods build their own instance (e.g. robomimic's BC-RNN: lr 1e-4,
batch 100, no EMA). Kept free of torch so configs import cheaply.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


@dataclass
class TrainConfig:
    """Behaviour-cloning pre-training (DP3 / Diffusion Policy training loop).

    Attributes:
        steps: optimiser steps.
        batch_size: samples per step (DP3: 128).
        lr: AdamW learning rate (DP3: 1e-4).
        betas: AdamW betas (DP3: 0.95, 0.999).
        weight_decay: AdamW weight decay (DP3: 1e-6).
        warmup_steps: linear warm-up before the cosine decay (DP3: 500).
        lr_schedule: ``cosine`` (warm-up then cosine decay, DP3) or ``constant`` (warm-up then
            a constant LR, robomimic's default: no decay epochs).
        ema_power: EMA warm-up power (DP3 / Diffusion Policy: 0.75).
        ema_inv_gamma: EMA inv_gamma (Diffusion Policy: 1.0).
        ema_max_decay: EMA maximum decay (Diffusion Policy: 0.9999).
        use_ema: evaluate and export the EMA weights (DP3: True).
        grad_clip: max gradient norm, 0 to disable (DP3 does not clip; kept off by default).
        seed: seeds model init, data order and diffusion noise.
        checkpoint_every: steps between resumable checkpoints.
        log_every: steps between CSV log rows.
        num_threads: torch intra-op threads (the machine is shared: 1-2).
    """

    steps: int = 3000
    batch_size: int = 128
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    lr_schedule: str = "cosine"
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_max_decay: float = 0.9999
    use_ema: bool = True
    grad_clip: float = 0.0
    seed: int = 0
    checkpoint_every: int = 500
    log_every: int = 50
    num_threads: int = 2

    def __post_init__(self) -> None:
        self.betas = tuple(float(b) for b in self.betas)
        for name in ("steps", "batch_size", "checkpoint_every", "log_every", "num_threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.warmup_steps < 0:
            raise ValueError(f"TrainConfig.warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.lr_schedule not in ("cosine", "constant"):
            raise ValueError(
                f"TrainConfig.lr_schedule must be 'cosine' or 'constant', got {self.lr_schedule!r}"
            )
        if self.lr <= 0:
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"TrainConfig.betas must be two values in [0, 1), got {self.betas}")
        if not 0.0 < self.ema_max_decay < 1.0:
            raise ValueError(
                f"TrainConfig.ema_max_decay must be in (0, 1), got {self.ema_max_decay}"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
