"""The SeqGrasp scene: table, Panda + adapter + Allegro hand, depth cameras, object slots.

World frame: the robot base (Panda link0) sits at the origin on the table top (z = 0), +x
points away from the robot over the table. Objects rest at the nominal spot ``NOMINAL_SPOT``.

Object slots. The model holds ``MAX_STAGES`` free bodies ``slot0..slot2``; slot ``i`` carries
the object of stage ``i + 1``. Each slot body has one geom per catalogue object; at reset the
task activates the chosen object's geom (collision bits, visible group, mass, inertia) and
deactivates the rest (``seqgrasp_env.physics.Physics.configure_slot``). One compiled model then
serves every object combination: resets need no recompilation and the state vector has a fixed
layout. Unused slots float far away under gravity compensation with collisions off.

Contact settings (docs/design.md "Feasibility study", the settings that held every single-OS grasp):
elliptic friction cones, impratio 10, condim 4, friction 1.0 / 0.01 / 1e-4 on hand and objects,
objects with contact priority 1 (their friction and condim govern hand-object contacts),
implicitfast integrator, Newton solver, 0.002 s step.

Collision bits (contype / conaffinity): table 1, objects 2, hand 4, arm 8. The hand collides
with the table, the objects and itself; the arm with the table and the objects; the arm and the
hand do not collide with each other (the adapter joins them).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from seqgrasp_env.models.allegro import AllegroConfig, add_allegro
from seqgrasp_env.models.arm_config import HOME_QPOS, OSCConfig
from seqgrasp_env.models.panda import ARM_ACTUATIONS, add_panda
from seqgrasp_env.objects import CATALOGUE
from seqgrasp_env.spaces import MAX_STAGES

TABLE_BIT, OBJECT_BIT, HAND_BIT, ARM_BIT = 1, 2, 4, 8
#: Geom groups: 1 robot/table collision (visible), 2 active objects, 5 hidden (inactive).
ROBOT_GROUP, OBJECT_GROUP, HIDDEN_GROUP = 1, 2, 5

NOMINAL_SPOT = np.array([0.60, 0.0])  #: (x, y) of the nominal object placement on the table
TABLE_TOP_Z = 0.0
PARK_POS = np.array([0.0, -2.0, 1.0])  #: where unused slots float, spaced 0.3 m along x
#: Adapter between the Panda flange and the Allegro palm (a 20 mm plate; no source gives the
#: real adapter's length; docs/design.md "Robots"). The palm frame sits this far along flange z from
#: the flange, plus the palm's own depth (its wrist face is at palm z = -0.095).
ADAPTER_LENGTH = 0.02
#: Back-of-palm mount: the adapter meets the palm's dorsal face (palm x = -0.0297) at the middle
#: of the palm (palm z = -0.0475), and the palmar normal (palm +x) points along flange +z, so the
#: palm faces the table when the flange points down, Panda's natural top-down posture.
#: Rotation (palm axes in the flange frame): palm x -> flange z, palm y -> -flange y,
#: palm z (fingers) -> flange x. Why not palm z along flange z (the plain mount at Menagerie's
#: attachment_site):
#: with the fingers along the flange axis, a palm-down pose needs the flange horizontal, and a
#: scan of the Panda's joint ranges found no such pose with the hand below 0.3 m near the table
#: centre (joint 6 hits its 3.75 rad limit), so top-down grasps at table height are unreachable.
PALM_IN_FLANGE_ROT = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
_DORSAL_MOUNT_POINT = np.array([-0.0297, 0.0, -0.0475])  # in the palm frame
PALM_IN_FLANGE_POS = np.array([0.0, 0.0, ADAPTER_LENGTH]) - PALM_IN_FLANGE_ROT @ _DORSAL_MOUNT_POINT
PALM_IN_FLANGE_QUAT = np.array([0.0, 0.7071067811865476, 0.0, 0.7071067811865476])  # of the ROT


@dataclass(frozen=True)
class SceneConfig:
    """Scene layout and solver settings."""

    timestep: float = 0.002  #: docs/design.md "Timing"
    iterations: int = 50  #: Newton iterations (feasibility study: 100 and 20 both held)
    ls_iterations: int = 20
    impratio: float = 10.0
    table_half_extents: tuple[float, float, float] = (0.75, 0.6, 0.025)
    table_friction: tuple[float, float, float] = (1.0, 0.01, 1e-4)
    #: Fixed depth cameras: name -> (position, look-at point). The first is the default one.
    cameras: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float]], ...] = (
        ("depth_front", (1.10, -0.35, 0.55), (0.60, 0.0, 0.12)),
        ("depth_side", (0.55, 0.75, 0.55), (0.60, 0.0, 0.12)),
    )
    camera_fovy: float = 40.0  #: degrees
    render_width: int = 480
    render_height: int = 360
    hand: AllegroConfig = AllegroConfig()
    #: How the arm is driven: ``"osc_plugin"`` (default), the robosuite OSC_POSE law inside
    #: MuJoCo's step as the ``seqgrasp.osc`` actuator plugin (``seqgrasp_env/native``; the
    #: arm's ctrl = hand-base target, see ``seqgrasp_env.controller.PluginOSC``), so a control
    #: step is one ``mj_step(m, d, n)``; or ``"motor"``, torque motors fed by the same law in
    #: Python at every physics step (``seqgrasp_env.controller.OperationalSpaceController``):
    #: the reference the plugin was measured against (README "Model decisions"), and the way to run
    #: where no C compiler is available, 2.6x slower.
    arm_actuation: str = "osc_plugin"
    #: Gains of the OSC, for either actuation (the env passes its ``osc_config`` here; the
    #: plugin bakes them into the model and needs ``update_every`` = 1).
    osc: OSCConfig = OSCConfig()

    def __post_init__(self) -> None:
        if self.arm_actuation not in ARM_ACTUATIONS:
            raise ValueError(
                f"SceneConfig.arm_actuation must be one of {ARM_ACTUATIONS}, "
                f"got {self.arm_actuation!r}"
            )


def look_at_quat(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Quaternion of a MuJoCo camera at ``pos`` looking at ``target`` (camera looks along -z)."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    mat = np.column_stack([right, cam_up, -forward])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def slot_geom_name(slot: int, object_name: str) -> str:
    return f"slot{slot}_{object_name}"


def _add_slots(spec: mujoco.MjSpec, objects=CATALOGUE) -> None:
    """Three object slots, each with one (hidden, non-colliding) geom per object; the task
    switches one geom per slot on. Mesh objects share one mesh asset across the slots."""
    for obj in objects:
        if obj.kind == "mesh":
            spec.add_mesh(
                name=f"mesh_{obj.name}",
                uservert=list(obj.mesh_vertices),
                userface=list(obj.mesh_faces),
            )
    for slot in range(MAX_STAGES):
        body = spec.worldbody.add_body(name=f"slot{slot}", pos=list(PARK_POS + [0.3 * slot, 0, 0]))
        body.add_freejoint(name=f"slot{slot}_free")
        body.gravcomp = 1.0  # parked; the task sets 0 when the slot holds an object in play
        first = CATALOGUE[0]
        body.explicitinertial = True
        body.ipos = [0.0, 0.0, 0.0]  # must be explicit: left unset it compiles to the body pos
        body.iquat = [1.0, 0.0, 0.0, 0.0]
        body.mass = first.mass
        body.inertia = list(first.inertia())
        for obj in objects:
            gtype = {
                "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
                "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
                "box": mujoco.mjtGeom.mjGEOM_BOX,
                "mesh": mujoco.mjtGeom.mjGEOM_MESH,
            }[obj.kind]
            size = list(obj.size) + [0.0] * (3 - len(obj.size))
            geom = body.add_geom(
                name=slot_geom_name(slot, obj.name),
                type=gtype,
                size=size,
                friction=list(obj.friction),
                condim=4,
                priority=1,
                contype=0,
                conaffinity=0,
                group=HIDDEN_GROUP,
                rgba=list(obj.rgba),
                mass=0.0,
            )
            if obj.kind == "mesh":
                geom.meshname = f"mesh_{obj.name}"


def build_scene_spec(
    cfg: SceneConfig = SceneConfig(),  # noqa: B008  (frozen: immutable)
    extra_objects=(),
) -> mujoco.MjSpec:
    """Build the full scene as an ``MjSpec`` (compile with ``.compile()``); ``extra_objects``
    (:class:`ObjectSpec` list, e.g. the held-out set) get slot geoms after the catalogue's, so
    without them the model is exactly the training one."""
    spec = mujoco.MjSpec()
    spec.modelname = "seqgrasp"
    spec.compiler.degree = False  # MjSpec reads angles in degrees unless told otherwise
    _set_options(spec, cfg, any(o.kind == "mesh" for o in extra_objects))
    _add_lights(spec.worldbody)
    _add_table_and_floor(spec.worldbody, cfg)
    _add_robot(spec, cfg)
    _add_cameras(spec.worldbody, cfg)
    _add_slots(spec, tuple(CATALOGUE) + tuple(extra_objects))
    return spec


def _set_options(spec: mujoco.MjSpec, cfg: SceneConfig, has_mesh_objects: bool) -> None:
    """Solver, integrator and contact options, and the offscreen buffer size."""
    opt = spec.option
    opt.timestep = cfg.timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = cfg.impratio
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.iterations = cfg.iterations
    opt.ls_iterations = cfg.ls_iterations
    if has_mesh_objects:
        # MuJoCo 4.0.1's native CCD gives a flat mesh face on the table one contact, and the
        # object sinks (5 mm for the cone); libccd's multi-point path gives the face its
        # support polygon (5 contacts, 0.09 mm). The flag is model-wide: the convex pairs of
        # the training objects (cylinder-box, cylinder-capsule) then use libccd too, so only
        # models with mesh objects set it, and the harness compares unseen objects against
        # training objects on this same model.
        opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
    spec.visual.global_.offwidth = max(cfg.render_width, 640)
    spec.visual.global_.offheight = max(cfg.render_height, 480)
    spec.visual.quality.shadowsize = 0  # shadows off: they cost ~8x on a CPU renderer


def _add_lights(world: mujoco.MjsBody) -> None:
    world.add_light(
        name="key",
        pos=[0.5, -0.5, 1.5],
        dir=[0, 0.3, -1],
        castshadow=False,
        diffuse=[0.7, 0.7, 0.7],
    )
    world.add_light(
        name="fill",
        pos=[1.2, 0.6, 1.0],
        dir=[-1, -0.5, -0.6],
        castshadow=False,
        diffuse=[0.4, 0.4, 0.4],
    )


def _add_table_and_floor(world: mujoco.MjsBody, cfg: SceneConfig) -> None:
    """The table (its top at ``TABLE_TOP_Z``) and a floor plane below it (visual only)."""
    hx, hy, hz = cfg.table_half_extents
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, hz],
        pos=[0.45, 0.0, TABLE_TOP_Z - hz],
        friction=list(cfg.table_friction),
        condim=4,
        contype=TABLE_BIT,
        conaffinity=0,
        group=ROBOT_GROUP,
        rgba=[0.62, 0.55, 0.45, 1],
    )
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 0.1],
        pos=[0, 0, -0.75],
        contype=0,
        conaffinity=0,
        group=0,
        rgba=[0.3, 0.3, 0.33, 1],
    )


def _add_robot(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    """The Panda at the origin, the adapter plate on its flange, the Allegro hand on that."""
    link7 = add_panda(
        spec.worldbody,
        spec,
        contype=ARM_BIT,
        conaffinity=TABLE_BIT | OBJECT_BIT,
        actuation=cfg.arm_actuation,
        osc_site="hand_base",
        osc_rest=HOME_QPOS,
        osc_config=cfg.osc,
    )
    adapter = link7.add_body(name="adapter", pos=[0, 0, 0.107])
    adapter.add_geom(
        name="adapter_collision",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.035, ADAPTER_LENGTH / 2, 0],
        pos=[0, 0, ADAPTER_LENGTH / 2],
        contype=ARM_BIT,
        conaffinity=TABLE_BIT | OBJECT_BIT,
        group=ROBOT_GROUP,
        rgba=[0.3, 0.3, 0.3, 1],
        mass=0.0,
    )
    adapter.explicitinertial = True
    adapter.ipos = [0.0, 0.0, ADAPTER_LENGTH / 2]
    adapter.mass = 0.1
    adapter.inertia = [4e-5, 4e-5, 6e-5]
    add_allegro(
        adapter, spec, cfg.hand, pos=tuple(PALM_IN_FLANGE_POS), quat=tuple(PALM_IN_FLANGE_QUAT)
    )


def _add_cameras(world: mujoco.MjsBody, cfg: SceneConfig) -> None:
    """The fixed depth cameras of ``cfg.cameras`` and the ``overview`` camera for videos."""
    for name, pos, target in cfg.cameras:
        world.add_camera(
            name=name, pos=list(pos), quat=list(look_at_quat(pos, target)), fovy=cfg.camera_fovy
        )
    world.add_camera(
        name="overview",
        pos=[1.35, -0.85, 0.75],
        quat=list(look_at_quat((1.35, -0.85, 0.75), (0.5, 0.0, 0.15))),
        fovy=45,
    )
