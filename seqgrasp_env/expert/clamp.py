"""The f2 / f3 two-finger clamp, top-down, and f2 beside an f1 pinch (pitched clamp)."""

from __future__ import annotations

import numpy as np

from seqgrasp_env.expert.grasp_plan import (
    HELD_CLEARANCE,
    GraspPlan,
    held_drop,
    rot_y,
    set_finger,
    straight_down,
    top_rot,
)
from seqgrasp_env.expert.hand_fk import fingertips_in_palm, link_centres_in_palm
from seqgrasp_env.kinematics import mat_to_quat
from seqgrasp_env.models.allegro import JOINT_RANGES
from seqgrasp_env.objects import ObjectSpec
from seqgrasp_env.opposition import FINGER_JOINTS
from seqgrasp_env.spaces import HAND_DOF

#: Fingers straight down (j1 = pi/2, j2 = j3 = 0): only then does j0 act as a scissor whose
#: axis runs along the finger (docs/design.md "Feasibility study").
CLAMP_J1 = 1.57
#: Gap between the parallel finger boxes at j0 = 0 (measured with mj_geomDistance on the hand
#: model: 1.67 cm between the boxes, 2.1 cm between the narrower tip capsules).
CLAMP_GAP_BOX, CLAMP_GAP_TIP = 0.0167, 0.021
CLAMP_TIP_DEPTH = 0.100  #: palm-x depth below which the tip capsules do the clamping
CLAMP_HAND_Z = 0.140  #: palm height: the tip capsules' lowest point 0.133 m below the palm
CLAMP_OPEN_MARGIN = 0.22  #: j0 opening (rad) past the contact angle during the approach
CLAMP_TIGHT_MARGIN = 0.03  #: opening of a finger that must stay close to its held neighbour
CLAMP_SQUEEZE = 0.10  #: j0 closure (rad) past the contact angle (feasibility study: ~0.1)
CLAMP_MAX_DEPTH = 0.120  #: deepest contact used for the contact angle (m)
#: (upper finger, lower finger) in palm y: the upper opens with +j0, the lower with -j0.
CLAMP_FINGERS = {"f2": ("index", "middle"), "f3": ("middle", "ring")}


def _clamp_q(
    base_q: np.ndarray, fingers: tuple[str, ...], j0: tuple[float, ...], j1: float = CLAMP_J1
) -> np.ndarray:
    q = base_q.copy()
    for f, a in zip(fingers, j0, strict=True):
        set_finger(q, f, [a, j1, 0.0, 0.0])
    return np.clip(q, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])


def _clamp_centre(fingers: tuple[str, str]) -> np.ndarray:
    """Palm-frame (y, z) midway between the two straight-down fingers at j0 = 0."""
    q = _clamp_q(np.zeros(HAND_DOF), fingers, (0.0, 0.0))
    tips = fingertips_in_palm(q)
    idx = [("thumb", "index", "middle", "ring").index(f) for f in fingers]
    return 0.5 * (tips[idx[0]] + tips[idx[1]])


#: Centre-to-centre spacing of neighbouring straight-down fingers (FK of the hand model) and the
#: half-thickness of a finger's box link / tip capsule (spacing minus the gaps above, halved).
CLAMP_SPACING = 0.0449
CLAMP_HALF_BOX, CLAMP_HALF_TIP = 0.0141, 0.012
#: Clearance (m) between a new object and a busy (fixed) clamp finger during the approach; the
#: free finger then pushes the object onto the fixed one.
CLAMP_FIXED_CLEAR = 0.003


# ------------------------------------------------- f2 beside an f1 pinch: pitched clamp
#: With the index curled around an f1 object, the object sits under the index tip, 10 cm below
#: the palm, exactly in the index-middle clamp gap, and the symmetric clamp plan overlaps it
#: (docs/methods/expert.md). The target goes instead beside the curled index's distal link,
#: higher up the finger and nearer its tip, where the pinched object is not; the bent middle
#: presses it onto the index's inner face, and the hand pitches its fingers down until the
#: pinched object (now beside the target, not below it) clears the table.
#: Where along the index the target's centre goes: 0 = medial link centre, 1 = distal link
#: centre, 1.5 = half a link further toward the tip (dev trials from training-bank starts, f1->f2,
#: 40 + 80 per value: 0 17/40, 0.5 27/40, 1.0 36/40 + 76/80, 1.5 38/40 + 77/80, 2.0 76/80).
F2P_ALONG = 1.5
F2P_MIDDLE_J1 = 1.2  #: middle bent so its medial/distal links line up with the curled index
F2P_CLEAR = 0.003  #: gap between target and index face at the end of the approach
F2P_SQUEEZE = 0.15  #: middle j0 closure (rad) past contact
F2P_PITCHES = np.radians(np.arange(0.0, 75.0, 5.0))
FINGER_HALF_WIDTH = 0.014  #: half-width (palm y) of a finger's box links


