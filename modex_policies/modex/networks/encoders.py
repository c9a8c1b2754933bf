"""Observation encoders of MoDex: the DP3 point encoder and the qpos/history context encoder.

Shape glossary:
    B   batch (times T_o where observation steps are folded into the batch)
    M   points per cloud
    Dq  qpos dimension (23)
    Dh  grasp-history dimension (8)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class PointNetEncoder(nn.Module):
    """DP3's ``PointNetEncoderXYZ``: per-point MLP with LayerNorm, max-pool, projection, LayerNorm.

    Defaults (3-64-128-256, projection 64) are DP3's ``pointnet_extractor.py`` values.

    Args:
        hidden: per-point widths (DP3: 64, 128, 256).
        out_dim: feature size (DP3: 64).
    """

    def __init__(self, hidden: Sequence[int] = (64, 128, 256), out_dim: int = 64):
        super().__init__()
        layers: list[nn.Module] = []
        width = 3
        for h in hidden:
            layers += [nn.Linear(width, h), nn.LayerNorm(h), nn.ReLU()]
            width = h
        self.point_mlp = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(width, out_dim), nn.LayerNorm(out_dim))
        self.out_dim = out_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """(B, M, 3) -> (B, out_dim). Max-pool makes the feature order-invariant and M-agnostic."""
        per_point = self.point_mlp(points)
        return self.projection(per_point.max(dim=1).values)


class ContextEncoder(nn.Module):
    """MLP over the robot state and the grasp history (DP3's state MLP, widened by h_{i-1}).

    The history enters raw: OS indicator bits and the -1 sentinel of empty slots
    (paper Sec. "Grasp History Context"), so "no earlier grasp" is distinct from "no finger".

    Args:
        qpos_dim: Dq (23).
        history_dim: Dh (8), or 0 for the "w/o grasp history" ablation.
        hidden: hidden widths (DP3: 64).
        out_dim: feature size (DP3: 64).
    """

    def __init__(
        self, qpos_dim: int, history_dim: int, hidden: Sequence[int] = (64,), out_dim: int = 64
    ):
        super().__init__()
        self.history_dim = history_dim
        layers: list[nn.Module] = []
        width = qpos_dim + history_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, out_dim))
        self.mlp = nn.Sequential(*layers)
        self.out_dim = out_dim

    def forward(self, qpos: torch.Tensor, history: torch.Tensor | None) -> torch.Tensor:
        """qpos (B, Dq) normalised, history (B, Dh) or None -> (B, out_dim)."""
        x = qpos if self.history_dim == 0 else torch.cat([qpos, history], dim=-1)
        return self.mlp(x)
