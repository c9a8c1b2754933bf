"""Dimensions, observation keys, the stage horizon and the Gymnasium spaces of SeqGrasp-v0.

Every other module (env, task, stage state, expert, dataset, policies) takes its sizes from
here. Only numpy and gymnasium are imported at module level, so the constants are cheap to
import (the hand's joint ranges are read from ``seqgrasp_env.models.allegro`` when the action
space is built).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

#: Maximum number of objects in one sequence (paper Sec. "Problem Formulation": I <= 3).
MAX_STAGES = 3
#: Length of an opposition-space indicator vector: [thumb, index, middle, ring].
OS_DIM = 4
#: Length of the grasp-history vector h_{i-1}: one OS vector per earlier stage.
HISTORY_DIM = (MAX_STAGES - 1) * OS_DIM
#: Value of the empty history slots.
SENTINEL = -1.0

#: Steps of one stage episode (7.5 s at 20 Hz): the registered ``max_episode_steps``.
DEFAULT_HORIZON = 150

#: Panda arm joints and Allegro hand joints.
ARM_DOF = 7
HAND_DOF = 16
#: Robot joint vector (observation ``qpos``, stage-state ``robot_qpos``): arm, then hand.
QPOS_DIM = ARM_DOF + HAND_DOF
#: Action: hand-base position (3), axis-angle orientation (3), hand joint targets.
ACTION_DIM = 3 + 3 + HAND_DOF

#: Observation keys, in the order of the observation table (docs/design.md "Observation").
OBS_KEYS: tuple[str, ...] = ("opposition", "history", "qpos", "point_cloud")

#: Bound of the observed joint angles (rad): ``qpos`` lies in [-QPOS_LIMIT, QPOS_LIMIT].
QPOS_LIMIT = 2 * np.pi
#: Bound of the point-cloud coordinates (m, world frame).
POINT_LIMIT = 5.0
#: Bounds of the hand-base position target (world frame, m): the reachable workspace above
#: the table around the nominal object spot.
POSITION_LOW = np.array([0.25, -0.40, 0.0])
POSITION_HIGH = np.array([0.85, 0.40, 0.60])


def observation_space(n_points: int, target_mask: bool = False) -> spaces.Dict:
    """The ``Dict`` observation space (float32) for clouds of ``n_points`` points; with
    ``target_mask`` (the clutter scene) also ``target_mask`` (M,): 1 on the target's points."""
    keys = {
        "opposition": spaces.Box(0.0, 1.0, (OS_DIM,), np.float32),
        "history": spaces.Box(-1.0, 1.0, (HISTORY_DIM,), np.float32),
        "qpos": spaces.Box(-QPOS_LIMIT, QPOS_LIMIT, (QPOS_DIM,), np.float32),
        "point_cloud": spaces.Box(-POINT_LIMIT, POINT_LIMIT, (n_points, 3), np.float32),
    }
    if target_mask:
        keys["target_mask"] = spaces.Box(0.0, 1.0, (n_points,), np.float32)
    return spaces.Dict(keys)


def action_space() -> spaces.Box:
    """The ``Box(ACTION_DIM,)`` action space (float32): absolute targets in physical units."""
    # Imported here: the hand model is needed only once the space is built (module doc).
    from seqgrasp_env.models.allegro import JOINT_RANGES

    low = np.concatenate([POSITION_LOW, -np.pi * np.ones(3), JOINT_RANGES[:, 0]])
    high = np.concatenate([POSITION_HIGH, np.pi * np.ones(3), JOINT_RANGES[:, 1]])
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
