"""The grasp plan record and the frames every grasp heuristic shares.

Frames: the hand base is the palm frame origin. In the top-down orientation the palm normal
(palm +x) points to world -z and the fingers (palm +z) along world +x, turned by a yaw about
world z that aligns the grasp with a box face. A palm-frame point p lands at
``hand_pos + R @ p`` in the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from seqgrasp_env.objects import ObjectSpec
from seqgrasp_env.opposition import FINGER_JOINTS

TIP_RADIUS = 0.012  #: Allegro fingertip radius (Menagerie right_hand.xml tip capsules)
#: Palm-frame rotation of the top-down approach (columns: palm x, y, z in the world).
R_TOP = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the z axis of the frame it multiplies: on the left of a palm
    rotation, a yaw about world z; on the right, a roll about palm +z (the finger direction)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def held_drop(rot: np.ndarray, held_points: np.ndarray | None) -> float:
    """How far (m) below the hand base the objects in hand reach with the hand at rotation
    ``rot``; ``held_points`` are their surface points in the palm frame (0 with none)."""
    if held_points is None or len(held_points) == 0:
        return 0.0
    return float(max(-(np.asarray(held_points) @ rot.T)[:, 2].min(), 0.0))


def set_finger(q: np.ndarray, finger: str, values) -> None:
    q[list(FINGER_JOINTS[finger])] = values


@dataclass
class GraspPlan:
    """What the executor needs for one grasp.

    Attributes:
        opposition: the OS name.
        hand_pos: (3,) hand-base position at the grasp; hand_quat: (4,) its orientation.
        approach: (3,) unit vector along which the hand comes in (world), ending at hand_pos.
        approach_distance: length (m) of the straight approach.
        open_q: (16,) hand targets during approach; close_q: (16,) targets at closure.
        close_pos: (3,) hand-base position reached at the end of the closure (the hand moves
            there while the fingers close); ``None`` keeps ``hand_pos``.
    """

    opposition: str
    hand_pos: np.ndarray
    hand_quat: np.ndarray
    approach: np.ndarray
    approach_distance: float
    open_q: np.ndarray
    close_q: np.ndarray
    close_pos: np.ndarray | None = None


def box_yaw(obj: ObjectSpec, obj_yaw: float) -> float:
    """Hand yaw that aligns the grasp with a box face (within +-45 deg); 0 for round objects."""
    if obj.kind != "box":
        return 0.0
    return float((obj_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


#: Roll (rad, about the finger axis) of the top-down pose while the ring holds an f4 object:
#: tilts the palm so that the hooked object leans toward the palm centre instead of rolling
#: off the ring's outer edge.
F4_HELD_ROLL = 0.3


def top_rot(obj: ObjectSpec, yaw: float, ring_hook: bool) -> np.ndarray:
    # Kept for every later top-down grasp: turning back to roll 0 drops the hooked object.
    roll = F4_HELD_ROLL if ring_hook else 0.0
    return rot_z(box_yaw(obj, yaw)) @ R_TOP @ rot_z(roll)


#: Index j1 (rad) above which a busy index counts as a straight-down clamp finger.
F1_STRAIGHT_INDEX_J1 = 1.3


def straight_down(hand_q: np.ndarray, finger: str) -> bool:
    """Whether ``finger`` stands straight down (an f2/f3 clamp finger), not curled (f1's index),
    from its measured j1."""
    return bool(hand_q[FINGER_JOINTS[finger][1]] > F1_STRAIGHT_INDEX_J1)


#: Margin (m) between the lowest point of an object already in hand and the table top at the
#: grasp height of a later top-down stage.
HELD_CLEARANCE = 0.002


def rot_y(angle: float) -> np.ndarray:
    """Rotation about y; on the right of the top-down palm rotation a pitch that tilts the
    fingers (palm +z) down."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
