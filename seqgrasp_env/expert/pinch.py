"""The f1 thumb-index pinch, top-down (paper Sec. "Dataset Curation")."""

from __future__ import annotations

import numpy as np

from seqgrasp_env.expert.clamp import CLAMP_HAND_Z, CLAMP_MAX_DEPTH, finger_y0
from seqgrasp_env.expert.grasp_plan import (
    HELD_CLEARANCE,
    TIP_RADIUS,
    GraspPlan,
    held_drop,
    rot_z,
    set_finger,
    straight_down,
    top_rot,
)
from seqgrasp_env.expert.hand_fk import fingertips_in_palm
from seqgrasp_env.kinematics import mat_to_quat
from seqgrasp_env.models.allegro import JOINT_RANGES
from seqgrasp_env.objects import ObjectSpec

#: Interpolation endpoints of the pinch (feasibility study: closed index
#: ~(0, 0.7-0.9, 0.6, 0.6-0.7), thumb ~(0.9-1.0, 0.6-0.7, 0.55-0.6, 0.6-0.7)).
F1_INDEX_OPEN, F1_INDEX_CLOSED = np.array([0.0, 0.2, 0.1, 0.1]), np.array([0.0, 1.0, 0.75, 0.8])
F1_THUMB_OPEN, F1_THUMB_CLOSED = np.array([0.95, 0.3, 0.1, 0.1]), np.array([1.0, 0.8, 0.7, 0.8])
F1_SQUEEZE = 0.012  #: extra tip closure (m) past contact, turned into servo force


def _f1_q(s: float, base_q: np.ndarray) -> np.ndarray:
    q = base_q.copy()
    set_finger(q, "index", F1_INDEX_OPEN + s * (F1_INDEX_CLOSED - F1_INDEX_OPEN))
    set_finger(q, "thumb", F1_THUMB_OPEN + s * (F1_THUMB_CLOSED - F1_THUMB_OPEN))
    return np.clip(q, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])


def _pinch_gap(q: np.ndarray, a: int, b: int) -> tuple[float, np.ndarray]:
    tips = fingertips_in_palm(q)
    return float(np.linalg.norm(tips[a] - tips[b])), 0.5 * (tips[a] + tips[b])


def _solve_closure(qfun, base_q, width: float, a: int, b: int, s_max: float = 1.6):
    """Find s where the tip gap equals ``width`` + 2 tip radii; returns (s_contact, midpoint)."""
    target = width + 2 * TIP_RADIUS
    grid = np.linspace(0.0, s_max, 81)
    gaps = np.array([_pinch_gap(qfun(s, base_q), a, b)[0] for s in grid])
    below = np.flatnonzero(gaps <= target)
    s_c = grid[below[0]] if below.size else grid[-1]
    return float(s_c), _pinch_gap(qfun(s_c, base_q), a, b)[1]


F1_INDEX_AXIS_Z = 0.0149  #: palm-z of a straight-down index (hand FK)
F1_INDEX_HALF = 0.012  #: half-thickness of the index tip capsule
F1_FIXED_MAX_DEPTH = 0.105  #: deepest object centre (palm-x) the thumb/index pinch reaches
F1_FIXED_MIN_HAND_Z = 0.136  #: the straight index tip (0.131 below the palm) clears the table
#: Clearance (m) between the object and the straight index during the approach: the descending
#: index tip otherwise catches a flat top's rim (cylinders, boxes) and shoves the object along
#: the fingers; the thumb's sweep then presses it onto the index.
F1_FIXED_CLEAR = 0.006


def _thumb_tip(s: float, base_q: np.ndarray) -> np.ndarray:
    return fingertips_in_palm(_f1_q(s, base_q))[0]


