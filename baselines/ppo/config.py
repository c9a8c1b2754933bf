"""Configuration of the PPO-from-scratch baseline (stable-baselines3).

Defaults are SB3's PPO defaults (``stable_baselines3/ppo/ppo.py``: lr 3e-4, 10 epochs, gamma
0.99, GAE lambda 0.95, clip 0.2, vf_coef 0.5, max_grad_norm 0.5, ent_coef 0) except where a
comment says why. Observations are MoDex's (OS, history, qpos, partial point cloud); the point
cloud goes through a DP3-style PointNet (MoDex's cpu widths) inside SB3's
``MultiInputActorCriticPolicy``; qpos is normalised by ``VecNormalize`` (its running mean/std are
exported with the policy); actions are rescaled to [-1, 1] by Gymnasium's ``RescaleAction``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from modex_policies.core.config_io import ConfigIO

#: Env seeds of PPO training start here (every training seed outside the evaluation
#: ranges; MoDex's fine-tuning uses 2**33 ..).
PPO_SEED_BASE = 2**34


@dataclass
class PPOConfig(ConfigIO):
    """PPO baseline (SB3) and its network.

    Attributes:
        total_timesteps: env steps of the run (a fixed budget of 1 M).
        n_envs: ``SubprocVecEnv`` workers (one per core).
        n_steps: rollout steps per env per update (SB3 2048; 1024 x 2 envs = 2048 per update,
            13.6 stage episodes).
        batch_size: minibatch (SB3 64; 256 here: 2048 samples in 8 minibatches, the cloud
            encoder makes small batches slow on CPU).
        n_epochs, lr, gamma, gae_lambda, clip_range, vf_coef, max_grad_norm: SB3 defaults.
        ent_coef: entropy bonus (SB3 0).
        log_std_init: initial log std of the Gaussian over the [-1, 1] action (SB3 0: std 1
            covers the whole range each step; -1: std 0.37).
        init_mean_at_home: start the policy's mean at the stage-1 home action (the action-net
            bias) rather than at the centre of the action box, which is a different hand pose;
            the first rollouts then explore around the robot's own start.
        net_arch: policy / value MLP widths after the features (SB3 on-policy default 64, 64).
        pointnet_hidden, pointnet_out: point-cloud encoder.
        stages, starts: stage-start draw (:func:`seqgrasp_env.protocol.draw_training_start`),
            as MoDex's fine-tuning.
        reward_without: r_base terms switched off (must equal MoDex's frozen reward: none).
        seed: torch / numpy seed of SB3 (env seeds are ``PPO_SEED_BASE + seed * 1000 + rank``).
        checkpoint_every: env steps between resumable checkpoints.
        num_threads: torch threads of the learner process.
    """

    total_timesteps: int = 1_000_000
    n_envs: int = 2
    n_steps: int = 1024
    batch_size: int = 256
    n_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    ent_coef: float = 0.0
    log_std_init: float = -1.0
    init_mean_at_home: bool = True
    net_arch: tuple[int, ...] = (256, 256)
    pointnet_hidden: tuple[int, ...] = (64, 128)
    pointnet_out: int = 64
    stages: tuple[int, ...] = (1, 2, 3)
    starts: str = "feasible"
    reward_without: tuple[str, ...] = ()
    seed: int = 0
    checkpoint_every: int = 20_000
    num_threads: int = 1

    def __post_init__(self) -> None:
        for name in ("net_arch", "pointnet_hidden", "stages"):
            setattr(self, name, tuple(int(v) for v in getattr(self, name)))
        self.reward_without = tuple(self.reward_without)
        for name in (
            "total_timesteps",
            "n_envs",
            "n_steps",
            "batch_size",
            "n_epochs",
            "pointnet_out",
            "checkpoint_every",
            "num_threads",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.starts not in ("feasible", "all"):
            raise ValueError(f"PPOConfig.starts must be 'feasible' or 'all', got {self.starts!r}")


PROFILES: dict[str, PPOConfig] = {
    "paper": PPOConfig(),
    # cpu: the learner's update is ~80 % of the wall time with the paper widths (47 s of a 56 s
    # rollout+update of 2048 steps, 1 thread; the per-point LayerNorm'd MLP over 256 x 512 points
    # is 0.57 s per minibatch). Half the per-point widths (still DP3's LayerNorm'd PointNet) and
    # the learner on both cores while the workers wait cut a minibatch to 0.16 s
    # (benchmarks measured in docs/methods/ppo.md); SB3's 10 epochs and every RL setting unchanged.
    # log_std_init -1.5: the exploration sweep's choice (python -m baselines.ppo.sweep, seed 100,
    # 40 k steps per point, highest late training return; docs/methods/ppo.md).
    "cpu": PPOConfig(
        pointnet_hidden=(32, 64), num_threads=2, checkpoint_every=10_240, log_std_init=-1.5
    ),
    "test": PPOConfig(
        total_timesteps=64,
        n_envs=2,
        n_steps=16,
        batch_size=16,
        n_epochs=1,
        net_arch=(16,),
        pointnet_hidden=(8,),
        pointnet_out=8,
        checkpoint_every=32,
    ),
}


def get_profile(name: str) -> PPOConfig:
    if name not in PROFILES:
        raise ValueError(f"unknown PPO profile {name!r}; valid: {sorted(PROFILES)}")
    return copy.deepcopy(PROFILES[name])
