"""DeepMind ``dm_env`` interface for SeqGrasp-v0, so dm_control / Acme-style agents plug in.

    from seqgrasp_env.dm_env_adapter import SeqGraspDmEnv

    env = SeqGraspDmEnv(seed=0, stage=1, max_episode_steps=50)  # kwargs -> gym.make(...)
    ts = env.reset()                              # StepType.FIRST, reward/discount None
    while not ts.last():
        ts = env.step(policy(ts.observation))

Only ``dm_env`` is imported (``pip install "seqgrasp[dm]"`` brings it with dm-control), not
``dm_control``, which needs a GL backend at import time.

Conventions:

* ``terminated`` -> ``dm_env.termination`` (``LAST``, discount 0); ``truncated`` (the stage
  horizon, i.e. ``gym.make``'s ``max_episode_steps`` / ``TimeLimit``, or a physics blow-up)
  -> ``dm_env.truncation`` (``LAST``, discount 1: the state is not terminal, so agents keep
  bootstrapping from it). If both flags are set, termination wins.
* ``step()`` on a fresh adapter or after a ``LAST`` step ignores its action and starts a new
  episode (returns ``FIRST``), as ``dm_env.Environment`` specifies.
* Episode ``k`` (0-based, counting every reset, explicit or automatic) is reset with the
  seed ``np.random.SeedSequence([seed, k]).generate_state(1)[0]``: two adapters built with the
  same ``seed`` and ``reset_options`` produce identical episodes. ``seed=None`` resets with
  ``seed=None`` (fresh entropy on the first reset, then the env's running RNG).
* ``reset_options``: a dict passed to ``gym_env.reset(options=...)`` at every episode (keys
  ``stage``, ``opposition``, ``object``, ``init_state``), or a callable
  ``episode_index -> dict | None``.
* Observations are dicts of float32 arrays keyed as the Gymnasium ``Dict`` space; the info
  dict of the last Gymnasium call is kept in ``last_info`` (e.g. ``last_info["is_success"]``).
* Invalid actions (wrong shape, NaN/inf) raise the Gymnasium env's ``ValueError`` unchanged;
  the episode stays in progress.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import dm_env
import gymnasium as gym
import numpy as np
from dm_env import specs
from gymnasium import spaces

__all__ = ["SeqGraspDmEnv", "box_to_spec", "derive_seed"]

ResetOptions = Mapping[str, Any] | Callable[[int], Mapping[str, Any] | None] | None


def derive_seed(seed: int, episode_index: int) -> int:
    """Seed of episode ``episode_index`` for the adapter seed ``seed`` (a 32-bit int)."""
    return int(np.random.SeedSequence([int(seed), int(episode_index)]).generate_state(1)[0])


def box_to_spec(box: spaces.Box, name: str | None = None) -> specs.BoundedArray:
    """A ``BoundedArray`` with the shape, dtype and (element-wise) bounds of a ``Box``."""
    if not isinstance(box, spaces.Box):
        raise TypeError(f"expected a gymnasium Box for {name!r}, got {type(box).__name__}")
    return specs.BoundedArray(
        shape=box.shape, dtype=box.dtype, minimum=box.low, maximum=box.high, name=name
    )


class SeqGraspDmEnv(dm_env.Environment):
    """``dm_env.Environment`` wrapping a Gymnasium SeqGrasp env (or any Dict/Box-space env).

    Args:
        env: a Gymnasium env to wrap, or an env id; ``None`` makes ``"SeqGrasp-v0"``.
        seed: root seed of the per-episode reset seeds (see module doc); ``None``: unseeded.
        reset_options: dict of reset options for every episode, or a callable
            ``episode_index -> dict``; ``None``: the env's defaults.
        **make_kwargs: passed to ``gymnasium.make`` (e.g. ``stage=1``, ``max_episode_steps=50``,
            ``point_cloud=False``); not allowed with an env object.

    The wrapped env is ``gym_env``; ``close()`` closes it.
    """

    def __init__(
        self,
        env: gym.Env | str | None = None,
        *,
        seed: int | None = None,
        reset_options: ResetOptions = None,
        **make_kwargs: Any,
    ):
        if env is None or isinstance(env, str):
            # SeqGrasp-v0 is registered: importing this module imported seqgrasp_env.
            env = gym.make(env or "SeqGrasp-v0", **make_kwargs)
        elif make_kwargs:
            raise TypeError(
                f"make kwargs {sorted(make_kwargs)} given with an existing env; "
                "configure the env before wrapping it"
            )
        if seed is not None and (not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
        if not (
            reset_options is None or callable(reset_options) or isinstance(reset_options, Mapping)
        ):
            raise TypeError(
                "reset_options must be a dict, a callable episode_index -> dict, "
                f"or None; got {type(reset_options).__name__}"
            )
        self.gym_env = env
        self.seed = None if seed is None else int(seed)
        self.reset_options = reset_options

        obs_space = env.observation_space
        if isinstance(obs_space, spaces.Dict):
            self._obs_spec: dict[str, specs.BoundedArray] | specs.BoundedArray = {
                k: box_to_spec(s, name=k) for k, s in obs_space.spaces.items()
            }
        else:
            self._obs_spec = box_to_spec(obs_space, name="observation")
        self._action_spec = box_to_spec(env.action_space, name="action")
        self._reward_spec = specs.Array(shape=(), dtype=np.float64, name="reward")
        self._discount_spec = specs.BoundedArray(
            shape=(), dtype=np.float64, minimum=0.0, maximum=1.0, name="discount"
        )

        self._episode_index = -1  # index of the current episode; -1 before the first reset
        self._needs_reset = True  # fresh adapter, or the last step was LAST
        self.last_info: dict[str, Any] = {}

    # ------------------------------------------------------------------ helpers
    @property
    def episode_index(self) -> int:
        """0-based index of the current episode (-1 before the first reset)."""
        return self._episode_index

    def episode_seed(self, episode_index: int) -> int | None:
        """The seed ``reset`` passes to the Gymnasium env for episode ``episode_index``."""
        return None if self.seed is None else derive_seed(self.seed, episode_index)

    def episode_options(self, episode_index: int) -> dict[str, Any] | None:
        """The reset options of episode ``episode_index`` (a fresh dict, or ``None``)."""
        opts = self.reset_options
        if callable(opts):
            opts = opts(episode_index)
        if opts is None:
            return None
        if not isinstance(opts, Mapping):
            raise TypeError(
                f"reset_options({episode_index}) returned "
                f"{type(opts).__name__}, expected a dict or None"
            )
        return dict(opts)

    def _convert(self, obs):
        if isinstance(self._obs_spec, dict):
            return {k: np.asarray(obs[k], dtype=s.dtype) for k, s in self._obs_spec.items()}
        return np.asarray(obs, dtype=self._obs_spec.dtype)

    # ------------------------------------------------------------------ dm_env API
    def reset(self) -> dm_env.TimeStep:
        k = self._episode_index + 1
        obs, info = self.gym_env.reset(seed=self.episode_seed(k), options=self.episode_options(k))
        self._episode_index = k
        self._needs_reset = False
        self.last_info = info
        return dm_env.restart(self._convert(obs))

    def step(self, action) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()  # dm_env: the action is ignored
        # Shape / NaN / inf checks are the Gymnasium env's; its ValueError reaches the caller
        # unchanged, before any state changes, and the episode stays in progress.
        obs, reward, terminated, truncated, info = self.gym_env.step(action)
        self.last_info = info
        obs, reward = self._convert(obs), float(reward)
        if terminated:
            self._needs_reset = True
            return dm_env.termination(reward, obs)
        if truncated:
            self._needs_reset = True
            return dm_env.truncation(reward, obs, discount=1.0)
        return dm_env.transition(reward, obs, discount=1.0)

    def observation_spec(self):
        return self._obs_spec

    def action_spec(self) -> specs.BoundedArray:
        return self._action_spec

    def reward_spec(self) -> specs.Array:
        return self._reward_spec

    def discount_spec(self) -> specs.BoundedArray:
        return self._discount_spec

    def close(self) -> None:
        self.gym_env.close()

    def __repr__(self) -> str:
        return f"SeqGraspDmEnv({self.gym_env}, seed={self.seed})"
