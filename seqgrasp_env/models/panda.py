"""Franka Emika Panda arm (7 DoF, no gripper) built procedurally with ``mujoco.MjSpec``.

Kinematics, joint limits, joint dynamics and inertials are those of MuJoCo Menagerie's
``franka_emika_panda/panda_nohand.xml``. The joints are driven by torque motors with
Franka's torque limits (+-87 N m on joints 1-4, +-12 N m on 5-7, Franka's control-parameter
docs, equal to Menagerie's forcerange); the operational-space
controller (``seqgrasp_env.controller``) supplies the torques, gravity compensation included.
Two actuations (``add_panda(actuation=...)``): ``"motor"``, torque motors whose ``ctrl`` the
Python controller writes at every physics step, and ``"osc_plugin"``, the same law compiled
into the MuJoCo actuator plugin ``seqgrasp.osc`` (``seqgrasp_env/native``): the 7 actuators'
``ctrl`` then carry the hand-base target (position 3, quaternion w x y z 4) and MuJoCo
evaluates the controller inside its own step.
Collision geometry: Menagerie has meshes only, so each link gets capsules sized from the
extents of Menagerie's collision meshes; they collide with the table and the objects only.
"""

from __future__ import annotations

import mujoco
import numpy as np

# HOME_QPOS is re-exported: the arm's home posture belongs with its model.
from seqgrasp_env.models.arm_config import HOME_QPOS, OSCConfig  # noqa: F401
from seqgrasp_env.native import OSC_PLUGIN_NAME, load_osc_plugin

JOINT_NAMES: tuple[str, ...] = tuple(f"joint{k}" for k in range(1, 8))
JOINT_RANGES = np.array(
    [
        (-2.8973, 2.8973),
        (-1.7628, 1.7628),
        (-2.8973, 2.8973),
        (-3.0718, -0.0698),
        (-2.8973, 2.8973),
        (-0.0175, 3.7525),
        (-2.8973, 2.8973),
    ]
)
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Arm actuation modes of :func:`add_panda`.
ARM_ACTUATIONS = ("motor", "osc_plugin")
FLANGE_OFFSET = 0.107  #: link7 origin -> flange along link7 z (Menagerie; Franka's DH flange d)

_S = 0.7071068
# body -> (pos, quat) relative to the parent (Menagerie panda_nohand.xml).
_CHAIN = (
    ("link1", (0, 0, 0.333), (1, 0, 0, 0)),
    ("link2", (0, 0, 0), (_S, -_S, 0, 0)),
    ("link3", (0, -0.316, 0), (_S, _S, 0, 0)),
    ("link4", (0.0825, 0, 0), (_S, _S, 0, 0)),
    ("link5", (-0.0825, 0.384, 0), (_S, -_S, 0, 0)),
    ("link6", (0, 0, 0), (_S, _S, 0, 0)),
    ("link7", (0.088, 0, 0), (_S, _S, 0, 0)),
)
# body -> (mass, COM, (Ixx, Iyy, Izz, Ixy, Ixz, Iyz)) (Franka's inertial data, as in Menagerie
# panda_nohand.xml).
_INERTIA = {
    "link0": (
        0.629769,
        (-0.041018, -0.00014, 0.049974),
        (0.00315, 0.00388, 0.004285, 8.2904e-7, 0.00015, 8.2299e-6),
    ),
    "link1": (
        4.970684,
        (0.003875, 0.002081, -0.04762),
        (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169),
    ),
    "link2": (
        0.646926,
        (-0.003141, -0.02872, 0.003495),
        (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704),
    ),
    "link3": (
        3.228604,
        (0.027518, 0.039252, -0.066502),
        (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805),
    ),
    "link4": (
        3.587895,
        (-0.05317, 0.104419, 0.027454),
        (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641),
    ),
    "link5": (
        1.225946,
        (-0.011953, 0.041065, -0.038437),
        (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229),
    ),
    "link6": (
        1.666555,
        (0.060149, -0.014117, -0.010517),
        (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341),
    ),
    "link7": (
        0.735522,
        (0.010517, -0.004252, 0.061597),
        (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741),
    ),
}
# Collision capsules (fromto, radius) per link, covering Menagerie's collision-mesh extents.
_CAPSULES = {
    "link0": (((-0.08, 0, 0.05), (0.0, 0, 0.09)), 0.09),
    "link1": (((0, 0, -0.137), (0, 0, 0.0)), 0.055),
    "link2": (((0, 0, 0.0), (0, -0.139, 0)), 0.055),
    "link3": (((0, 0, -0.066), (0.083, 0, 0)), 0.055),
    "link4": (((0, 0, 0), (-0.083, 0.07, 0)), 0.055),
    "link5": (((0, 0, -0.209), (0, 0.05, 0)), 0.053),
    "link6": (((0, 0, 0), (0.088, 0, 0)), 0.048),
    "link7": (((0, 0, 0.06), (0, 0, 0.09)), 0.044),
}