def _plan_f2_beside_pinch(
    obj: ObjectSpec,
    pos: np.ndarray,
    rot: np.ndarray,
    base_q: np.ndarray,
    hand_q: np.ndarray,
    held_points: np.ndarray,
) -> GraspPlan | None:
    """f2 with a curled (f1) index: the middle presses the target onto the index's inner face
    above the pinched object, the hand pitched; ``None`` if no pitch of :data:`F2P_PITCHES`
    keeps the held objects above the table."""
    w = obj.size[1] if obj.kind == "box" else obj.half_width
    links = link_centres_in_palm(hand_q, "index")
    xz = links[1, [0, 2]] + F2P_ALONG * (links[2, [0, 2]] - links[1, [0, 2]])
    face = float(links[1:3, 1].min()) - FINGER_HALF_WIDTH
    p_obj = np.array([xz[0], face - w - F2P_CLEAR, xz[1]])
    # middle: its face at the target's -y side at the contact depth (j0 swings the bent finger
    # about the palm z axis, y = depth * sin j0)
    y_mid = p_obj[1] - w - FINGER_HALF_WIDTH + F2P_CLEAR
    th_c = float(np.arcsin(np.clip(y_mid / p_obj[0], -1.0, 1.0)))
    q_open = _clamp_q(base_q, ("middle",), (th_c - 2 * CLAMP_OPEN_MARGIN,), j1=F2P_MIDDLE_J1)
    q_close = _clamp_q(base_q, ("middle",), (th_c + F2P_SQUEEZE,), j1=F2P_MIDDLE_J1)
    # Only the held objects are kept off the table. A test that every fingertip clears it too
    # would refuse 272 of the 590 such plans of the collection of manifest 56d12f1a4982, whose
    # f1->f2 trials succeed 95 % of the time with this one.
    for pitch in F2P_PITCHES:
        r = rot @ rot_y(pitch)
        hand_z = float(-(r @ p_obj)[2]) + obj.half_height
        if held_drop(r, held_points) + HELD_CLEARANCE <= hand_z:
            hand_pos = pos - r @ p_obj
            return GraspPlan(
                "f2", hand_pos, mat_to_quat(r), np.array([0.0, 0.0, -1.0]), 0.10, q_open, q_close
            )
    return None


def finger_y0(finger: str) -> float:
    return {"index": CLAMP_SPACING, "middle": 0.0, "ring": -CLAMP_SPACING}[finger]


def plan_clamp(
    opposition: str,
    obj: ObjectSpec,
    pos: np.ndarray,
    yaw: float,
    base_q: np.ndarray,
    busy: set[str] = frozenset(),
    hand_q: np.ndarray | None = None,
    held_points: np.ndarray | None = None,
    ring_hook: bool = False,
) -> GraspPlan:
    """Two-finger clamp; a clamp finger that holds an earlier object stays where it is.

    ``hand_q`` are the measured hand joint angles (the busy finger rests at its contact angle,
    not at its target); ``held_points`` are the surface points (palm frame) of the objects
    already in hand, so the hand stays high enough that they clear the table.
    """
    fingers = CLAMP_FINGERS[opposition]
    hand_q = base_q if hand_q is None else hand_q
    rot = top_rot(obj, yaw, ring_hook)
    # The fingers clamp along palm y = the box's y extent after alignment.
    w = obj.size[1] if obj.kind == "box" else obj.half_width
    centre = _clamp_centre(fingers)
    hand_z = max(
        CLAMP_HAND_Z, 2 * obj.half_height + 0.03, held_drop(rot, held_points) + HELD_CLEARANCE
    )
    depth = hand_z - obj.half_height  # palm-x depth of the object centre
    d_c = min(depth, CLAMP_MAX_DEPTH)
    # A busy finger curled for another OS (f1's index) keeps the symmetric plan.
    fixed = [f for f in fingers if f in busy and straight_down(hand_q, f)]
    if len(fixed) == 2:
        raise ValueError(f"{opposition}: both clamp fingers hold earlier objects")
    if fixed:
        th = float(hand_q[FINGER_JOINTS[fixed[0]][0]])
        y_obj, open_q, close_q = _one_sided_clamp(fingers, fixed[0], th, w, d_c, base_q)
    else:
        y_obj = centre[1]
        tight = opposition == "f2" and "ring" in busy
        open_q, close_q = _symmetric_clamp(fingers, w, d_c, base_q, tight)
    p_obj = np.array([depth, y_obj, centre[2]])
    hand_pos = pos - rot @ p_obj
    return GraspPlan(
        opposition, hand_pos, mat_to_quat(rot), np.array([0.0, 0.0, -1.0]), 0.10, open_q, close_q
    )


