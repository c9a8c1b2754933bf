"""MuJoCo plumbing: the compiled scene with named index arrays and vectorised contact queries.

Everything that knows MuJoCo ids lives here; the task (``task.py``) talks to the simulation only
through this class. No task logic (reward, success) is in this file.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from seqgrasp_env.models import allegro, panda
from seqgrasp_env.models.arm_config import ARM_HOME
from seqgrasp_env.models.scene import (
    HIDDEN_GROUP,
    OBJECT_BIT,
    OBJECT_GROUP,
    PARK_POS,
    TABLE_TOP_Z,
    SceneConfig,
    build_scene_spec,
    slot_geom_name,
)
from seqgrasp_env.native import osc_plugin_slot
from seqgrasp_env.objects import CATALOGUE, ObjectSpec, get_object
from seqgrasp_env.opposition import FINGERS
from seqgrasp_env.spaces import ARM_DOF, HAND_DOF, MAX_STAGES

#: Open hand: fingers straight, thumb at the low end of its rotation range.
HAND_HOME = np.zeros(HAND_DOF)
HAND_HOME[12] = 0.3

#: Hand parts used by contact queries: the four fingers (by OS name) and the palm.
HAND_PARTS: tuple[str, ...] = (*FINGERS, "palm")
_PREFIX_TO_PART = {"ff": "index", "mf": "middle", "rf": "ring", "th": "thumb"}
#: MuJoCo warnings that mean the state diverged (MuJoCo resets it and counts the warning).
_BAD_STATE_WARNINGS = np.array(
    [
        int(mujoco.mjtWarning.mjWARN_BADQACC),
        int(mujoco.mjtWarning.mjWARN_BADQVEL),
        int(mujoco.mjtWarning.mjWARN_BADQPOS),
    ]
)


@dataclass
class ContactSummary:
    """Who touches what, from one ``mjData.contact`` snapshot.

    Attributes:
        hand_part: (S, 5) bool, slot s touches hand part p (order HAND_PARTS), own contacts only.
        table: (S,) bool, slot s touches the table.
        hand_table: bool, any hand geom touches the table.
    """

    hand_part: np.ndarray
    table: np.ndarray
    hand_table: bool


def _id(model, obj: mujoco.mjtObj, name: str) -> int:
    return mujoco.mj_name2id(model, obj, name)


class Physics:
    """The compiled SeqGrasp model plus named accessors.

    Index attributes (numpy int arrays) address ``data.qpos`` / ``data.qvel`` / ``data.ctrl``:
    ``arm_qpos``, ``arm_dof``, ``hand_qpos``, ``hand_dof``, ``arm_act``, ``hand_act``,
    ``slot_qpos[s]`` (7 entries: pos + quat), ``slot_dof[s]`` (6).
    """

    def __init__(self, scene_config: SceneConfig | None = None, extra_objects=()):
        scene_config = SceneConfig() if scene_config is None else scene_config
        self.scene_config = scene_config
        #: Objects this model has slot geoms for: the catalogue, then any extra (held-out,
        #: user-mesh) objects.
        self.objects: tuple[ObjectSpec, ...] = tuple(CATALOGUE) + tuple(extra_objects)
        self.object_names: tuple[str, ...] = tuple(o.name for o in self.objects)
        self._specs = {o.name: o for o in self.objects}
        if len(self._specs) != len(self.objects):
            raise ValueError(
                f"extra_objects repeat an object name: {[o.name for o in extra_objects]}"
            )
        self.model = build_scene_spec(scene_config, extra_objects).compile()
        self.data = mujoco.MjData(self.model)
        self._index_robot()
        self._index_hand()
        self._index_slots()
        self._index_contact_codes()

    def _index_robot(self) -> None:
        """qpos / dof / actuator indices of the arm and the hand, the arm's torque limits."""
        m = self.model
        arm_j = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in panda.JOINT_NAMES]
        hand_j = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in allegro.JOINT_NAMES]
        self.arm_qpos = m.jnt_qposadr[arm_j].copy()
        self.arm_dof = m.jnt_dofadr[arm_j].copy()
        self.hand_qpos = m.jnt_qposadr[hand_j].copy()
        self.hand_dof = m.jnt_dofadr[hand_j].copy()
        act = mujoco.mjtObj.mjOBJ_ACTUATOR
        self.arm_act = np.array([_id(m, act, f"motor{k}") for k in range(1, ARM_DOF + 1)])
        self.hand_act = np.array([_id(m, act, f"{n[:2]}a{n[-1]}") for n in allegro.JOINT_NAMES])
        self._robot_qpos_ids = np.concatenate([self.arm_qpos, self.hand_qpos])
        self.arm_torque_limit = m.actuator_ctrlrange[self.arm_act, 1].copy()
        #: "motor" (ctrl = torques from the Python controller) or "osc_plugin" (ctrl = the
        #: hand-base target of the seqgrasp.osc actuator plugin), SceneConfig.arm_actuation.
        self.arm_actuation = self.scene_config.arm_actuation
        if self.arm_actuation == "osc_plugin":  # ctrl is a pose target: limits in forcerange
            self.arm_torque_limit = m.actuator_forcerange[self.arm_act, 1].copy()

    def _index_hand(self) -> None:
        """Hand and fingertip sites, the table geom, and which hand part each geom belongs to."""
        m = self.model
        site = mujoco.mjtObj.mjOBJ_SITE
        self.hand_site = _id(m, site, "hand_base")
        self.palm_centre_site = _id(m, site, "palm_centre")
        self.tip_sites = np.array(
            [
                _id(m, site, f"{p}_tip_centre")
                for p in ("th", "ff", "mf", "rf")  # FINGERS order: thumb, index, middle, ring
            ]
        )
        self.table_geom = _id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
        # Geom -> hand part index (0..3 fingers in FINGERS order, 4 palm), -1 otherwise.
        self.geom_hand_part = np.full(m.ngeom, -1, dtype=np.int64)
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            if name == "palm_collision":
                self.geom_hand_part[g] = 4
            elif name[:3] in ("ff_", "mf_", "rf_", "th_"):
                self.geom_hand_part[g] = FINGERS.index(_PREFIX_TO_PART[name[:2]])
        self.hand_geoms = np.flatnonzero(self.geom_hand_part >= 0)

    def _index_slots(self) -> None:
        """Slots: bodies, free-joint addresses, per-object geom ids, geom -> slot."""
        m = self.model
        self.slot_body = np.array(
            [_id(m, mujoco.mjtObj.mjOBJ_BODY, f"slot{s}") for s in range(MAX_STAGES)]
        )
        slot_j = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, f"slot{s}_free") for s in range(MAX_STAGES)]
        self.slot_qpos = np.array(
            [np.arange(m.jnt_qposadr[j], m.jnt_qposadr[j] + 7) for j in slot_j]
        )
        self.slot_dof = np.array([np.arange(m.jnt_dofadr[j], m.jnt_dofadr[j] + 6) for j in slot_j])
        self.slot_geoms = {
            (s, o.name): _id(m, mujoco.mjtObj.mjOBJ_GEOM, slot_geom_name(s, o.name))
            for s in range(MAX_STAGES)
            for o in self.objects
        }
        # Geom -> slot index, -1 for non-object geoms.
        self.geom_slot = np.full(m.ngeom, -1, dtype=np.int64)
        for (s, _), g in self.slot_geoms.items():
            self.geom_slot[g] = s
        self.slot_objects: list[str | None] = [None] * MAX_STAGES
        self.active_slot_geom = np.full(MAX_STAGES, -1, dtype=np.int64)

    def _index_contact_codes(self) -> None:
        """One code per geom for the contact pass: slot s -> s, hand part p -> S + p, the table
        -> S + P, anything else -> S + P + 1 (a sink row/column nobody reads)."""
        n_parts = len(HAND_PARTS)
        self._code_table = MAX_STAGES + n_parts
        self.geom_code = np.full(self.model.ngeom, self._code_table + 1, dtype=np.int64)
        self.geom_code[self.geom_slot >= 0] = self.geom_slot[self.geom_slot >= 0]
        self.geom_code[self.hand_geoms] = MAX_STAGES + self.geom_hand_part[self.hand_geoms]
        self.geom_code[self.table_geom] = self._code_table
        self._touch = np.zeros((self._code_table + 2,) * 2, dtype=bool)

    def __reduce__(self):
        """Pickle (and copy) support. The model names its ``seqgrasp.osc`` instance by plugin
        slot, and MuJoCo refuses to load a model whose plugin is not registered, so the
        unpickler first loads the plugin (and checks that it got the same slot) through
        :func:`_unpickle_physics`, then restores the attributes (model, data and all)."""
        slots = tuple(int(k) for k in self.model.plugin)
        return (_unpickle_physics, (slots,), self.__dict__)

    def reset_scene(self, objects: list[str]) -> None:
        """Fresh data with ``objects`` in the first slots (their poses still to be set) and the
        remaining slots parked: the start of every stage set-up."""
        self.configure_slots(list(objects) + [None] * (MAX_STAGES - len(objects)))
        mujoco.mj_resetData(self.model, self.data)
        for s in range(len(objects), MAX_STAGES):
            self.park_slot(s)

    def go_home(self) -> None:
        """Empty scene at the home posture: every slot parked, robot at ARM_HOME / HAND_HOME
        with the hand servos holding it, kinematics computed (the start of controller tests)."""
        self.reset_scene([])
        self.set_robot(ARM_HOME, HAND_HOME)
        self.data.ctrl[self.hand_act] = HAND_HOME
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ object slots
    def configure_slots(self, objects: list[str | None]) -> None:
        """Put catalogue objects into the slots (``None`` parks a slot) and update the model.

        Changes geom collision bits, groups, the body mass and inertia, then calls
        ``mj_setConst`` so that derived quantities (subtree masses, inverse weights) follow.
        Slot poses are not touched: set them with :meth:`set_slot_pose` afterwards.
        """
        if len(objects) != MAX_STAGES:
            raise ValueError(f"expected {MAX_STAGES} slot entries, got {objects}")
        m = self.model
        missing = [n for n in objects if n is not None and n not in self.object_names]
        if missing:
            raise ValueError(
                f"objects {missing} are not in this model; build the env with "
                f"extra_objects={missing} (gym.make('SeqGrasp-v0', extra_objects=...))"
            )
        for s, name in enumerate(objects):
            spec: ObjectSpec | None = self.object_spec(name) if name is not None else None
            for o in self.object_names:
                g = self.slot_geoms[(s, o)]
                on = spec is not None and o == spec.name
                m.geom_contype[g] = OBJECT_BIT if on else 0
                m.geom_conaffinity[g] = 0xF if on else 0
                m.geom_group[g] = OBJECT_GROUP if on else HIDDEN_GROUP
            b = self.slot_body[s]
            if spec is None:
                m.body_gravcomp[b] = 1.0
                self.active_slot_geom[s] = -1
            else:
                m.body_gravcomp[b] = 0.0
                m.body_mass[b] = spec.mass
                m.body_inertia[b] = spec.inertia()
                self.active_slot_geom[s] = self.slot_geoms[(s, spec.name)]
            self.slot_objects[s] = name
        mujoco.mj_setConst(m, self.data)

    def object_spec(self, name: str) -> ObjectSpec:
        """The spec of an object of this model (catalogue or extra), by name; the model's own
        copy, so a user mesh reads the same in every worker process."""
        spec = self._specs.get(name)
        if spec is None:
            get_object(name)  # an unknown name gets the catalogue's error
            raise ValueError(
                f"object {name!r} is not in this model; build the env with extra_objects=[{name!r}]"
            )
        return spec

    def park_slot(self, s: int) -> None:
        self.set_slot_pose(s, PARK_POS + [0.3 * s, 0, 0], np.array([1.0, 0, 0, 0]))

    def set_slot_pose(self, s: int, pos, quat) -> None:
        self.data.qpos[self.slot_qpos[s]] = np.concatenate([pos, quat])
        self.data.qvel[self.slot_dof[s]] = 0.0

    def slot_pos(self, s: int) -> np.ndarray:
        return self.data.xpos[self.slot_body[s]].copy()

    def slot_quat(self, s: int) -> np.ndarray:
        return self.data.xquat[self.slot_body[s]].copy()

    # ------------------------------------------------------------------ robot
    def set_robot(self, arm_q: np.ndarray, hand_q: np.ndarray) -> None:
        self.data.qpos[self.arm_qpos] = arm_q
        self.data.qpos[self.hand_qpos] = hand_q
        self.data.qvel[self.arm_dof] = 0.0
        self.data.qvel[self.hand_dof] = 0.0

    def robot_qpos(self) -> np.ndarray:
        """(23,) arm joints then hand joints."""
        return self.data.qpos[self.robot_qpos_ids].copy()

    @property
    def robot_qpos_ids(self) -> np.ndarray:
        return self._robot_qpos_ids

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Hand base (palm frame origin) position and rotation matrix (3, 3) in the world."""
        return self.data.site_xpos[self.hand_site].copy(), self.data.site_xmat[
            self.hand_site
        ].reshape(3, 3).copy()

    def fingertips(self) -> np.ndarray:
        """(4, 3) fingertip sphere centres in FINGERS order (thumb, index, middle, ring)."""
        return self.data.site_xpos[self.tip_sites].copy()

    def palm_centre(self) -> np.ndarray:
        return self.data.site_xpos[self.palm_centre_site].copy()

    # ------------------------------------------------------------------ contacts
    def contacts(self) -> ContactSummary:
        """Vectorised summary of the current contacts: one lookup of both geoms' codes and one
        scatter into a (code x code) touch matrix, no Python loop over contacts."""
        n = self.data.ncon
        touch = self._touch
        touch[:] = False
        if n:
            codes = self.geom_code[self.data.contact.geom[:n]]
            touch[codes[:, 0], codes[:, 1]] = True
            touch |= touch.T
        s, t = MAX_STAGES, self._code_table
        return ContactSummary(touch[:s, s:t].copy(), touch[:s, t].copy(), bool(touch[s:t, t].any()))

    def hand_table_clearance(self) -> float:
        """Lowest point of the hand's collision geoms above the table top (m), from AABBs.

        Uses the geoms' bounding boxes (``geom_aabb`` rotated to the world), a cheap, slightly
        conservative stand-in for the exact distance that needs no collision query.
        """
        d, m = self.data, self.model
        g = self.hand_geoms
        z_axis = d.geom_xmat[g, 6:9]  # world z row of each geom's rotation (row-major 3x3)
        aabb = m.geom_aabb[g]
        centre_z = d.geom_xpos[g, 2] + (z_axis * aabb[:, :3]).sum(axis=1)
        # Vertical half-extent of each rotated box: |R[2, :]| . half-sizes.
        ext = (np.abs(z_axis) * aabb[:, 3:]).sum(axis=1)
        return float(np.min(centre_z - ext) - TABLE_TOP_Z)

    def is_unstable(self) -> bool:
        """True if the state holds NaN/inf or MuJoCo raised a bad-state warning."""
        d = self.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return True
        return bool(d.warning.number[_BAD_STATE_WARNINGS].any())


def _unpickle_physics(slots: tuple[int, ...]) -> Physics:
    """A blank :class:`Physics` for the unpickler, made after ``seqgrasp.osc`` is registered
    at the plugin slot the pickled model names (``slots``: ``model.plugin`` when pickled; the
    scene's only plugin is the OSC). Raises RuntimeError where the slot differs, e.g. where
    another plugin library was loaded first in this process, rather than run the wrong plugin.
    """
    if slots:
        here = osc_plugin_slot()
        if any(k != here for k in slots):
            raise RuntimeError(
                f"cannot unpickle this SeqGrasp physics: its model names plugin slot(s) "
                f"{list(slots)} but seqgrasp.osc registered at slot {here} in this process "
                "(plugin libraries were loaded in another order); call "
                "seqgrasp_env.native.load_osc_plugin() before loading other plugin libraries"
            )
    return Physics.__new__(Physics)
