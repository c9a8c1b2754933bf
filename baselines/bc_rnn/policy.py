"""BC-RNN: an LSTM over per-step observation features with robomimic's action heads
(``robomimic/models/policy_nets.py``): ``RNNActorNetwork`` (deterministic, tanh-squashed, L2
loss; robomimic's setting for machine-generated data, the ``cpu`` / ``paper`` profiles) or
``RNNGMMActorNetwork`` (``BC_RNN_GMM``, robomimic's setting for human data).

Per step t the encoder maps (point cloud, qpos, f_i, h_{i-1}) to a feature; the LSTM runs over a
sequence of them. The deterministic head gives, per step, tanh(linear(h_t)), the normalised
action, trained by mean squared error (robomimic's BC loss, l2 weight 1). The GMM head gives a
mixture of ``gmm_modes`` diagonal Gaussians over the normalised action (means tanh-squashed,
std softplus + min_std, mixture logits), built with ``torch.distributions.MixtureSameFamily``.
Training maximises the log-likelihood of the demonstrated actions over sequences of ``seq_len``
steps. At rollout the hidden state is
carried from step to step and reset every ``seq_len`` steps (robomimic's ``rnn_horizon``), and
the action is a sample of the mixture with every std set to 1e-4 (``low_noise_eval``).

Shape glossary:
    B   batch of sequences;  N  envs at rollout
    L   sequence length (seq_len)
    M   points per cloud
    F   per-step observation feature (pointnet_out + qpos 23 + OS 4 + history 8)
    H   LSTM hidden size;  Y  LSTM layers
    K   mixture modes;  Da  action dimension (22)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
import torch.distributions as D
import torch.nn.functional as F
from torch import nn

from baselines.bc_rnn.config import BCRNNConfig
from modex_policies.core.interface import BATCH_ACTION, BATCH_OBS, Policy, validate_obs_batch
from modex_policies.core.normalizer import ActionQposNormalized, MinMaxNormalizer
from modex_policies.modex.networks import PointNetEncoder
from seqgrasp_env.data.episodes import Episode, SequenceWindows


class BCRNNPolicy(nn.Module, ActionQposNormalized, Policy):
    """robomimic BC-RNN-GMM on SeqGrasp's observations.

    Args:
        config: sizes and GMM settings (:class:`~baselines.bc_rnn.config.BCRNNConfig`).
    """

    config_class = BCRNNConfig

    def __init__(self, config: BCRNNConfig):
        nn.Module.__init__(self)
        self.config = config
        self.point_encoder = PointNetEncoder(config.pointnet_hidden, config.pointnet_out)
        self.rnn = nn.LSTM(
            config.obs_feature_dim, config.rnn_hidden, config.rnn_layers, batch_first=True
        )
        k, da = config.gmm_modes, config.action_dim
        if config.head == "gmm":
            self.head_mean = nn.Linear(config.rnn_hidden, k * da)
            self.head_scale = nn.Linear(config.rnn_hidden, k * da)
            self.head_logits = nn.Linear(config.rnn_hidden, k)
        else:
            self.head_mean = nn.Linear(config.rnn_hidden, da)
        self.action_normalizer = MinMaxNormalizer(config.action_dim)
        self.qpos_normalizer = MinMaxNormalizer(config.qpos_dim)
        self._hidden: tuple[torch.Tensor, torch.Tensor] | None = None  # (Y, N, H) each
        self._steps: np.ndarray | None = None  # (N,) steps since the last hidden-state reset

    # ---- data --------------------------------------------------------------------------------

    @classmethod
    def config_for_episodes(cls, config: BCRNNConfig, episodes: list[Episode]) -> BCRNNConfig:
        n_points = episodes[0].observations["point_cloud"].shape[1]
        return config if n_points == config.n_points else config.replace(n_points=n_points)

    def training_windows(self, episodes: list[Episode]) -> SequenceWindows:
        return SequenceWindows(episodes, self.config.seq_len)

    # ---- network -------------------------------------------------------------------------------

    def encode(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Observation tensors (B, L, ...) -> per-step features (B, L, F)."""
        b, length = obs["qpos"].shape[:2]
        points = self.point_encoder(obs["point_cloud"].flatten(0, 1)).view(b, length, -1)
        qpos = self.qpos_normalizer.normalize(obs["qpos"])
        return torch.cat([points, qpos, obs["opposition"], obs["history"]], dim=-1)

    def deterministic_action(self, rnn_out: torch.Tensor) -> torch.Tensor:
        """LSTM outputs (B, L, H) -> normalised actions (B, L, Da) (robomimic's RNNActorNetwork)"""
        return torch.tanh(self.head_mean(rnn_out))

    def action_distribution(self, rnn_out: torch.Tensor, low_noise: bool) -> D.Distribution:
        """LSTM outputs (B, L, H) -> a mixture over normalised actions, batch shape (B, L)."""
        b, length, _ = rnn_out.shape
        k, da = self.config.gmm_modes, self.config.action_dim
        means = torch.tanh(self.head_mean(rnn_out)).view(b, length, k, da)
        if low_noise:
            scales = torch.full_like(means, 1e-4)
        else:
            scales = (
                F.softplus(self.head_scale(rnn_out)).view(b, length, k, da)
                + self.config.gmm_min_std
            )
        components = D.Independent(D.Normal(means, scales), 1)
        return D.MixtureSameFamily(D.Categorical(logits=self.head_logits(rnn_out)), components)

    @staticmethod
    def _tensors(obs: Mapping[str, Any], batch_dims: int) -> dict[str, torch.Tensor]:
        return {
            k: torch.from_numpy(np.ascontiguousarray(v))
            for k, v in validate_obs_batch(obs, batch_dims=batch_dims).items()
        }

    def compute_loss(
        self, batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The head's loss over (B, L) (robomimic): the demonstrated actions' negative
        log-likelihood (GMM) or mean squared error (deterministic)."""
        self._check_fitted()
        obs = self._tensors(batch[BATCH_OBS], batch_dims=2)
        action = torch.as_tensor(np.asarray(batch[BATCH_ACTION], dtype=np.float32))
        if action.ndim != 3 or action.shape[2] != self.config.action_dim:
            raise ValueError(
                f"batch action must be (B, L, {self.config.action_dim}), got {tuple(action.shape)}"
            )
        target = self.action_normalizer.normalize(action).clamp(-1.0, 1.0)
        out, _ = self.rnn(self.encode(obs))
        if self.config.head == "deterministic":
            loss = F.mse_loss(self.deterministic_action(out), target)
        else:
            loss = -self.action_distribution(out, low_noise=False).log_prob(target).mean()
        return loss, {"loss": float(loss.detach())}

    # ---- rollout (the zoo interface) -------------------------------------------------------------

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        if env_ids is None or self._hidden is None:
            self._hidden, self._steps = None, None
            return
        ids = torch.as_tensor(np.asarray(env_ids, dtype=np.int64).reshape(-1))
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self._hidden[0].shape[1]):
            raise ValueError(
                f"env_ids {ids.tolist()} out of range for {self._hidden[0].shape[1]} envs"
            )
        for h in self._hidden:
            h[:, ids] = 0.0
        self._steps[ids.numpy()] = 0

    def act_batch(self, obs_batch: Mapping[str, Any]) -> np.ndarray:
        """One env step for N envs: obs (N, ...) -> actions (N, 22) in physical units."""
        self._check_fitted()
        obs = {k: v[:, None] for k, v in self._tensors(obs_batch, batch_dims=1).items()}
        n = obs["qpos"].shape[0]
        cfg = self.config
        if self._hidden is None:
            zeros = torch.zeros(cfg.rnn_layers, n, cfg.rnn_hidden)
            self._hidden, self._steps = (zeros, zeros.clone()), np.zeros(n, dtype=np.int64)
        elif self._hidden[0].shape[1] != n:
            raise ValueError(
                f"act_batch got {n} envs but the policy tracks {self._hidden[0].shape[1]}; "
                "call reset() before changing the number of envs"
            )
        # robomimic's rnn_horizon: the hidden state starts afresh every seq_len steps, the
        # length of the sequences it was trained on.
        stale = torch.as_tensor(self._steps % cfg.seq_len == 0)
        for h in self._hidden:
            h[:, stale] = 0.0
        with torch.inference_mode():
            out, hidden = self.rnn(self.encode(obs), self._hidden)
            if cfg.head == "deterministic":
                normalised = self.deterministic_action(out)[:, 0]
            else:
                dist = self.action_distribution(
                    out, low_noise=cfg.low_noise_eval and not self.training
                )
                normalised = dist.sample()[:, 0]
            action = self.action_normalizer.unnormalize(normalised)
        self._hidden = (hidden[0].clone(), hidden[1].clone())
        self._steps += 1
        return action.numpy().astype(np.float32, copy=False)
