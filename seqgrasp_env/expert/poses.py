"""Pose(b, f_k): heuristic grasp poses from the object's dimensions and the hand's geometry.

Paper Sec. "Dataset Curation": a top-down approach for the finger-finger OSes f1, f2, f3 and a
side approach for the ring-palm OS f4. Starting points for every number are the feasibility
study (docs/design.md "Feasibility study"); the tuning is recorded next to each constant.

The heuristics live in one module per approach: :mod:`~seqgrasp_env.expert.pinch` (f1),
:mod:`~seqgrasp_env.expert.clamp` (f2, f3), the ring hook (f4) here; the shared frames and the
:class:`GraspPlan` record in :mod:`~seqgrasp_env.expert.grasp_plan`. :func:`plan_grasp` picks
one by OS; the planners' names are re-exported here.
"""

from __future__ import annotations

import numpy as np

from seqgrasp_env.expert.clamp import (  # noqa: F401  (re-exported)
    CLAMP_FINGERS,
    finger_y0,
    plan_clamp,
    plan_f2,
    plan_f3,
)
from seqgrasp_env.expert.grasp_plan import (  # noqa: F401  (re-exported)
    HELD_CLEARANCE,
    R_TOP,
    TIP_RADIUS,
    GraspPlan,
    box_yaw,
    held_drop,
    rot_y,
    rot_z,
    set_finger,
)
from seqgrasp_env.expert.pinch import (  # noqa: F401  (re-exported)
    F1_CLEAR_ROLLS,
    F1_FIXED_CLEAR,
    F1_INDEX_AXIS_Z,
    F1_INDEX_HALF,
    _roll_to_clear,
    plan_f1,
)
from seqgrasp_env.kinematics import mat_to_quat
from seqgrasp_env.objects import ObjectSpec
from seqgrasp_env.opposition import FINGER_JOINTS, busy_fingers

#: The former private name of :func:`finger_y0` (tests and notes use it).
_finger_y0 = finger_y0

# ---------------------------------------------------------------- f4: ring hooks into the palm
#: Side orientation: palm +x (normal) -> world +y, palm +y (index side) -> world +z, palm +z
#: (fingers) -> world +x: the top-down pose rolled 90 deg about the finger axis, so the ring is
#: the lowest finger. Yawed about world z to align with a box face. Damped-least-squares IK
#: reaches the table area for palm yaws 20-120 deg; palm-normal +y is 90 deg.
R_SIDE = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: Palm height during the approach: the straight ring splays 5 deg, its tip capsule's lowest
#: point is 0.067 m below the palm origin (feasibility study: ~7 cm, lower and it hits the table).
F4_HAND_Z = 0.071
#: Palm-y (world height below the palm) of the curled ring's plane: the hand sinks while the
#: ring curls so that the ring closes at the object's centre height (a sphere hooked above
#: its equator rolls out of the hook when the hand later turns top-down).
F4_RING_PLANE = 0.044
F4_CLOSE_Z = (0.062, 0.09)  #: bounds of the palm height at closure
F4_RING_OPEN = np.array([0.0, -0.1, 0.0, 0.0])
F4_RING_CLOSED = np.array([0.0, 1.4, 1.4, 1.2])
F4_CLEAR = np.array([0.0, -0.19, 0.0, 0.0])  #: index/middle bent back out of the way
F4_THUMB_PARK = np.array([0.263, 0.0, 0.0, 0.0])
F4_PALM_FACE = 0.0111  #: palm-x of the palmar face
F4_STANDOFF = 0.004  #: gap between object and palm face at the end of the approach
F4_Z = -0.005  #: palm-z (along the fingers) of the object centre, relative to -w
F4_APPROACH = 0.08


#: An object held by the straight-down index/middle (f2) sticks out up to ~15 cm in front of the
#: palm face, at the target's height: the usual approach along the palm normal from 8 cm away
#: would sweep it through the target. With a held point further out than this (palm x, m) the
#: hand comes down from above instead.
F4_HELD_FRONT = 0.06


def plan_f4(
    obj: ObjectSpec,
    pos: np.ndarray,
    yaw: float,
    base_q: np.ndarray,
    busy: set[str] = frozenset(),
    held_points: np.ndarray | None = None,
) -> GraspPlan:
    w = obj.size[1] if obj.kind == "box" else obj.half_width
    z_close = float(np.clip(obj.half_height + F4_RING_PLANE, *F4_CLOSE_Z))
    z_app = max(z_close, F4_HAND_Z)
    p_obj = np.array([F4_PALM_FACE + w + F4_STANDOFF, obj.half_height - z_app, F4_Z - w])
    rot = rot_z(box_yaw(obj, yaw)) @ R_SIDE
    hand_pos = pos - rot @ p_obj
    close_pos = hand_pos.copy()
    close_pos[2] = z_close
    approach = rot[:, 0].copy()
    if held_points is not None and len(held_points) and np.max(held_points[:, 0]) > F4_HELD_FRONT:
        approach = np.array([0.0, 0.0, -1.0])
    open_q = base_q.copy()
    for f in ("index", "middle"):
        if f not in busy:
            set_finger(open_q, f, F4_CLEAR)
    if "thumb" not in busy:
        set_finger(open_q, "thumb", F4_THUMB_PARK)
    close_q = open_q.copy()
    set_finger(open_q, "ring", F4_RING_OPEN)
    set_finger(close_q, "ring", F4_RING_CLOSED)
    return GraspPlan(
        "f4", hand_pos, mat_to_quat(rot), approach, F4_APPROACH, open_q, close_q, close_pos
    )


def plan_grasp(
    opposition: str,
    obj: ObjectSpec,
    pos: np.ndarray,
    yaw: float,
    start_q: np.ndarray,
    history: list[str],
    hand_q: np.ndarray | None = None,
    held_points: np.ndarray | None = None,
) -> GraspPlan:
    """Pose(b, f_k): the grasp plan of OS ``opposition`` for ``obj`` resting at ``pos``/``yaw``.

    Fingers that hold earlier objects (``history``) keep their joint targets from ``start_q``.
    ``hand_q`` (measured hand joint angles) and ``held_points`` (surface points of the held
    objects in the palm frame) let the top-down planners work around the fingers and objects
    in hand.
    """
    planners = {"f1": plan_f1, "f2": plan_f2, "f3": plan_f3, "f4": plan_f4}
    if opposition not in planners:
        raise ValueError(
            f"no grasp heuristic for OS {opposition!r} yet; available: {sorted(planners)}"
        )
    busy = busy_fingers(history)
    kw = {"held_points": held_points}
    if opposition in ("f1", "f2", "f3"):  # the top-down planners
        kw.update(
            hand_q=None if hand_q is None else np.asarray(hand_q, float), ring_hook="f4" in history
        )
    plan = planners[opposition](
        obj, np.asarray(pos, float), yaw, np.asarray(start_q, float).copy(), busy, **kw
    )
    for f in busy:
        for q in (plan.open_q, plan.close_q):
            set_finger(q, f, start_q[list(FINGER_JOINTS[f])])
    return plan
