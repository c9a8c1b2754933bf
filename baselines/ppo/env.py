"""The PPO baseline's training envs: SeqGrasp-v0 with RL training starts, actions in [-1, 1],
SB3's ``Monitor``, on ``SubprocVecEnv`` workers, qpos normalised by ``VecNormalize``."""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.ppo.config import PPO_SEED_BASE, PPOConfig
from seqgrasp_env.protocol import draw_training_start
from seqgrasp_env.rewards import RewardConfig


class TrainingStarts(gym.Wrapper):
    """Every reset without options starts the stage, OS and history that
    :func:`seqgrasp_env.protocol.draw_training_start` draws (as MoDex's fine-tuning), and a
    seed ``s`` passed by the learner is moved into the PPO training range (``PPO_SEED_BASE + s``),
    outside every evaluation seed."""

    def __init__(self, env: gym.Env, stages: tuple[int, ...], starts: str):
        super().__init__(env)
        self.stages, self.starts = stages, starts
        self._rng = np.random.default_rng(PPO_SEED_BASE)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):

        if seed is not None:
            seed = PPO_SEED_BASE + int(seed)
            self._rng = np.random.default_rng([seed, 0x990])
        if options is None:
            options = draw_training_start(self._rng, self.stages, self.starts)
        return self.env.reset(seed=seed, options=options)


def make_training_env(cfg: PPOConfig, env_kwargs: dict[str, Any] | None = None) -> gym.Env:
    """One training env: ``SeqGrasp-v0`` -> TrainingStarts -> RescaleAction([-1, 1]) -> Monitor."""
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3.common.monitor import Monitor

    kwargs = dict(env_kwargs or {})
    if cfg.reward_without:
        kwargs["reward_config"] = RewardConfig.without(*cfg.reward_without)
    env = gym.make("SeqGrasp-v0", **kwargs)
    env = TrainingStarts(env, cfg.stages, cfg.starts)
    n = env.action_space.shape[0]
    env = RescaleAction(env, np.full(n, -1.0, np.float32), np.full(n, 1.0, np.float32))
    return Monitor(env, info_keywords=("is_success", "stage", "os_respected"))


def make_vec_env(cfg: PPOConfig, env_kwargs: dict[str, Any] | None = None, subprocess: bool = True):
    """``SubprocVecEnv`` (``DummyVecEnv`` with ``subprocess=False``) of ``cfg.n_envs`` envs."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [functools.partial(make_training_env, cfg, env_kwargs) for _ in range(cfg.n_envs)]
    if subprocess and cfg.n_envs > 1:
        return SubprocVecEnv(fns, start_method="forkserver")
    return DummyVecEnv(fns)


def home_action(env_kwargs: dict[str, Any] | None = None) -> np.ndarray:
    """The stage-1 home action (hand at its start pose, fingers open) in physical units."""

    env = gym.make("SeqGrasp-v0", point_cloud=False, **(env_kwargs or {}))
    try:
        env.reset(seed=0, options={"stage": 1})
        return env.unwrapped.task.ep.start_action.astype(np.float32).copy()
    finally:
        env.close()
