"""Pose(b, f_k): heuristic grasp poses from the object's dimensions and the hand's geometry.

Paper Sec. "Dataset Curation": a top-down approach for the finger-finger OSes f1, f2, f3 and a
side approach for the ring-palm OS f4. Starting points for every number are the feasibility
study (docs/design.md "Feasibility study"); the tuning is recorded next to each constant.

Frames: the hand base is the palm frame origin. In the top-down orientation the palm normal
(palm +x) points to world -z and the fingers (palm +z) along world +x, turned by a yaw about
world z that aligns the grasp with a box face. A palm-frame point p lands at
``hand_pos + R @ p`` in the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from seqgrasp_env.expert.hand_fk import fingertips_in_palm, link_centres_in_palm
from seqgrasp_env.kinematics import mat_to_quat
from seqgrasp_env.models.allegro import JOINT_RANGES
from seqgrasp_env.objects import ObjectSpec
from seqgrasp_env.opposition import FINGER_JOINTS, busy_fingers
from seqgrasp_env.spaces import HAND_DOF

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


def _set_finger(q: np.ndarray, finger: str, values) -> None:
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


def _box_yaw(obj: ObjectSpec, obj_yaw: float) -> float:
    """Hand yaw that aligns the grasp with a box face (within +-45 deg); 0 for round objects."""
    if obj.kind != "box":
        return 0.0
    return float((obj_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


# ---------------------------------------------------------------- f1: thumb-index pinch
#: Interpolation endpoints of the pinch (feasibility study: closed index ~(0, 0.7-0.9, 0.6, 0.6-0.7),
#: thumb ~(0.9-1.0, 0.6-0.7, 0.55-0.6, 0.6-0.7)).
F1_INDEX_OPEN, F1_INDEX_CLOSED = np.array([0.0, 0.2, 0.1, 0.1]), np.array([0.0, 1.0, 0.75, 0.8])
F1_THUMB_OPEN, F1_THUMB_CLOSED = np.array([0.95, 0.3, 0.1, 0.1]), np.array([1.0, 0.8, 0.7, 0.8])
F1_SQUEEZE = 0.012  #: extra tip closure (m) past contact, turned into servo force


def _f1_q(s: float, base_q: np.ndarray) -> np.ndarray:
    q = base_q.copy()
    _set_finger(q, "index", F1_INDEX_OPEN + s * (F1_INDEX_CLOSED - F1_INDEX_OPEN))
    _set_finger(q, "thumb", F1_THUMB_OPEN + s * (F1_THUMB_CLOSED - F1_THUMB_OPEN))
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


#: Roll (rad, about the finger axis) of the top-down pose while the ring holds an f4 object:
#: tilts the palm so that the hooked object leans toward the palm centre instead of rolling
#: off the ring's outer edge.
F4_HELD_ROLL = 0.3


def _top_rot(obj: ObjectSpec, yaw: float, ring_hook: bool) -> np.ndarray:
    # Kept for every later top-down grasp: turning back to roll 0 drops the hooked object.
    roll = F4_HELD_ROLL if ring_hook else 0.0
    return rot_z(_box_yaw(obj, yaw)) @ R_TOP @ rot_z(roll)


#: Index j1 (rad) above which a busy index counts as a straight-down clamp finger.
F1_STRAIGHT_INDEX_J1 = 1.3


def _straight_down(hand_q: np.ndarray, finger: str) -> bool:
    """Whether ``finger`` stands straight down (an f2/f3 clamp finger), not curled (f1's index),
    from its measured j1."""
    return bool(hand_q[FINGER_JOINTS[finger][1]] > F1_STRAIGHT_INDEX_J1)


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
    axis = np.array([_finger_y0("index") + d_c * np.sin(hand_q[0]), F1_INDEX_AXIS_Z])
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
    rot = _roll_to_clear(rot, pos, p_obj, held_points)
    hand_pos = pos - rot @ p_obj
    return GraspPlan(
        "f1",
        hand_pos,
        mat_to_quat(rot),
        np.array([0.0, 0.0, -1.0]),
        0.10,
        _f1_q(0.0, base_q),
        _f1_q(s_g, base_q),
    )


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
    rot = _top_rot(obj, yaw, ring_hook)
    hand_q = base_q if hand_q is None else hand_q
    if "index" in busy and _straight_down(hand_q, "index"):
        return _plan_f1_fixed_index(obj, pos, rot, base_q, hand_q, held_points)
    # The pinch axis runs along the hand's fingers, i.e. the box's x extent after alignment.
    width = 2 * (obj.size[0] if obj.kind == "box" else obj.half_width)
    s_c, mid = _solve_closure(_f1_q, base_q, width, 0, 1)
    # Squeeze: close further until the gap shrinks by F1_SQUEEZE.
    s_g, _ = _solve_closure(_f1_q, base_q, max(width - F1_SQUEEZE, 0.0), 0, 1)
    rot = _roll_to_clear(rot, pos, mid, held_points)
    hand_pos = pos - rot @ mid
    return GraspPlan(
        "f1",
        hand_pos,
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


# ---------------------------------------------------------------- f2 / f3: two-finger clamp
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
    for f, a in zip(fingers, j0):
        _set_finger(q, f, [a, j1, 0.0, 0.0])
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
#: Margin (m) between the lowest point of an object already in hand and the table top at the
#: grasp height of a later top-down stage.
HELD_CLEARANCE = 0.002


# ------------------------------------------------- f2 beside an f1 pinch: pitched clamp
#: With the index curled around an f1 object, the object sits under the index tip, 10 cm below
#: the palm, exactly in the index-middle clamp gap, and the symmetric clamp plan overlaps it
#: (docs/expert_success.md). The target goes instead beside the curled index's distal link,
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


def rot_y(angle: float) -> np.ndarray:
    """Rotation about y; on the right of the top-down palm rotation a pitch that tilts the
    fingers (palm +z) down."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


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


def _finger_y0(finger: str) -> float:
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
    rot = _top_rot(obj, yaw, ring_hook)
    # The fingers clamp along palm y = the box's y extent after alignment.
    w = obj.size[1] if obj.kind == "box" else obj.half_width
    centre = _clamp_centre(fingers)
    hand_z = max(
        CLAMP_HAND_Z, 2 * obj.half_height + 0.03, held_drop(rot, held_points) + HELD_CLEARANCE
    )
    depth = hand_z - obj.half_height  # palm-x depth of the object centre
    d_c = min(depth, CLAMP_MAX_DEPTH)
    gap = CLAMP_GAP_TIP if d_c > CLAMP_TIP_DEPTH else CLAMP_GAP_BOX
    half = CLAMP_HALF_TIP if d_c > CLAMP_TIP_DEPTH else CLAMP_HALF_BOX
    up, lo = fingers
    y_obj = centre[1]
    # A busy finger curled for another OS (f1's index) keeps the symmetric plan.
    fixed = [f for f in fingers if f in busy and _straight_down(hand_q, f)]
    if len(fixed) == 2:
        raise ValueError(f"{opposition}: both clamp fingers hold earlier objects")
    if fixed:
        # One-sided clamp: the object comes down beside the fixed finger (at its measured
        # angle) and the free finger alone sweeps it onto the fixed one.
        f = fixed[0]
        th = float(hand_q[FINGER_JOINTS[f][0]])
        side = d_c * np.sin(th) + _finger_y0(f)
        if f == up:
            y_obj = side - half - w - CLAMP_FIXED_CLEAR
            s_c = (y_obj - w - half - _finger_y0(lo) + CLAMP_FIXED_CLEAR) / d_c
            th_c = float(np.arcsin(np.clip(s_c, -1.0, 1.0)))
            open_q = _clamp_q(base_q, (lo,), (th_c - 2 * CLAMP_OPEN_MARGIN,))
            close_q = _clamp_q(base_q, (lo,), (th_c + 2 * CLAMP_SQUEEZE,))
        else:
            y_obj = side + half + w + CLAMP_FIXED_CLEAR
            s_c = (y_obj + w + half - _finger_y0(up) - CLAMP_FIXED_CLEAR) / d_c
            th_c = float(np.arcsin(np.clip(s_c, -1.0, 1.0)))
            open_q = _clamp_q(base_q, (up,), (th_c + 2 * CLAMP_OPEN_MARGIN,))
            close_q = _clamp_q(base_q, (up,), (th_c - 2 * CLAMP_SQUEEZE,))
    else:
        theta_c = float(np.arcsin(np.clip((2 * w - gap) / (2 * d_c), -1.0, 1.0)))
        open_up = open_lo = theta_c + CLAMP_OPEN_MARGIN
        if opposition == "f2" and "ring" in busy:
            # The ring holds an f4 object right beside the middle finger: the middle comes
            # down just outside the contact angle and the index alone sweeps the wider opening.
            open_lo = theta_c + CLAMP_TIGHT_MARGIN
            open_up = theta_c + 2 * CLAMP_OPEN_MARGIN - CLAMP_TIGHT_MARGIN
        close_a = theta_c - CLAMP_SQUEEZE
        open_q = _clamp_q(base_q, fingers, (open_up, -open_lo))
        close_q = _clamp_q(base_q, fingers, (close_a, -close_a))
    p_obj = np.array([depth, y_obj, centre[2]])
    hand_pos = pos - rot @ p_obj
    return GraspPlan(
        opposition, hand_pos, mat_to_quat(rot), np.array([0.0, 0.0, -1.0]), 0.10, open_q, close_q
    )


def plan_f2(obj, pos, yaw, base_q, busy=frozenset(), **kw) -> GraspPlan:
    hand_q, held = kw.get("hand_q"), kw.get("held_points")
    if (
        "index" in busy
        and hand_q is not None
        and not _straight_down(hand_q, "index")
        and held is not None
        and len(held)
    ):
        # the index is curled around an f1 object: clamp beside it, higher up the index
        rot = _top_rot(obj, yaw, kw.get("ring_hook", False))
        plan = _plan_f2_beside_pinch(obj, pos, rot, base_q, hand_q, held)
        if plan is not None:
            return plan
    return plan_clamp("f2", obj, pos, yaw, base_q, busy, **kw)


def plan_f3(obj, pos, yaw, base_q, busy=frozenset(), **kw) -> GraspPlan:
    return plan_clamp("f3", obj, pos, yaw, base_q, busy, **kw)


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
    rot = rot_z(_box_yaw(obj, yaw)) @ R_SIDE
    hand_pos = pos - rot @ p_obj
    close_pos = hand_pos.copy()
    close_pos[2] = z_close
    approach = rot[:, 0].copy()
    if held_points is not None and len(held_points) and np.max(held_points[:, 0]) > F4_HELD_FRONT:
        approach = np.array([0.0, 0.0, -1.0])
    open_q = base_q.copy()
    for f in ("index", "middle"):
        if f not in busy:
            _set_finger(open_q, f, F4_CLEAR)
    if "thumb" not in busy:
        _set_finger(open_q, "thumb", F4_THUMB_PARK)
    close_q = open_q.copy()
    _set_finger(open_q, "ring", F4_RING_OPEN)
    _set_finger(close_q, "ring", F4_RING_CLOSED)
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
    objects in the palm frame) let the top-down planners work around the fingers and objects in hand.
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
            _set_finger(q, f, start_q[list(FINGER_JOINTS[f])])
    return plan
