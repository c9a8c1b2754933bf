"""The stage start state: what a successful stage i-1 hands to stage i (versioned format).

A :class:`StageState` holds the robot, the objects already in hand and the grasp history at the
end of a successful stage, plus the last commanded action (the controller's pose target and the
hand joint targets that keep the grip). ``reset(options={"init_state": state})`` starts the next
stage from it; ``SeqGraspEnv.stage_state()`` exports one. ``to_dict``/``from_dict`` give a
plain-array form (for the bank's ``.npz`` and for Minari episode metadata).

Format version 1 (``STATE_VERSION``):

| key           | shape      | meaning                                               |
|---------------|------------|-------------------------------------------------------|
| version       | ()         | 1                                                     |
| history       | (k,) str   | OS names of the earlier grasps, in order (k = 1 or 2) |
| objects       | (k,) str   | catalogue names of the held objects, slot order       |
| robot_qpos    | (23,)      | arm then hand joint angles                            |
| robot_qvel    | (23,)      | their velocities                                      |
| object_qpos   | (k, 7)     | free-joint pose (pos, quat wxyz) of each held object  |
| object_qvel   | (k, 6)     | free-joint velocity                                   |
| action        | (22,)      | last action: hand pose target and hand joint targets  |
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from seqgrasp_env.objects import get_object
from seqgrasp_env.opposition import os_vector
from seqgrasp_env.spaces import ACTION_DIM, MAX_STAGES, QPOS_DIM

STATE_VERSION = 1
#: The keys of :meth:`StageState.to_dict` (the format table above).
STATE_KEYS = (
    "version",
    "history",
    "objects",
    "robot_qpos",
    "robot_qvel",
    "object_qpos",
    "object_qvel",
    "action",
)


@dataclass
class StageState:
    history: list[str]
    objects: list[str]
    robot_qpos: np.ndarray
    robot_qvel: np.ndarray
    object_qpos: np.ndarray
    object_qvel: np.ndarray
    action: np.ndarray
    version: int = STATE_VERSION

    def __post_init__(self) -> None:
        if self.version != STATE_VERSION:
            raise ValueError(f"stage state version {self.version} != supported {STATE_VERSION}")
        k = len(self.history)
        if not 1 <= k <= MAX_STAGES - 1:
            raise ValueError(f"a stage state holds 1..{MAX_STAGES - 1} grasps, got {k}")
        if len(self.objects) != k:
            raise ValueError(f"{len(self.objects)} objects for a history of {k} grasps")
        for name in self.history:
            os_vector(name)
        if len(set(self.history)) != k:
            raise ValueError(f"an OS may not be reused in one sequence: {self.history}")
        for name in self.objects:
            get_object(name)
        shapes = {
            "robot_qpos": (QPOS_DIM,),
            "robot_qvel": (QPOS_DIM,),
            "object_qpos": (k, 7),
            "object_qvel": (k, 6),
            "action": (ACTION_DIM,),
        }
        for key, shape in shapes.items():
            arr = np.asarray(getattr(self, key), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"stage state {key!r} has shape {arr.shape}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"stage state {key!r} holds NaN or inf")
            setattr(self, key, arr)
        self.history, self.objects = list(self.history), list(self.objects)

    @property
    def stage(self) -> int:
        """The stage this state starts (number of held objects + 1)."""
        return len(self.history) + 1

    def to_dict(self) -> dict:
        return {
            "version": self.version,
            "history": list(self.history),
            "objects": list(self.objects),
            "robot_qpos": self.robot_qpos.copy(),
            "robot_qvel": self.robot_qvel.copy(),
            "object_qpos": self.object_qpos.copy(),
            "object_qvel": self.object_qvel.copy(),
            "action": self.action.copy(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> StageState:
        if not isinstance(d, dict):
            raise ValueError(f"a stage state is a dict or StageState, got {type(d).__name__}")
        missing = set(STATE_KEYS) - set(d)
        if missing:
            raise ValueError(f"stage state lacks keys {sorted(missing)}")
        return cls(
            history=[str(h) for h in d["history"]],
            objects=[str(o) for o in d["objects"]],
            robot_qpos=d["robot_qpos"],
            robot_qvel=d["robot_qvel"],
            object_qpos=np.reshape(d["object_qpos"], (-1, 7)),
            object_qvel=np.reshape(d["object_qvel"], (-1, 6)),
            action=d["action"],
            version=int(d["version"]),
        )


def starts_for_os(states: list[StageState], opposition: str) -> list[StageState]:
    """The start states from which ``opposition`` may be grasped next: those whose history
    does not already use it (an OS is used once per sequence; Algorithm 1 skips f_k in h_{i-1}).
    """
    return [s for s in states if opposition not in s.history]


def states_with_history(states: list[StageState], history) -> list[StageState]:
    """The states whose history is exactly ``history`` (the OSes of the earlier grasps, in
    order), in their original order."""
    want = tuple(history)
    return [s for s in states if tuple(s.history) == want]