def _contact_half(d_c: float) -> tuple[float, float]:
    """(gap at j0 = 0, half-thickness) of the finger parts that touch at contact depth ``d_c``:
    the tip capsules below :data:`CLAMP_TIP_DEPTH`, the box links above."""
    if d_c > CLAMP_TIP_DEPTH:
        return CLAMP_GAP_TIP, CLAMP_HALF_TIP
    return CLAMP_GAP_BOX, CLAMP_HALF_BOX


def _one_sided_clamp(
    fingers: tuple[str, str], f: str, th: float, w: float, d_c: float, base_q: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """One-sided clamp: the object comes down beside the fixed finger ``f`` (at its measured
    angle ``th``) and the free finger alone sweeps it onto the fixed one. Returns the object's
    palm y and the open / close hand targets."""
    _, half = _contact_half(d_c)
    up, lo = fingers
    side = d_c * np.sin(th) + finger_y0(f)
    if f == up:
        y_obj = side - half - w - CLAMP_FIXED_CLEAR
        s_c = (y_obj - w - half - finger_y0(lo) + CLAMP_FIXED_CLEAR) / d_c
        th_c = float(np.arcsin(np.clip(s_c, -1.0, 1.0)))
        open_q = _clamp_q(base_q, (lo,), (th_c - 2 * CLAMP_OPEN_MARGIN,))
        close_q = _clamp_q(base_q, (lo,), (th_c + 2 * CLAMP_SQUEEZE,))
    else:
        y_obj = side + half + w + CLAMP_FIXED_CLEAR
        s_c = (y_obj + w + half - finger_y0(up) - CLAMP_FIXED_CLEAR) / d_c
        th_c = float(np.arcsin(np.clip(s_c, -1.0, 1.0)))
        open_q = _clamp_q(base_q, (up,), (th_c + 2 * CLAMP_OPEN_MARGIN,))
        close_q = _clamp_q(base_q, (up,), (th_c - 2 * CLAMP_SQUEEZE,))
    return y_obj, open_q, close_q


def _symmetric_clamp(
    fingers: tuple[str, str], w: float, d_c: float, base_q: np.ndarray, tight: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Both fingers open by the contact angle plus a margin and close past it. ``tight``: the
    ring holds an f4 object right beside the middle finger, so the middle comes down just
    outside the contact angle and the index alone sweeps the wider opening."""
    gap, _ = _contact_half(d_c)
    theta_c = float(np.arcsin(np.clip((2 * w - gap) / (2 * d_c), -1.0, 1.0)))
    open_up = open_lo = theta_c + CLAMP_OPEN_MARGIN
    if tight:
        open_lo = theta_c + CLAMP_TIGHT_MARGIN
        open_up = theta_c + 2 * CLAMP_OPEN_MARGIN - CLAMP_TIGHT_MARGIN
    close_a = theta_c - CLAMP_SQUEEZE
    open_q = _clamp_q(base_q, fingers, (open_up, -open_lo))
    close_q = _clamp_q(base_q, fingers, (close_a, -close_a))
    return open_q, close_q


def plan_f2(obj, pos, yaw, base_q, busy=frozenset(), **kw) -> GraspPlan:
    hand_q, held = kw.get("hand_q"), kw.get("held_points")
    if (
        "index" in busy
        and hand_q is not None
        and not straight_down(hand_q, "index")
        and held is not None
        and len(held)
    ):
        # the index is curled around an f1 object: clamp beside it, higher up the index
        rot = top_rot(obj, yaw, kw.get("ring_hook", False))
        plan = _plan_f2_beside_pinch(obj, pos, rot, base_q, hand_q, held)
        if plan is not None:
            return plan
    return plan_clamp("f2", obj, pos, yaw, base_q, busy, **kw)


def plan_f3(obj, pos, yaw, base_q, busy=frozenset(), **kw) -> GraspPlan:
    return plan_clamp("f3", obj, pos, yaw, base_q, busy, **kw)
