"""The PPO baseline's features extractor: a DP3-style PointNet on the cloud, concatenated with
qpos (already normalised by ``VecNormalize``), f_i and h_{i-1}.

Shape glossary: B batch, M points, F features (pointnet_out + 23 + 4 + 8).
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from modex_policies.modex.networks import PointNetEncoder


class PointCloudFeatures(BaseFeaturesExtractor):
    """SB3 features extractor for SeqGrasp's ``Dict`` observation."""

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        pointnet_hidden: tuple[int, ...] = (64, 128),
        pointnet_out: int = 64,
    ):
        flat = sum(int(observation_space[k].shape[0]) for k in ("qpos", "opposition", "history"))
        super().__init__(observation_space, features_dim=pointnet_out + flat)
        self.point_encoder = PointNetEncoder(tuple(pointnet_hidden), pointnet_out)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """obs: point_cloud (B, M, 3), qpos (B, 23), opposition (B, 4), history (B, 8) -> (B, F)."""
        return torch.cat(
            [
                self.point_encoder(obs["point_cloud"]),
                obs["qpos"],
                obs["opposition"],
                obs["history"],
            ],
            dim=-1,
        )