def add_panda(
    parent: mujoco.MjsBody,
    spec: mujoco.MjSpec,
    *,
    contype: int = 8,
    conaffinity: int = 1 | 2,
    rgba=(0.95, 0.95, 0.95, 1.0),
    actuation: str = "motor",
    osc_site: str | None = None,
    osc_rest=None,
    osc_config: OSCConfig | None = None,
) -> mujoco.MjsBody:
    """Add the arm under ``parent`` (base frame = parent frame). Returns link7.

    Creates joints ``joint1..7`` (armature 0.1, damping 1 as Menagerie), actuators
    ``motor1..7`` and the site ``flange`` (link7 + 0.107 m along z, no rotation: Franka's
    link8 / the DH flange). ``actuation="motor"``: torque motors with ctrlrange = Franka's
    torque limits. ``actuation="osc_plugin"``: see :func:`add_osc_plugin_actuators`
    (``osc_site``, ``osc_rest`` and ``osc_config`` are its arguments).
    """
    if actuation not in ARM_ACTUATIONS:
        raise ValueError(f"actuation must be one of {ARM_ACTUATIONS}, got {actuation!r}")
    body = parent.add_body(name="link0")
    bodies = [("link0", body)]
    for name, pos, quat in _CHAIN:
        body = body.add_body(name=name, pos=list(pos), quat=list(quat))
        bodies.append((name, body))
    for k, (name, body) in enumerate(bodies):
        _dress_link(body, name, contype, conaffinity, rgba)
        if k > 0:
            _add_arm_joint(body, k)
    # Menagerie excludes link0-link1 contacts (2025-07-02); our arm has no self-collision anyway.
    link7 = bodies[-1][1]
    link7.add_site(name="flange", pos=[0, 0, FLANGE_OFFSET], size=[0.005], group=4)
    if actuation == "osc_plugin":
        if osc_site is None or osc_rest is None:
            raise ValueError("actuation='osc_plugin' needs osc_site and osc_rest")
        add_osc_plugin_actuators(spec, osc_site, osc_rest, osc_config or OSCConfig())
    else:
        _add_torque_motors(spec)
    return link7


def _dress_link(body: mujoco.MjsBody, name: str, contype: int, conaffinity: int, rgba) -> None:
    """Franka's inertial of link ``name`` and its collision capsule."""
    mass, com, full = _INERTIA[name]
    body.explicitinertial = True
    body.mass = mass
    body.ipos = list(com)
    body.fullinertia = list(full)
    (a, b), radius = _CAPSULES[name]
    body.add_geom(
        name=f"{name}_collision",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[*a, *b],
        size=[radius, 0, 0],
        contype=contype,
        conaffinity=conaffinity,
        rgba=list(rgba),
        mass=0.0,
        group=1,
    )


def _add_arm_joint(body: mujoco.MjsBody, k: int) -> None:
    """Hinge ``joint<k>`` (k = 1..7) about the link's z, Menagerie's range and dynamics."""
    lo, hi = JOINT_RANGES[k - 1]
    body.add_joint(
        name=f"joint{k}",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, 1],
        range=[lo, hi],
        armature=0.1,
        damping=1.0,
    )


def _add_torque_motors(spec: mujoco.MjSpec) -> None:
    """Torque motors ``motor1..7`` on ``joint1..7``, ctrl-limited to Franka's torque limits."""
    for k, limit in enumerate(TORQUE_LIMITS, start=1):
        act = spec.add_actuator(
            name=f"motor{k}", target=f"joint{k}", trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_motor()
        act.ctrllimited = True
        act.ctrlrange = [-limit, limit]


def osc_plugin_config(
    site: str,
    rest,
    config: OSCConfig = OSCConfig(),  # noqa: B008  (frozen: immutable)
) -> dict[str, str]:
    """The ``seqgrasp.osc`` instance attributes for a controlled site, posture and gains."""
    rest = np.asarray(rest, dtype=np.float64).reshape(-1)
    if rest.shape != (len(JOINT_NAMES),):
        raise ValueError(f"rest posture needs {len(JOINT_NAMES)} values, got {rest.shape}")
    if config.update_every != 1:
        raise ValueError(
            "the osc_plugin actuation evaluates the OSC at every physics step; "
            f"OSCConfig.update_every must be 1, got {config.update_every}"
        )
    num = repr  # shortest string that round-trips the float64 exactly
    return {
        "site": site,
        "kp_pos": num(float(config.kp_pos)),
        "kp_ori": num(float(config.kp_ori)),
        "damping_ratio": num(float(config.damping_ratio)),
        "kp_null": num(float(config.kp_null)),
        "max_pos_error": num(float(config.max_pos_error)),
        "max_ori_error": num(float(config.max_ori_error)),
        "rest": " ".join(num(float(v)) for v in rest),
        "torque_limit": " ".join(num(float(v)) for v in TORQUE_LIMITS),
    }


def add_osc_plugin_actuators(
    spec: mujoco.MjSpec,
    site: str,
    rest,
    config: OSCConfig = OSCConfig(),  # noqa: B008  (frozen: immutable)
) -> mujoco.MjsPlugin:
    """Drive ``joint1..7`` with one ``seqgrasp.osc`` plugin instance (``osc_arm``).

    Loads (building it on first use) the plugin library, adds the instance with the
    gains, clipping and rest posture as config attributes, and the actuators ``motor1..7``
    (joint transmission, gear 1) that reference it: their ``ctrl`` carry the target of
    ``site`` (position 3, quaternion 4), not torques, so they are not ctrl-limited; their
    forcerange is Franka's torque limits (the plugin clips to them too).
    """
    load_osc_plugin()
    spec.activate_plugin(OSC_PLUGIN_NAME)
    plugin = spec.add_plugin(name="osc_arm", plugin_name=OSC_PLUGIN_NAME, active=True)
    plugin.config = osc_plugin_config(site, rest, config)
    for k, limit in enumerate(TORQUE_LIMITS, start=1):
        act = spec.add_actuator(
            name=f"motor{k}", target=f"joint{k}", trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.plugin = plugin
        act.ctrllimited = False
        act.forcelimited = True
        act.forcerange = [-limit, limit]
    return plugin


def build_arm_only() -> mujoco.MjSpec:
    """A spec with the bare arm at the world origin, for FK tests."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_panda(spec.worldbody, spec)
    return spec
