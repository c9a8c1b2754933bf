"""Exponential moving average of the policy weights (Diffusion Policy / DP3 ``EMAModel``).

decay(step) = 1 - (1 + step / inv_gamma) ** -power, clipped to [0, max_decay]; with
power 0.75 (DP3) the average warms up over the first few thousand steps. Buffers (the
normaliser statistics) are copied, not averaged.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


def ema_decay(
    step: int, power: float = 0.75, inv_gamma: float = 1.0, max_decay: float = 0.9999
) -> float:
    """Decay used at EMA update number ``step`` (0-based, as Diffusion Policy counts)."""
    step = max(0, step - 1)
    if step <= 0:
        return 0.0
    value = 1.0 - (1.0 + step / inv_gamma) ** -power
    return max(0.0, min(value, max_decay))


class EMA:
    """Holds the averaged copy of a model.

    Args:
        model: the trained model; the average starts as a copy of it.
        power, inv_gamma, max_decay: see :func:`ema_decay`.
    """

    def __init__(
        self,
        model: nn.Module,
        power: float = 0.75,
        inv_gamma: float = 1.0,
        max_decay: float = 0.9999,
    ):
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.inv_gamma, self.max_decay = power, inv_gamma, max_decay
        self.step = 0
        self.decay = 0.0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.decay = ema_decay(self.step, self.power, self.inv_gamma, self.max_decay)
        for avg, new in zip(self.model.parameters(), model.parameters()):
            avg.mul_(self.decay).add_(new.detach(), alpha=1.0 - self.decay)
        for avg, new in zip(self.model.buffers(), model.buffers()):
            avg.copy_(new)
        self.step += 1

    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "step": self.step, "decay": self.decay}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.step = int(state["step"])
        self.decay = float(state["decay"])
