"""Min/max normaliser to [-1, 1] for actions and qpos, stored as torch buffers in the policy.

Keeping the statistics as buffers means they travel with ``state_dict`` (and so with every
checkpoint and the EMA copy), and rollouts hand the policy raw observations (the normaliser
lives inside the policy, as in LeRobot's ``PreTrainedPolicy``).
Point clouds are not normalised: they stay in metres in the world frame, as DP3 feeds its
cropped clouds; the table-top workspace is ~0.5 m across, already O(1), and keeping absolute
coordinates preserves where the object is relative to the hand. OS and history vectors are
binary/sentinel values in [-1, 1] already.

Shape glossary:
    D   feature dimension of the normalised quantity (22 actions, 23 qpos)
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch
from torch import nn

#: Dimensions whose data range is below this are treated as constant: they map to 0.
RANGE_EPS = 1e-4


class MinMaxNormalizer(nn.Module):
    """``x_n = (x - centre) / half_range`` so the fitted data span [-1, 1].

    Args:
        dim: D.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("centre", torch.zeros(dim))
        self.register_buffer("half_range", torch.ones(dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def fit(self, data: np.ndarray | torch.Tensor) -> None:
        """Fit min/max on (N, D) samples."""
        x = torch.as_tensor(np.asarray(data, dtype=np.float32)).reshape(-1, self.centre.shape[0])
        if x.shape[0] == 0:
            raise ValueError("cannot fit a normaliser on zero samples")
        if not torch.isfinite(x).all():
            raise ValueError("cannot fit a normaliser on NaN/inf data")
        lo, hi = x.min(dim=0).values, x.max(dim=0).values
        half = (hi - lo) / 2
        # A constant dimension (e.g. a fixed wrist orientation) would divide by ~0; map it to 0.
        half = torch.where(half < RANGE_EPS, torch.ones_like(half), half)
        self.centre.copy_((hi + lo) / 2)
        self.half_range.copy_(half)
        self.fitted.fill_(True)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.centre) / self.half_range

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.half_range + self.centre


class ActionQposNormalized:
    """Mixin for policies that keep ``action_normalizer`` and ``qpos_normalizer``
    (:class:`MinMaxNormalizer`, dims 22 and 23): fitting both on a dataset and the not-fitted
    check every method runs before acting (MoDex-BC, BC-RNN)."""

    action_normalizer: MinMaxNormalizer
    qpos_normalizer: MinMaxNormalizer

    def fit_normalizer(self, episodes: Iterable) -> None:
        """Fit the action and qpos min/max on a dataset (``Episode`` objects)."""
        episodes = list(episodes)
        self.action_normalizer.fit(np.concatenate([e.actions for e in episodes]))
        self.qpos_normalizer.fit(np.concatenate([e.observations["qpos"] for e in episodes]))

    def _check_fitted(self) -> None:
        if not (bool(self.action_normalizer.fitted) and bool(self.qpos_normalizer.fitted)):
            raise RuntimeError(
                "the policy's normaliser is not fitted: call fit_normalizer(episodes) "
                "or load a trained checkpoint"
            )
