"""The PPO baseline as a zoo policy: SB3's actor-critic rebuilt from a config, weights from a
safetensors file (no unpickling), deterministic actions (the Gaussian's mean).

SB3's own ``PPO.load`` reads a zip that unpickles Python objects; the shipped policy is instead
``save_policy``'s safetensors + JSON config like every method of the zoo, and this class
rebuilds ``MultiInputActorCriticPolicy`` with the same architecture and loads its tensors. The
``VecNormalize`` statistics of qpos and the action bounds are buffers of this module.

Shape glossary: N envs; Da = 22.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from baselines.ppo.config import PPOConfig
from modex_policies.core.interface import Policy, validate_obs_batch
from seqgrasp_env.spaces import QPOS_DIM, action_space, observation_space


def build_sb3_policy(cfg: PPOConfig, n_points: int = 512):
    """SB3's ``MultiInputActorCriticPolicy`` for SeqGrasp with the baseline's extractor."""
    import gymnasium as gym
    from stable_baselines3.common.policies import MultiInputActorCriticPolicy

    act = gym.spaces.Box(-1.0, 1.0, (action_space().shape[0],), np.float32)
    return MultiInputActorCriticPolicy(
        observation_space(n_points), act, lr_schedule=lambda _: 0.0, **policy_kwargs(cfg)
    )


def policy_kwargs(cfg: PPOConfig) -> dict[str, Any]:
    from baselines.ppo.features import PointCloudFeatures

    return {
        "features_extractor_class": PointCloudFeatures,
        "features_extractor_kwargs": {
            "pointnet_hidden": cfg.pointnet_hidden,
            "pointnet_out": cfg.pointnet_out,
        },
        "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
        "log_std_init": cfg.log_std_init,
    }


class PPOPolicy(nn.Module, Policy):
    """Deterministic PPO actor on the env's raw observations (qpos normalised as in training).

    Holds the actor half of SB3's policy (features extractor, the policy MLP, the action head),
    taken from a freshly built ``MultiInputActorCriticPolicy`` so the architecture is SB3's;
    :meth:`load_sb3_state` copies a trained SB3 policy's tensors in. The mean action is
    ``action_net(policy_net(features(obs)))``, what SB3's ``predict(deterministic=True)``
    returns (tested).
    """

    config_class = PPOConfig

    def __init__(self, config: PPOConfig):
        nn.Module.__init__(self)
        self.config = config
        sb3 = build_sb3_policy(config)
        self.features = sb3.features_extractor
        self.policy_net = sb3.mlp_extractor.policy_net
        self.action_net = sb3.action_net
        space = action_space()
        # float64 like VecNormalize's RunningMeanStd: a near-constant qpos dimension (tiny var)
        # would amplify a float32 rounding of the statistics
        self.register_buffer("qpos_mean", torch.zeros(QPOS_DIM, dtype=torch.float64))
        self.register_buffer("qpos_var", torch.ones(QPOS_DIM, dtype=torch.float64))
        self.register_buffer("obs_epsilon", torch.tensor(1e-8, dtype=torch.float64))
        self.register_buffer("clip_obs", torch.tensor(10.0))
        self.register_buffer("action_low", torch.as_tensor(space.low))
        self.register_buffer("action_high", torch.as_tensor(space.high))

    #: SB3 state-dict prefixes -> ours.
    SB3_PREFIXES = {
        "features_extractor.": "features.",
        "mlp_extractor.policy_net.": "policy_net.",
        "action_net.": "action_net.",
    }

    #: Buffers that come from VecNormalize and the action space, not from SB3's policy.
    NORMALIZATION_BUFFERS = (
        "qpos_mean",
        "qpos_var",
        "obs_epsilon",
        "clip_obs",
        "action_low",
        "action_high",
    )

    def load_sb3_state(self, sb3_state: Mapping[str, torch.Tensor]) -> None:
        """Copy the actor's tensors from an SB3 ``MultiInputActorCriticPolicy.state_dict()``."""
        ours = {}
        for name, value in sb3_state.items():
            for src, dst in self.SB3_PREFIXES.items():
                if name.startswith(src):
                    ours[dst + name[len(src) :]] = value
        missing, unexpected = self.load_state_dict(ours, strict=False)
        missing = [m for m in missing if m not in self.NORMALIZATION_BUFFERS]
        if missing or unexpected:
            raise ValueError(
                f"SB3 state does not fit the PPO actor: missing {missing}, unexpected {unexpected}"
            )

    def set_normalization(
        self, mean: np.ndarray, var: np.ndarray, clip_obs: float, epsilon: float = 1e-8
    ) -> None:
        """Copy ``VecNormalize.obs_rms["qpos"]`` (mean, var), its ``clip_obs`` and ``epsilon``."""
        self.qpos_mean.copy_(torch.as_tensor(mean, dtype=torch.float64))
        self.qpos_var.copy_(torch.as_tensor(var, dtype=torch.float64))
        self.clip_obs.fill_(float(clip_obs))
        self.obs_epsilon.fill_(float(epsilon))

    @staticmethod
    def validate_state(state: Mapping[str, torch.Tensor]) -> None:
        """Refuse normalisation buffers no rollout can use (``load_policy`` calls it with a
        checkpoint's tensors): the scale ``sqrt(qpos_var + obs_epsilon)`` must be a positive
        number for every qpos entry, and the clip bound positive.

        Raises:
            ValueError: naming the buffer and the entries.
        """
        var, eps = state["qpos_var"], state["obs_epsilon"]
        bad = torch.nonzero((var < 0) | (var + eps <= 0)).flatten().tolist()
        if bad:
            raise ValueError(
                f"normaliser scale sqrt(qpos_var + obs_epsilon) is zero or undefined at qpos "
                f"index {bad[:8]} (qpos_var {var[bad[:8]].tolist()}, obs_epsilon {float(eps)})"
            )
        if not float(state["clip_obs"]) > 0:
            raise ValueError(f"clip_obs must be > 0, got {float(state['clip_obs'])}")

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        pass  # memoryless

    def scaled_action(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Normalised observations (as the learner saw them) -> mean action in [-1, 1]-space."""
        return self.action_net(self.policy_net(self.features(obs)))

    def act_batch(self, obs_batch: Mapping[str, Any]) -> np.ndarray:
        obs = {k: torch.from_numpy(v) for k, v in validate_obs_batch(obs_batch, 1).items()}
        # VecNormalize: (x - mean) / sqrt(var + eps), clipped, in float64 then cast (as SB3)
        qpos = (obs["qpos"].double() - self.qpos_mean) / torch.sqrt(
            self.qpos_var + self.obs_epsilon
        )
        obs["qpos"] = qpos.clamp(-float(self.clip_obs), float(self.clip_obs)).float()
        with torch.inference_mode():
            scaled = self.scaled_action(obs).clamp(-1.0, 1.0)
        # RescaleAction's inverse: [-1, 1] -> [low, high]
        action = self.action_low + (scaled + 1.0) * 0.5 * (self.action_high - self.action_low)
        return action.numpy().astype(np.float32, copy=False)