def _plan_f1_fixed_index(
    obj: ObjectSpec,
    pos: np.ndarray,
    rot: np.ndarray,
    base_q: np.ndarray,
    hand_q: np.ndarray,
    held_points: np.ndarray | None,
) -> GraspPlan:
    """Thumb pinches the object against a straight-down index that holds an f2 object.

    The index's inner (-y) side is taken by the f2 object, so the object sits at the index's
    outer/wrist corner and the thumb, sweeping from palm (+y, -z) toward the index, presses it
    onto the index's capsule. The hand stays high enough that the f2 object clears the table.
    """
    w = obj.size[0] if obj.kind == "box" else obj.half_width
    hand_z = max(CLAMP_HAND_Z, held_drop(rot, held_points) + HELD_CLEARANCE)
    # The index tip and the thumb must reach the object's middle: if the held objects hang
    # lower than that, they are let down onto the table (they slide up in the grip a little).
    hand_z = max(min(hand_z, obj.half_height + F1_FIXED_MAX_DEPTH), F1_FIXED_MIN_HAND_Z)
    depth = hand_z - obj.half_height
    d_c = min(depth, CLAMP_MAX_DEPTH)
    axis = np.array([finger_y0("index") + d_c * np.sin(hand_q[0]), F1_INDEX_AXIS_Z])
    grid = np.linspace(0.0, 1.6, 81)
    yz = np.array([_thumb_tip(g, base_q)[1:] for g in grid])
    dist = np.linalg.norm(yz - axis, axis=1)

    def s_at(width: float) -> float:
        below = np.flatnonzero(dist <= width + TIP_RADIUS + F1_INDEX_HALF)
        return float(grid[below[0]] if below.size else grid[-1])

    s_c = s_at(2 * w)
    s_g = s_at(max(2 * w - F1_SQUEEZE, 0.0))
    k = int(np.argmin(np.abs(grid - s_c)))
    u = (yz[k] - axis) / max(dist[k], 1e-9)
    c_yz = axis + u * (w + F1_INDEX_HALF + F1_FIXED_CLEAR)
    p_obj = np.array([depth, c_yz[0], c_yz[1]])
    # Held objects that would still reach the table: roll the index side down first.
    return _top_down_f1(rot, pos, p_obj, held_points, base_q, s_g)


def plan_f1(
    obj: ObjectSpec,
    pos: np.ndarray,
    yaw: float,
    base_q: np.ndarray,
    busy: set[str] = frozenset(),
    hand_q: np.ndarray | None = None,
    held_points: np.ndarray | None = None,
    ring_hook: bool = False,
) -> GraspPlan:
    """Thumb-index pinch, top-down; ``ring_hook``: the ring holds an f4 object."""
    rot = top_rot(obj, yaw, ring_hook)
    hand_q = base_q if hand_q is None else hand_q
    if "index" in busy and straight_down(hand_q, "index"):
        return _plan_f1_fixed_index(obj, pos, rot, base_q, hand_q, held_points)
    # The pinch axis runs along the hand's fingers, i.e. the box's x extent after alignment.
    width = 2 * (obj.size[0] if obj.kind == "box" else obj.half_width)
    s_c, mid = _solve_closure(_f1_q, base_q, width, 0, 1)
    # Squeeze: close further until the gap shrinks by F1_SQUEEZE.
    s_g, _ = _solve_closure(_f1_q, base_q, max(width - F1_SQUEEZE, 0.0), 0, 1)
    return _top_down_f1(rot, pos, mid, held_points, base_q, s_g)


def _top_down_f1(rot, pos, contact, held_points, base_q, s_g: float) -> GraspPlan:
    """The f1 plan that puts the hand-frame point ``contact`` on the object at ``pos``, rolled
    first so held objects clear the table; approach straight down, 10 cm."""
    rot = _roll_to_clear(rot, pos, contact, held_points)
    return GraspPlan(
        "f1",
        pos - rot @ contact,
        mat_to_quat(rot),
        np.array([0.0, 0.0, -1.0]),
        0.10,
        _f1_q(0.0, base_q),
        _f1_q(s_g, base_q),
    )


#: Rolls (rad, about the finger axis; negative = index side down) tried, in order, for a pinch
#: whose held objects would otherwise reach the table: an f3 object hangs ~4 cm below the
#: pinch point, and rolling the index side down lowers the pinch relative to it.
F1_CLEAR_ROLLS = (0.0, -0.15, -0.3, -0.45, -0.6, -0.75)


def _roll_to_clear(
    rot: np.ndarray, pos: np.ndarray, grip: np.ndarray, held_points: np.ndarray | None
) -> np.ndarray:
    """The first roll of :data:`F1_CLEAR_ROLLS` at which the held objects clear the table with
    the palm-frame point ``grip`` at the object centre ``pos``; else the roll with most room."""
    best, best_room = rot, -np.inf
    for roll in F1_CLEAR_ROLLS:
        r = rot @ rot_z(roll)
        room = (pos - r @ grip)[2] - held_drop(r, held_points) - HELD_CLEARANCE
        if room >= 0.0:
            return r
        if room > best_room:
            best, best_room = r, room
    return best
