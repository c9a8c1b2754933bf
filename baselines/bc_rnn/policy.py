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
the action is a sample of the mixture with every std set to 1e-4 (``low_noise_eval``). The
``window`` rollout (a labelled variant, ``BCRNNConfig.rollout``) instead re-runs the LSTM from a
zero state over the last ``seq_len`` steps' features at every step.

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
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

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
    #: Config fields that change no tensor: a loaded file may be evaluated with other values
    #: (``EvalConfig.test_time``), e.g. the ``window`` rollout.
    TEST_TIME_FIELDS = ("rollout", "low_noise_eval")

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
        self._window: torch.Tensor | None = None  # (N, L, F) features of the last L steps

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
        if env_ids is None or self._steps is None:
            self._hidden, self._steps, self._window = None, None, None
            return
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (int(ids.min()) < 0 or int(ids.max()) >= len(self._steps)):
            raise ValueError(f"env_ids {ids.tolist()} out of range for {len(self._steps)} envs")
        if self._hidden is not None:
            with torch.inference_mode():  # the state tensors were made in inference mode
                for h in self._hidden:
                    h[:, torch.as_tensor(ids)] = 0.0
        self._steps[ids] = 0  # the window of these envs is refilled at their next step

    def act_batch(self, obs_batch: Mapping[str, Any]) -> np.ndarray:
        """One env step for N envs: obs (N, ...) -> actions (N, 22) in physical units."""
        self._check_fitted()
        obs = {k: v[:, None] for k, v in self._tensors(obs_batch, batch_dims=1).items()}
        n = obs["qpos"].shape[0]
        if self._steps is None:
            self._steps = np.zeros(n, dtype=np.int64)
        elif len(self._steps) != n:
            raise ValueError(
                f"act_batch got {n} envs but the policy tracks {len(self._steps)}; "
                "call reset() before changing the number of envs"
            )
        with torch.inference_mode():
            features = self.encode(obs)  # (N, 1, F)
            if self.config.rollout == "window":
                out = self._window_step(features)
            else:
                out = self._carried_step(features)
            if self.config.head == "deterministic":
                normalised = self.deterministic_action(out)[:, 0]
            else:
                dist = self.action_distribution(
                    out, low_noise=self.config.low_noise_eval and not self.training
                )
                normalised = dist.sample()[:, 0]
            action = self.action_normalizer.unnormalize(normalised)
        self._steps += 1
        return action.numpy().astype(np.float32, copy=False)

    def _carried_step(self, features: torch.Tensor) -> torch.Tensor:
        """robomimic's rollout: features (N, 1, F) through the carried hidden state -> (N, 1, H)."""
        cfg, n = self.config, features.shape[0]
        if self._hidden is None:
            zeros = torch.zeros(cfg.rnn_layers, n, cfg.rnn_hidden)
            self._hidden = (zeros, zeros.clone())
        # robomimic's rnn_horizon: the hidden state starts afresh every seq_len steps, the
        # length of the sequences it was trained on.
        stale = torch.as_tensor(self._steps % cfg.seq_len == 0)
        for h in self._hidden:
            h[:, stale] = 0.0
        out, hidden = self.rnn(features, self._hidden)
        self._hidden = (hidden[0].clone(), hidden[1].clone())
        return out

    def _window_step(self, features: torch.Tensor) -> torch.Tensor:
        """The ``window`` rollout: features (N, 1, F) appended to the env's last steps (at most
        L, left-aligned in the buffer), the LSTM run over them from a zero state -> the newest
        step's output (N, 1, H). A training window starts at any step from a zero state, so
        step t's action comes from exactly the context of a training window's position
        min(t, L - 1) (no padding: training pads only at an episode's end)."""
        n, length = features.shape[0], self.config.seq_len
        if self._window is None:
            self._window = features.new_zeros(n, length, features.shape[-1])
        full = torch.as_tensor(self._steps >= length)
        self._window[full] = torch.roll(self._window[full], -1, dims=1)
        pos = torch.as_tensor(np.minimum(self._steps, length - 1))
        rows = torch.arange(n)
        self._window[rows, pos] = features[:, 0]
        packed = pack_padded_sequence(self._window, pos + 1, batch_first=True, enforce_sorted=False)
        out, _ = pad_packed_sequence(self.rnn(packed)[0], batch_first=True)
        return out[rows, pos][:, None]
