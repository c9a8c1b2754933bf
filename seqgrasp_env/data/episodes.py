"""In-memory demonstration episodes and the step-window sampler that policies train on.

This is the contract between the dataset (Minari files, see ``seqgrasp_env.data.dataset``) and the
policy zoo: the loader returns a list of :class:`Episode`, and :class:`StepWindows` cuts them
into training samples the way Diffusion Policy's ``SequenceSampler`` does (observation history
padded at the episode start by repeating the first observation, action chunk padded at the end
by repeating the last action).

Shape glossary:
    T   steps in an episode (actions); observations have T + 1 entries (incl. the final one)
    M   points per cloud
    To  observation steps fed to a policy (n_obs_steps)
    Tp  predicted action steps (horizon)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from seqgrasp_env.opposition import history_vector, os_names, os_vector
from seqgrasp_env.spaces import ACTION_DIM, OBS_KEYS


@dataclass
class Episode:
    """One demonstration: observations (T+1 entries), actions and rewards (T entries).

    Attributes:
        observations: key -> array; ``opposition`` (T+1, 4), ``history`` (T+1, 8),
            ``qpos`` (T+1, 23), ``point_cloud`` (T+1, M, 3), all float32.
        actions: (T, 22) float32, absolute targets in the env's action space.
        rewards: (T,) float32.
        metadata: object, OS sequence, stage, seed, success, ...
        infos: optional per-step extras (reward terms, MuJoCo states), key -> (T+1, ...) arrays.
    """

    observations: dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    infos: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = [k for k in OBS_KEYS if k not in self.observations]
        if missing:
            raise ValueError(f"episode observations lack keys {missing}")
        t = self.actions.shape[0]
        if self.actions.ndim != 2 or self.actions.shape[1] != ACTION_DIM:
            raise ValueError(f"actions must be (T, {ACTION_DIM}), got {self.actions.shape}")
        for k in OBS_KEYS:
            if self.observations[k].shape[0] != t + 1:
                raise ValueError(
                    f"observation {k!r} has {self.observations[k].shape[0]} entries, "
                    f"expected T + 1 = {t + 1}"
                )
        if self.rewards.shape != (t,):
            raise ValueError(f"rewards must be ({t},), got {self.rewards.shape}")

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


class _Windows:
    """Shared by the window indexes: ``index`` rows are (episode, start step)."""

    index: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, j: int) -> dict[str, Any]:
        raise NotImplementedError

    def batch(self, indices: np.ndarray) -> dict[str, Any]:
        """Stack several samples: ``{"obs": {key: (B, T, ...)}, "action": (B, T', 22)}``."""
        items = [self[int(j)] for j in indices]
        return {
            "obs": {k: np.stack([it["obs"][k] for it in items]) for k in OBS_KEYS},
            "action": np.stack([it["action"] for it in items]),
        }

    @staticmethod
    def _index(episodes: list[Episode]) -> np.ndarray:
        return np.array(
            [(e, t) for e, ep in enumerate(episodes) for t in range(ep.length)], dtype=np.int64
        )


class StepWindows(_Windows):
    """Index of (episode, start) windows for training chunked policies.

    Sample ``j`` is centred on env step ``t`` of some episode: observations ``t-To+1 .. t``
    (clamped to 0, i.e. the first observation repeated) and actions ``t .. t+Tp-1`` (clamped
    to T-1, i.e. the last action repeated). ``t`` runs over every step ``0 .. T-1``.

    Args:
        episodes: the demonstrations.
        n_obs_steps: To.
        horizon: Tp.
    """

    def __init__(self, episodes: list[Episode], n_obs_steps: int, horizon: int):
        if n_obs_steps < 1 or horizon < 1:
            raise ValueError(f"n_obs_steps and horizon must be >= 1, got {n_obs_steps}, {horizon}")
        if not episodes:
            raise ValueError("StepWindows needs at least one episode")
        self.episodes = episodes
        self.n_obs_steps = n_obs_steps
        self.horizon = horizon
        self.index = self._index(episodes)

    def __getitem__(self, j: int) -> dict[str, Any]:
        """Returns ``{"obs": {key: (To, ...)}, "action": (Tp, 22)}`` as float32 numpy."""
        e, t = self.index[j]
        ep = self.episodes[e]
        obs_idx = np.clip(np.arange(t - self.n_obs_steps + 1, t + 1), 0, None)
        act_idx = np.clip(np.arange(t, t + self.horizon), None, ep.length - 1)
        return {
            "obs": {k: ep.observations[k][obs_idx] for k in OBS_KEYS},
            "action": ep.actions[act_idx],
        }


class SequenceWindows(_Windows):
    """Index of (episode, start) windows of ``seq_len`` consecutive steps, for recurrent
    policies (robomimic's ``SequenceDataset`` with ``seq_length`` and end padding).

    Sample ``j`` starts at env step ``t``: observations and actions ``t .. t+L-1``, clamped to
    the last step (the last observation/action repeated, as robomimic's ``pad_seq_length``).
    ``t`` runs over every step ``0 .. T-1``.
    """

    def __init__(self, episodes: list[Episode], seq_len: int):
        if seq_len < 1:
            raise ValueError(f"seq_len must be >= 1, got {seq_len}")
        if not episodes:
            raise ValueError("SequenceWindows needs at least one episode")
        self.episodes = episodes
        self.seq_len = seq_len
        self.index = self._index(episodes)

    def __getitem__(self, j: int) -> dict[str, Any]:
        """Returns ``{"obs": {key: (L, ...)}, "action": (L, 22)}`` as float32 numpy."""
        e, t = self.index[j]
        ep = self.episodes[e]
        idx = np.clip(np.arange(t, t + self.seq_len), None, ep.length - 1)
        return {"obs": {k: ep.observations[k][idx] for k in OBS_KEYS}, "action": ep.actions[idx]}


def synthetic_episodes(
    n_episodes: int = 4, length: int = 40, n_points: int = 64, seed: int = 0
) -> list[Episode]:
    """Tiny, structured fake demonstrations in the dataset's format, for tests and development.

    Actions follow a smooth, observation-dependent path (so a policy can learn them): the hand
    moves from the home position toward an object centre while the OS fingers close.
    """
    rng = np.random.default_rng(seed)
    episodes = []
    for n in range(n_episodes):
        os_ = os_names()[n % 4]
        centre = np.array([0.55, 0.0, 0.03]) + rng.uniform(-0.1, 0.1, 3) * [1, 1, 0]
        s = np.linspace(0.0, 1.0, length + 1)[:, None]
        hand = (1 - s) * np.array([0.45, 0.0, 0.30]) + s * (centre + [-0.08, 0.0, 0.05])
        fingers = np.outer(s[:, 0], os_vector(os_).repeat(4))
        qpos = np.concatenate(
            [np.tile(np.linspace(-0.5, 0.5, 7), (length + 1, 1)) + 0.1 * s, fingers], axis=1
        ).astype(np.float32)
        cloud = centre + 0.02 * rng.standard_normal((length + 1, n_points, 3))
        actions = np.concatenate(
            [hand[1:], np.tile([0.0, np.pi / 2, 0.0], (length, 1)), fingers[1:]], axis=1
        )
        obs = {
            "opposition": np.tile(os_vector(os_), (length + 1, 1)),
            "history": np.tile(history_vector([]), (length + 1, 1)),
            "qpos": qpos,
            "point_cloud": cloud.astype(np.float32),
        }
        episodes.append(
            Episode(
                observations={k: v.astype(np.float32) for k, v in obs.items()},
                actions=actions.astype(np.float32),
                rewards=np.zeros(length, np.float32),
                metadata={
                    "object": "synthetic",
                    "os_sequence": [os_],
                    "stage": 1,
                    "seed": n,
                    "success": True,
                },
            )
        )
    return episodes
