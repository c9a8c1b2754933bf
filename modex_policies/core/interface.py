"""The one policy interface of the zoo (MoDex, MoDex-BC and the baselines).

Modelled on Diffusion Policy's ``BaseLowdimPolicy`` and LeRobot's ``PreTrainedPolicy``
(docs/design.md "Policies"): a rollout hands the policy the environment's raw observation dict and
gets one action per environment step; chunking, observation history and normalisation are the
policy's business.

Observation dict (docs/design.md "Observation", float32): ``opposition`` (4,), ``history`` (8,),
``qpos`` (23,), ``point_cloud`` (M, 3). Action: (22,) float32, physical units (hand position 3,
axis-angle 3, 16 hand joint targets).

Shape glossary:
    B   batch of training samples or of chunk predictions
    N   number of (vectorised) environments
    To  observation steps fed to the policy (n_obs_steps)
    Tp  predicted action steps (horizon)
    Ta  executed action steps per prediction (n_action_steps)
    Da  action dimension (22)
    M   points per cloud
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from seqgrasp_env.spaces import ACTION_DIM, OBS_KEYS

#: Observation keys, in the order of docs/design.md "Observation" (re-exported: baselines need
#: one import).
OBS = OBS_KEYS
#: Keys of a training batch (``seqgrasp_env.data.episodes.StepWindows.batch``).
BATCH_OBS, BATCH_ACTION = "obs", "action"

ObsDict = Mapping[str, Any]


class Policy(ABC):
    """The interface every method of the zoo implements (MoDex, the baselines, a user's agent).

    Single-environment use: ``reset()`` at the start of an episode, then ``act(obs)`` each step.
    Vectorised use: ``act_batch(obs_batch)`` with arrays of leading size N, and
    ``reset(env_ids=[...])`` for the environments that started a new episode. Observations are
    the env's raw dicts; normalisation, history and chunking are the method's business.
    """

    @abstractmethod
    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        """Forget per-episode state: of every env (``None``) or of the envs listed."""

    @abstractmethod
    def act_batch(self, obs_batch: ObsDict) -> np.ndarray:
        """One env step for N envs: obs arrays (N, ...) -> actions (N, Da) float32."""

    def act(self, obs: ObsDict) -> np.ndarray:
        """One env step for a single env: obs arrays without batch dim -> action (Da,) float32."""
        batched = {k: np.asarray(v, dtype=np.float32)[None] for k, v in obs.items()}
        return self.act_batch(batched)[0]


class EnvPlannedPolicy(Policy):
    """A privileged method that reads its env's simulator once per trial, plans an open-loop
    action sequence, plays it and holds the last action to the end (the expert, SeqDiffuser).

    The evaluation calls ``bind(env)`` before each trial (``requires_env``). Subclasses
    implement :meth:`plan_trial` and may extend :meth:`reset` (calling ``super().reset``).
    """

    requires_env = True

    def __init__(self):
        self._env = None
        self._actions: list[np.ndarray] | None = None
        self._k = 0

    def bind(self, env) -> None:
        """The env whose simulator the method reads (a ``gym.make``'d SeqGrasp env)."""
        self._env = env

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        self._actions, self._k = None, 0

    @abstractmethod
    def plan_trial(self, obs_batch: ObsDict) -> list[np.ndarray]:
        """The whole trial's actions, from the bound env and the first observation (batch 1)."""

    def act_batch(self, obs_batch: ObsDict) -> np.ndarray:
        n = len(obs_batch["qpos"])
        name = type(self).__name__
        if n != 1:
            raise ValueError(
                f"{name} acts in one env (it reads that env's simulator), got a batch of {n}"
            )
        if self._env is None:
            raise RuntimeError(f"{name} needs the env: call bind(env) before the trial")
        if self._actions is None:
            self._actions = self.plan_trial(obs_batch)
        action = self._actions[min(self._k, len(self._actions) - 1)]
        self._k += 1
        return np.asarray(action, dtype=np.float32)[None]


@dataclass
class ChunkRecord:
    """What a chunking policy sampled at one env step, for RL fine-tuning (``record=True``).

    Attributes:
        env_ids: (n,) the envs that sampled a new chunk at this step.
        obs: key -> (n, To, ...) the observation history each chunk was conditioned on.
        chunk: (n, Tp, Da) the sampled chunks in physical units; the first Ta are executed.
        chain: the method's record of how the chunks were sampled (MoDex: the DDIM chain,
            :class:`modex_policies.modex.policy.DenoisingChain`), rows aligned with ``env_ids``.
    """

    env_ids: np.ndarray
    obs: dict[str, np.ndarray]
    chunk: np.ndarray
    chain: Any


def validate_obs_batch(obs_batch: ObsDict, batch_dims: int) -> dict[str, np.ndarray]:
    """Check keys, shapes and values of an observation batch; return float32 numpy arrays.

    Args:
        obs_batch: key -> array with ``batch_dims`` leading dims (1: (N,), 2: (B, To)).
        batch_dims: how many leading dims precede the per-observation shape.
    Raises:
        ValueError: missing key, inconsistent leading sizes, wrong trailing shape, NaN/inf.
    """
    missing = [k for k in OBS if k not in obs_batch]
    if missing:
        raise ValueError(f"observation lacks keys {missing}; expected {list(OBS)}")
    trailing = {"opposition": 1, "history": 1, "qpos": 1, "point_cloud": 2}
    out, lead = {}, None
    for k in OBS:
        v = obs_batch[k]
        arr = v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v)
        arr = arr.astype(np.float32, copy=False)
        if arr.ndim != batch_dims + trailing[k]:
            raise ValueError(
                f"observation {k!r} must have {batch_dims} batch dim(s) + {trailing[k]} feature "
                f"dim(s), got shape {arr.shape}"
            )
        if lead is None:
            lead = arr.shape[:batch_dims]
        elif arr.shape[:batch_dims] != lead:
            raise ValueError(
                f"observation {k!r} has leading shape {arr.shape[:batch_dims]}, other keys {lead}"
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"observation {k!r} contains NaN or inf")
        out[k] = arr
    return out


class ChunkedPolicy(Policy):
    """Implements ``act``/``act_batch``/``reset`` for action-chunking policies.

    Per environment it keeps the last To observations (at an episode start the first
    observation is repeated, matching the padding of ``StepWindows``) and a queue of Ta actions.
    When an env's queue is empty the policy predicts a chunk from its history and queues the
    chunk's first Ta actions: the chunk starts at the current step (``StepWindows`` pairs
    observations ``t-To+1..t`` with actions ``t..t+Tp-1``). Envs re-plan independently; the
    ones that need a chunk at the same step share one batched ``predict_chunk`` call.

    Args:
        n_obs_steps: To.
        n_action_steps: Ta.
    """

    def __init__(self, n_obs_steps: int, n_action_steps: int):
        if n_obs_steps < 1 or n_action_steps < 1:
            raise ValueError(
                f"n_obs_steps and n_action_steps must be >= 1, got {n_obs_steps}, {n_action_steps}"
            )
        self.n_obs_steps = n_obs_steps
        self.n_action_steps = n_action_steps
        self._obs_history: dict[str, np.ndarray] | None = None  # key -> (N, To, ...)
        self._queue: np.ndarray | None = None  # (N, Ta, Da)
        self._queue_pos: np.ndarray | None = None  # (N,) next queue index; Ta = empty
        self._fresh: np.ndarray | None = None  # (N,) bool, no observation since reset

    @property
    def num_envs(self) -> int | None:
        return None if self._queue is None else self._queue.shape[0]

    #: Tp, actions per predicted chunk: the most Ta can be (None: the method does not say).
    chunk_length: int | None = None

    def set_action_steps(self, n_action_steps: int) -> None:
        """Execute ``n_action_steps`` actions of each chunk before re-planning (a test-time
        change of Ta: the network is untouched; shorter means more frequent re-planning).
        Resets every env's queue and history.

        Raises:
            ValueError: not an int in 1 .. ``chunk_length``.
        """
        limit = self.chunk_length
        if (
            isinstance(n_action_steps, bool)
            or not isinstance(n_action_steps, (int, np.integer))
            or n_action_steps < 1
            or (limit is not None and n_action_steps > limit)
        ):
            raise ValueError(
                f"n_action_steps must be an int in 1..{limit or 'Tp'} (the predicted "
                f"chunk's length), got {n_action_steps!r}"
            )
        self.n_action_steps = int(n_action_steps)
        self.reset()

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        if env_ids is None or self._queue is None:
            self._obs_history = self._queue = self._queue_pos = self._fresh = None
            return
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ValueError(f"env_ids {ids.tolist()} out of range for {self.num_envs} envs")
        self._queue_pos[ids] = self.n_action_steps
        self._fresh[ids] = True

    def _init_state(self, obs: dict[str, np.ndarray]) -> None:
        n = obs["qpos"].shape[0]
        self._obs_history = {
            k: np.repeat(v[:, None], self.n_obs_steps, axis=1) for k, v in obs.items()
        }
        self._queue = np.zeros((n, self.n_action_steps, ACTION_DIM), dtype=np.float32)
        self._queue_pos = np.full(n, self.n_action_steps, dtype=np.int64)
        self._fresh = np.ones(n, dtype=bool)

    def _push_obs(self, obs: dict[str, np.ndarray]) -> None:
        fresh = self._fresh
        for k, v in obs.items():
            hist = self._obs_history[k]
            if hist.shape[2:] != v.shape[1:]:
                raise ValueError(
                    f"observation {k!r} changed shape from {hist.shape[2:]} to "
                    f"{v.shape[1:]} within an episode; call reset()"
                )
            hist[~fresh] = np.roll(hist[~fresh], -1, axis=1)
            hist[~fresh, -1] = v[~fresh]
            hist[fresh] = v[fresh][:, None]
        self._fresh[:] = False

    @abstractmethod
    def predict_chunk(self, obs_batch: ObsDict, *, record: bool = False):
        """Action chunks from observation histories: obs (B, To, ...) -> (B, Tp, Da) float32.

        With ``record=True`` returns ``(chunks, chain)``, ``chain`` being whatever the method
        needs to re-evaluate how the chunks were sampled (see :class:`ChunkRecord`).
        """

    def act_batch(self, obs_batch: ObsDict, record: bool = False):
        """One env step for N envs: obs (N, ...) -> actions (N, Da) float32.

        With ``record=True`` returns ``(actions, ChunkRecord | None)``: the chunks sampled at
        this step (``None`` when every env still had queued actions).
        """
        obs = validate_obs_batch(obs_batch, batch_dims=1)
        n = obs["qpos"].shape[0]
        if self._queue is None:
            self._init_state(obs)
        elif n != self.num_envs:
            raise ValueError(
                f"act_batch got {n} envs but the policy tracks {self.num_envs}; "
                "call reset() before changing the number of envs"
            )
        self._push_obs(obs)
        need = np.flatnonzero(self._queue_pos >= self.n_action_steps)
        rec = None
        if need.size:
            hist = {k: v[need] for k, v in self._obs_history.items()}
            if record:
                chunk, chain = self.predict_chunk(hist, record=True)
                rec = ChunkRecord(need, {k: v.copy() for k, v in hist.items()}, chunk, chain)
            else:
                chunk = self.predict_chunk(hist)
            self._queue[need] = chunk[:, : self.n_action_steps]
            self._queue_pos[need] = 0
        action = self._queue[np.arange(n), self._queue_pos].copy()
        self._queue_pos += 1
        return (action, rec) if record else action
