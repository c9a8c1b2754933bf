"""Wonik Allegro right hand (16 DoF) built procedurally with ``mujoco.MjSpec``.

Every number comes from MuJoCo Menagerie's ``wonik_allegro/right_hand.xml`` (equal to Wonik's
``allegro_hand_ros_v4`` xacro for kinematics): body poses, joint axes and ranges, collision
primitives, masses (the diagonal of each inertia; the off-diagonal terms are below 3 % of it).
Servo gains are *not* Menagerie's kp 1 / damping 0.1, which drop 0.2 kg objects in f2/f3
grasps; we use kp 5, damping 0.3, armature 0.002, which held every single-OS grasp in the
feasibility study (docs/design.md "Feasibility study").

Palm frame: +z from the palm toward the fingers, +y toward the index finger, +x the palmar side
(flexion curls the fingers toward +x).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

#: Joint names in qpos / actuator order (official: index, middle, ring, thumb).
JOINT_NAMES: tuple[str, ...] = tuple(f"{f}j{k}" for f in ("ff", "mf", "rf", "th") for k in range(4))

#: Joint ranges (MuJoCo Menagerie wonik_allegro/right_hand.xml), same order as JOINT_NAMES.
_FINGER_RANGES = ((-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618))
_THUMB_RANGES = ((0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719))
JOINT_RANGES = np.array(_FINGER_RANGES * 3 + _THUMB_RANGES, dtype=np.float64)

#: Finger prefixes -> OS finger names (opposition.FINGERS).
FINGER_PREFIX = {"ff": "index", "mf": "middle", "rf": "ring", "th": "thumb"}

#: Distance from the distal frame origin (joint 3) to the fingertip sphere centre
#: along distal z (origin of Menagerie's fingertip mesh, the v4 xacro's fingertip sphere):
#: the "fingertip centre" the FK reference uses.
TIP_OFFSET = {"ff": 0.0267, "mf": 0.0267, "rf": 0.0267, "th": 0.0423}


@dataclass(frozen=True)
class AllegroConfig:
    """Actuation and contact parameters of the hand.

    Defaults: docs/design.md "Feasibility study"."""

    kp: float = 5.0  #: position-servo stiffness, N m / rad
    damping: float = 0.3  #: joint damping, N m s / rad
    armature: float = 0.002  #: reflected rotor inertia, kg m^2
    friction: tuple[float, float, float] = (1.0, 0.01, 1e-4)
    condim: int = 4
    contype: int = 4  #: collision bit of the hand (see scene.py)
    conaffinity: int = 1 | 2 | 4  #: table, objects, the hand itself
    rgba: tuple[float, float, float, float] = (0.15, 0.15, 0.17, 1.0)
    tip_rgba: tuple[float, float, float, float] = (0.92, 0.92, 0.92, 1.0)


def _quat(w, x, y, z) -> list[float]:
    return [w, x, y, z]


# Kinematic tree (Menagerie right_hand.xml): name -> (parent, pos, quat).
_FINGER_BASES = {
    "ff": ((0.0, 0.0435, -0.001542), _quat(0.9990482, -0.0436194, 0, 0)),
    "mf": ((0.0, 0.0, 0.0007), _quat(1, 0, 0, 0)),
    "rf": ((0.0, -0.0435, -0.001542), _quat(0.9990482, 0.0436194, 0, 0)),
}
_THUMB_BASE = ((-0.0182, 0.019333, -0.045987), _quat(0.477714, -0.521334, -0.521334, -0.477714))

# Link chain offsets after the base: (child suffix, pos of child in parent).
_FINGER_CHAIN = (
    ("proximal", (0, 0, 0.0164)),
    ("medial", (0, 0, 0.054)),
    ("distal", (0, 0, 0.0384)),
)
_THUMB_CHAIN = (
    ("proximal", (-0.027, 0.005, 0.0399)),
    ("medial", (0, 0, 0.0177)),
    ("distal", (0, 0, 0.0514)),
)

# Joint axes in each joint's body frame (Menagerie right_hand.xml).
_FINGER_AXES = ((0, 0, 1), (0, 1, 0), (0, 1, 0), (0, 1, 0))
_THUMB_AXES = ((-1, 0, 0), (0, 0, 1), (0, 1, 0), (0, 1, 0))

# Collision boxes: link -> (half-size, pos) (Menagerie right_hand.xml).
_FINGER_BOXES = {
    "base": ((0.0098, 0.01375, 0.0082), (0, 0, 0.0082)),
    "proximal": ((0.0098, 0.01375, 0.027), (0, 0, 0.027)),
    "medial": ((0.0098, 0.01375, 0.0192), (0, 0, 0.0192)),
    "distal": ((0.0098, 0.01375, 0.008), (0, 0, 0.008)),
}
_THUMB_BOXES = {
    "base": ((0.0179, 0.017, 0.02275), (-0.0179, 0.009, 0.0145)),
    "proximal": ((0.0098, 0.01375, 0.00885), (0, 0, 0.00885)),
    "medial": ((0.0098, 0.01375, 0.0257), (0, 0, 0.0257)),
    "distal": ((0.0098, 0.01375, 0.0157), (0, 0, 0.0157)),
}
# Fingertip capsules: (radius, half-length, centre z in distal frame).
_TIP_CAPSULE = {"finger": (0.012, 0.010, 0.019), "thumb": (0.012, 0.008, 0.035)}

# Inertials: link -> (mass, COM, diagonal inertia) (Menagerie right_hand.xml, as MuJoCo 4.0.1
# computes them from its meshes at density 800, legacy inertia mode).
_FINGER_INERTIA = {
    "base": (0.007232, (-0.00078, -0.00001, 0.00828), (7.477e-7, 3.550e-7, 7.065e-7)),
    "proximal": (0.027276, (0, -0.00009, 0.02700), (1.186e-5, 1.128e-5, 2.266e-6)),
    "medial": (0.018464, (-0.00019, -0.00008, 0.02259), (4.285e-6, 3.636e-6, 1.676e-6)),
    "distal": (0.007512, (-0.00052, 0, 0.00725), (7.824e-7, 3.778e-7, 7.421e-7)),
    "tip": (0.006845, (0, 0, 0.02540), (4.558e-7, 4.558e-7, 4.496e-7)),
}
_THUMB_INERTIA = {
    "base": (0.038258, (-0.01792, 0.00802, 0.01231), (9.166e-6, 1.064e-5, 7.217e-6)),
    "proximal": (0.007219, (-0.00078, -0.00001, 0.00810), (7.460e-7, 3.539e-7, 7.052e-7)),
    "medial": (0.022496, (-0.00016, 0.00002, 0.02111), (7.526e-6, 6.583e-6, 2.143e-6)),
    "distal": (0.016334, (0, 0, 0.01308), (2.914e-6, 2.590e-6, 1.357e-6)),
    "tip": (0.006845, (0, 0, 0.04100), (4.558e-7, 4.558e-7, 4.496e-7)),
}
_PALM_INERTIA = (0.351356, (-0.00899, -0.00396, -0.04027), (4.477e-4, 2.611e-4, 2.831e-4))
_PALM_BOX = ((0.0204, 0.0565, 0.0475), (-0.0093, 0, -0.0475))


def _set_inertial(body: mujoco.MjsBody, mass: float, com, diag) -> None:
    body.explicitinertial = True
    body.mass = mass
    body.ipos = list(com)
    body.inertia = list(diag)


def _add_box(body, name, half, pos, cfg: AllegroConfig, rgba=None) -> None:
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=list(pos),
        friction=list(cfg.friction),
        condim=cfg.condim,
        contype=cfg.contype,
        conaffinity=cfg.conaffinity,
        rgba=list(rgba or cfg.rgba),
        mass=0.0,
        group=1,
    )


def add_allegro(
    parent: mujoco.MjsBody,
    spec: mujoco.MjSpec,
    cfg: AllegroConfig = AllegroConfig(),  # noqa: B008  (frozen: immutable)
    pos=(0.0, 0.0, 0.0),
    quat=(1.0, 0.0, 0.0, 0.0),
) -> mujoco.MjsBody:
    """Add the hand under ``parent`` (palm frame at ``pos``/``quat`` in the parent frame).

    Creates bodies ``palm``, ``<f>_base .. <f>_tip``, joints ``<f>j0..3``, actuators
    ``<f>a0..3`` (position servos, ctrlrange = joint range), sites ``<f>_tip_centre`` at the
    fingertip sphere centres and ``palm_centre`` on the palmar face. Returns the palm body.
    """
    palm = parent.add_body(name="palm", pos=list(pos), quat=list(quat))
    _set_inertial(palm, *_PALM_INERTIA)
    _add_box(palm, "palm_collision", *_PALM_BOX, cfg)
    # Centre of the palmar face: the contact patch of the ring-palm OS (f4).
    palm.add_site(name="palm_centre", pos=[0.0111, -0.02, -0.045], size=[0.004], group=4)
    palm.add_site(name="hand_base", pos=[0, 0, 0], size=[0.004], group=4)
    for f in ("ff", "mf", "rf", "th"):
        _add_finger(palm, f, cfg)
    # Explicit excludes of Menagerie's right_hand.xml; parent-child pairs are filtered anyway.
    for other in ("ff_base", "mf_base", "rf_base", "th_base", "th_proximal"):
        spec.add_exclude(bodyname1="palm", bodyname2=other)
    _add_servos(spec, cfg)
    return palm


def _add_finger(palm: mujoco.MjsBody, f: str, cfg: AllegroConfig) -> None:
    """Finger ``f`` (prefix ff/mf/rf/th): base, three links, joints ``<f>j0..3``, the tip."""
    thumb = f == "th"
    base_pos, base_quat = _THUMB_BASE if thumb else _FINGER_BASES[f]
    chain = _THUMB_CHAIN if thumb else _FINGER_CHAIN
    axes = _THUMB_AXES if thumb else _FINGER_AXES
    boxes = _THUMB_BOXES if thumb else _FINGER_BOXES
    inertia = _THUMB_INERTIA if thumb else _FINGER_INERTIA
    body = palm.add_body(name=f"{f}_base", pos=list(base_pos), quat=list(base_quat))
    links = [("base", body)]
    for link, link_pos in chain:
        body = body.add_body(name=f"{f}_{link}", pos=list(link_pos))
        links.append((link, body))
    for k, (link, body) in enumerate(links):
        _set_inertial(body, *inertia[link])
        _add_box(body, f"{f}_{link}_collision", *boxes[link], cfg)
        lo, hi = JOINT_RANGES[4 * list(FINGER_PREFIX).index(f) + k]
        body.add_joint(
            name=f"{f}j{k}",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=list(axes[k]),
            range=[lo, hi],
            damping=cfg.damping,
            armature=cfg.armature,
        )
    _add_tip(links[-1][1], f, inertia["tip"], cfg)


def _add_tip(distal: mujoco.MjsBody, f: str, inertial, cfg: AllegroConfig) -> None:
    """Body ``<f>_tip`` under the distal link: the fingertip capsule and ``<f>_tip_centre``."""
    tip = distal.add_body(name=f"{f}_tip")
    _set_inertial(tip, *inertial)
    radius, half_len, zc = _TIP_CAPSULE["thumb" if f == "th" else "finger"]
    tip.add_geom(
        name=f"{f}_tip_collision",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[radius, half_len, 0],
        pos=[0, 0, zc],
        friction=list(cfg.friction),
        condim=cfg.condim,
        contype=cfg.contype,
        conaffinity=cfg.conaffinity,
        rgba=list(cfg.tip_rgba),
        mass=0.0,
        group=1,
    )
    tip.add_site(name=f"{f}_tip_centre", pos=[0, 0, TIP_OFFSET[f]], size=[0.004], group=4)


def _add_servos(spec: mujoco.MjSpec, cfg: AllegroConfig) -> None:
    """Position servos ``<f>a0..3`` on the 16 joints, ctrlrange = joint range."""
    for name, (lo, hi) in zip(JOINT_NAMES, JOINT_RANGES, strict=True):
        act = spec.add_actuator(
            name=f"{name[:2]}a{name[-1]}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_position(kp=cfg.kp)
        act.ctrllimited = True
        act.ctrlrange = [lo, hi]


def build_hand_only(
    cfg: AllegroConfig = AllegroConfig(),  # noqa: B008  (frozen: immutable)
) -> mujoco.MjSpec:
    """A spec with the hand fixed at the world origin (palm frame = world frame), for FK tests."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_allegro(spec.worldbody, spec, cfg)
    return spec
