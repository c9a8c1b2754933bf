"""Task logic of SeqGrasp: stage set-up, observation, hold/success predicates, reward.

The task reads and writes the simulation only through :class:`seqgrasp_env.physics.Physics`;
the Gymnasium class (``env.py``) wires spaces, the step order and rendering around it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from seqgrasp_env import rewards as R
from seqgrasp_env.kinematics import axis_angle_to_quat, quat_to_axis_angle
from seqgrasp_env.models.scene import NOMINAL_SPOT, TABLE_TOP_Z
from seqgrasp_env.opposition import (
    FINGER_JOINTS,
    FINGERS,
    history_vector,
    idle_fingers,
    os_fingers,
    os_vector,
)
from seqgrasp_env.physics import ARM_HOME, HAND_HOME, HAND_PARTS, Physics
from seqgrasp_env.pointcloud import PointCloudSensor
from seqgrasp_env.spaces import ACTION_DIM, MAX_STAGES, POSITION_HIGH, POSITION_LOW
from seqgrasp_env.state import StageState
from seqgrasp_env.validation import (
    JOINT_RANGE_TOLERANCE,
    check_unit_quaternions,
    check_within,
)

#: Orientation of the hand base for top-down grasps: palm normal (palm +x) to world -z,
#: fingers (palm +z) along world +x (docs/design.md "Feasibility study"). Axis-angle (0, pi/2, 0).
TOP_DOWN_QUAT = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0])


@dataclass(frozen=True)
class PlacementConfig:
    """Target placement: uniform +-xy_range around NOMINAL_SPOT, yaw +-yaw_range
    (docs/design.md "Stages")."""

    xy_range: float = 0.10
    yaw_range: float = np.deg2rad(45.0)
    #: Minimum gap (m) between the new target and the hand / held objects at placement.
    clearance: float = 0.02
    max_tries: int = 100


#: How far (m) an object of a start state may be outside the hand-base workspace
#: (POSITION_LOW..POSITION_HIGH): a held object sits within a hand's length of the palm.
OBJECT_WORKSPACE_MARGIN = 0.15

#: Hand-base position at ARM_HOME (checked by tests/test_models.py).
HOME_HAND_POS = np.array([0.50, 0.0, 0.30])


def home_action() -> np.ndarray:
    """The action that holds the home posture (hand base pose of ARM_HOME, open hand)."""
    return np.concatenate([HOME_HAND_POS, quat_to_axis_angle(TOP_DOWN_QUAT), HAND_HOME])


@dataclass
class StageProgress:
    """Per-stage bookkeeping (reset by :meth:`SeqGraspTask.reset`)."""

    stage: int = 1
    opposition: str = "f1"
    history: list[str] = field(default_factory=list)
    objects: list[str] = field(default_factory=list)  # slot order; last = target
    target_rest_z: float = 0.0
    idle_joints: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    idle_q0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    held_rel0: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    os_contact_made: bool = False
    start_action: np.ndarray = field(default_factory=lambda: np.zeros(ACTION_DIM))
    #: Clutter scene: objects waiting on the table for later stages (slots after the target).
    waiting: list[str] = field(default_factory=list)

    @property
    def target_slot(self) -> int:
        return self.stage - 1

    @property
    def held_slots(self) -> list[int]:
        return list(range(self.stage - 1))


class SeqGraspTask:
    """Sets up stages, observes, and scores them."""

    def __init__(
        self,
        physics: Physics,
        reward_config: R.RewardConfig,
        sensor: PointCloudSensor | None,
        placement: PlacementConfig = PlacementConfig(),
    ):
        self.physics = physics
        self.reward_config = reward_config
        self.sensor = sensor
        self.placement = placement
        self.ep = StageProgress()
        m = physics.model
        joints = [int(np.flatnonzero(m.jnt_qposadr == q)[0]) for q in physics.robot_qpos_ids]
        #: (23, 2) ranges of the robot joints (arm, then hand), from the model.
        self.robot_joint_range = m.jnt_range[joints].copy()

    # ------------------------------------------------------------------ checks
    def check_start_state(self, state: StageState) -> None:
        """Refuse a start state the model cannot hold: robot joints outside their ranges (up
        to :data:`JOINT_RANGE_TOLERANCE`), held objects outside the workspace or with a
        quaternion that is not a unit one (the physics would blow up at the first step)."""
        low, high = self.robot_joint_range.T
        check_within(
            state.robot_qpos, low, high, "init_state robot_qpos", tolerance=JOINT_RANGE_TOLERANCE
        )
        check_object_poses(state.object_qpos, "init_state object_qpos")

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        rng: np.random.Generator,
        stage: int,
        opposition: str,
        target: str,
        init_state: StageState | None,
        waiting: list[str] | tuple[str, ...] = (),
        table_state: dict | None = None,
    ) -> np.ndarray:
        """Build the stage; returns the initial action (the controller's starting target).

        ``waiting`` (the clutter scene): objects placed on the table besides the target, in the
        slots after it, clear of each other. ``table_state`` continues a clutter scene: the
        ``object_qpos`` (K, 7) / ``object_qvel`` (K, 6) of the target and the waiting objects
        (:meth:`table_state`) instead of fresh placements."""
        p = self.physics
        history = list(init_state.history) if init_state is not None else []
        held = list(init_state.objects) if init_state is not None else []
        waiting = list(waiting)
        objects = held + [target]
        if len(objects) + len(waiting) > MAX_STAGES:
            raise ValueError(
                f"{len(objects)} objects in stage {stage} and {len(waiting)} waiting "
                f"exceed the scene's {MAX_STAGES} object slots"
            )
        p.reset_scene(objects + waiting)
        action = self._set_start_state(init_state)
        rest_z = self._set_table(rng, len(objects) - 1, target, waiting, table_state)
        mujoco.mj_forward(p.model, p.data)

        ep = StageProgress(
            stage=stage,
            opposition=opposition,
            history=history,
            objects=objects,
            target_rest_z=rest_z,
            start_action=action.copy(),
            waiting=waiting,
        )
        idle = idle_fingers(opposition, history)
        ep.idle_joints = np.array(sorted(j for f in idle for j in FINGER_JOINTS[f]), dtype=np.int64)
        ep.idle_q0 = p.data.qpos[p.hand_qpos[ep.idle_joints]].copy()
        ep.held_rel0 = self._held_relative_positions(ep.held_slots)
        self.ep = ep
        self._cache_stage_indices()
        return action

    def _set_start_state(self, init_state: StageState | None) -> np.ndarray:
        """Robot and held objects: the home posture, or the state a stage i-1 handed over;
        returns the start action."""
        p = self.physics
        if init_state is None:
            p.set_robot(ARM_HOME, HAND_HOME)
            return home_action()
        p.data.qpos[p.robot_qpos_ids] = init_state.robot_qpos
        p.data.qvel[np.concatenate([p.arm_dof, p.hand_dof])] = init_state.robot_qvel
        for s in range(len(init_state.objects)):
            p.data.qpos[p.slot_qpos[s]] = init_state.object_qpos[s]
            p.data.qvel[p.slot_dof[s]] = init_state.object_qvel[s]
        return init_state.action.copy()

    def _set_table(
        self,
        rng: np.random.Generator,
        first: int,
        target: str,
        waiting: list[str],
        table_state: dict | None,
    ) -> float:
        """The target (slot ``first``) and the waiting objects (the slots after it) on the
        table, placed afresh or continued from a ``table_state``; returns the target's resting
        height."""
        p = self.physics
        if table_state is None:
            rest_z = self._place_target(rng, first, p.object_spec(target))
            for k, name in enumerate(waiting):
                self._place_target(rng, first + 1 + k, p.object_spec(name))
            return rest_z
        # Shapes are checked by seqgrasp_env.reset_options before the reset starts.
        qpos = np.asarray(table_state["object_qpos"], dtype=np.float64)
        qvel = np.asarray(table_state["object_qvel"], dtype=np.float64)
        for k in range(1 + len(waiting)):
            p.data.qpos[p.slot_qpos[first + k]] = qpos[k]
            p.data.qvel[p.slot_dof[first + k]] = qvel[k]
        return float(qpos[0, 2])

    def _cache_stage_indices(self) -> None:
        """Index arrays and constants that stay fixed within a stage, so that :meth:`evaluate`
        is a handful of array reads (it runs at every env step)."""
        p, ep, cfg = self.physics, self.ep, self.reward_config
        fingers = os_fingers(ep.opposition)
        active = [FINGERS.index(f) for f in fingers]  # the OS's hand parts (HAND_PARTS indices)
        if ep.opposition == "f4":  # ring against the palm: the palm is an active part
            active.append(HAND_PARTS.index("palm"))
        self._active_parts_arr = np.asarray(active, dtype=np.int64)
        self._off_os_arr = np.asarray(
            [FINGERS.index(f) for f in FINGERS if f not in fingers], dtype=np.int64
        )
        part_sites = np.append(p.tip_sites, p.palm_centre_site)  # HAND_PARTS order
        self._active_sites = part_sites[self._active_parts_arr]
        self._held_slot_arr = np.asarray(ep.held_slots, dtype=np.int64)
        self._held_bodies = p.slot_body[self._held_slot_arr]
        self._target_body = int(p.slot_body[ep.target_slot])
        self._target_half_width = self.physics.object_spec(ep.objects[-1]).half_width
        self._idle_qpos = p.hand_qpos[ep.idle_joints]
        self._enabled = {k: cfg.enabled(k) for k in R.TERMS}
        self._os_vec = os_vector(ep.opposition)
        self._history_vec = history_vector(ep.history)
        slots = np.arange(ep.stage + len(ep.waiting))  # held, target, waiting (clutter)
        self._cloud_geoms = p.active_slot_geom[slots].copy()
        self._cloud_bodies = p.slot_body[slots]
        self._cloud_radii = np.array(
            [self.physics.object_spec(o).bounding_radius + 0.005 for o in ep.objects + ep.waiting]
        )
        self._target_geoms = p.active_slot_geom[[ep.target_slot]].copy()

    def _place_target(self, rng: np.random.Generator, slot: int, obj) -> float:
        """Sample the target pose on the table, clear of the hand and held objects."""
        p, cfg = self.physics, self.placement
        z = TABLE_TOP_Z + obj.half_height
        for _ in range(cfg.max_tries):
            xy = NOMINAL_SPOT + rng.uniform(-cfg.xy_range, cfg.xy_range, size=2)
            yaw = rng.uniform(-cfg.yaw_range, cfg.yaw_range)
            quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
            p.set_slot_pose(slot, [xy[0], xy[1], z], quat)
            if slot == 0 or self._placement_clear(slot, np.array([xy[0], xy[1], z]), obj):
                return z
        raise RuntimeError(
            f"could not place {obj.name} clear of the hand and held objects in "
            f"{cfg.max_tries} tries; the start state holds the hand too low"
        )

    def _placement_clear(self, slot: int, centre: np.ndarray, obj) -> bool:
        p = self.physics
        mujoco.mj_kinematics(p.model, p.data)
        r = obj.bounding_radius + self.placement.clearance
        hand_pts = np.vstack([p.fingertips(), p.palm_centre()[None], p.hand_pose()[0][None]])
        if np.min(np.linalg.norm(hand_pts - centre, axis=1)) < r + 0.015:
            return False
        for s in range(slot):
            other = p.object_spec(p.slot_objects[s])
            if np.linalg.norm(p.data.qpos[p.slot_qpos[s][:3]] - centre) < r + other.bounding_radius:
                return False
        return True

    def _held_relative_positions(self, slots) -> np.ndarray:
        """Positions of the given slots in the hand-base frame, (K, 3)."""
        p = self.physics
        d = p.data
        rot = d.site_xmat[p.hand_site].reshape(3, 3)
        return (
            d.xpos[p.slot_body[np.asarray(slots, dtype=np.int64)]] - d.site_xpos[p.hand_site]
        ) @ rot

    # ------------------------------------------------------------------ observation
    def observe(
        self, rng: np.random.Generator, with_point_cloud: bool, target_mask: bool = False
    ) -> tuple[dict, int]:
        """The observation dict (docs/design.md "Observation") and the raw number of cloud hits;
        ``target_mask`` adds the (M,) mask of the target's points (the clutter scene)."""
        p = self.physics
        n_pts = self.sensor.config.n_points if self.sensor is not None else 0
        mask = np.zeros(n_pts, dtype=np.float32)
        if with_point_cloud and self.sensor is not None:
            centres, radii = self.cloud_targets()
            if target_mask:
                cloud, raw, mask = self.sensor.observe(
                    p.model,
                    p.data,
                    self._cloud_geoms,
                    centres,
                    radii,
                    rng,
                    label_geoms=self._target_geoms,
                )
            else:
                cloud, raw = self.sensor.observe(
                    p.model, p.data, self._cloud_geoms, centres, radii, rng
                )
        else:
            cloud, raw = np.zeros((n_pts, 3), dtype=np.float32), 0
        obs = {  # fresh arrays every step (Gymnasium's checker flags reused observations)
            "opposition": self._os_vec.copy(),
            "history": self._history_vec.copy(),
            "qpos": p.data.qpos[p.robot_qpos_ids].astype(np.float32),
            "point_cloud": cloud,
        }
        if target_mask:
            obs["target_mask"] = mask
        return obs, raw

    def cloud_targets(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres (K, 3) and radii (K,) of the spheres the cameras cast rays at: each object in
        the scene (target, held and waiting ones), bounding radius + 5 mm."""
        return self.physics.data.xpos[self._cloud_bodies], self._cloud_radii

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        """Hold flags, success and every reward term for the current state."""
        p, ep, cfg = self.physics, self.ep, self.reward_config
        d = p.data
        c = p.contacts()
        t = ep.target_slot
        held = c.hand_part[self._held_slot_arr].any(axis=1) & ~c.table[self._held_slot_arr]
        target_in_hand = bool(c.hand_part[t].any() and not c.table[t])
        centre = d.xpos[self._target_body]
        dz = float(centre[2] - ep.target_rest_z)
        lift = R.lift_score(dz, cfg.lift_height)
        success = bool(dz >= cfg.lift_height and target_in_hand and held.all())
        part_contact = c.hand_part[t, self._active_parts_arr]
        off_os_contact = bool(c.hand_part[t, self._off_os_arr].any())
        raw = self._raw_terms(c, centre, held, part_contact, off_os_contact, lift)
        terms = {k: (v if self._enabled[k] else 0.0) for k, v in raw.items()}
        return {
            "reward": R.combine(terms, success, cfg),
            "terms": terms,
            "contributions": R.contributions(terms, success, cfg),
            "is_success": success,
            "held": held,
            "target_held": target_in_hand,
            "target_dz": dz,
            "lift_score": lift,
            "hand_table": bool(c.hand_table),
            # The grasp uses the commanded OS: every OS part touches the target, no other finger.
            "os_respected": bool(part_contact.all() and not off_os_contact),
        }

    def _raw_terms(
        self,
        c,
        centre: np.ndarray,
        held: np.ndarray,
        part_contact: np.ndarray,
        off_os_contact: bool,
        lift: float,
    ) -> dict[str, float]:
        """Each reward term's own value (unweighted by the enable switches) for the contact
        summary ``c`` and the target centre; records the first OS contact of the stage."""
        p, ep, cfg = self.physics, self.ep, self.reward_config
        d = p.data
        part_dist = (
            np.linalg.norm(d.site_xpos[self._active_sites] - centre, axis=1)
            - self._target_half_width
        )
        touching = bool(part_contact.any())
        if touching:
            ep.os_contact_made = True
        if self._held_slot_arr.size:
            rel = self._held_relative_positions(self._held_slot_arr)
            drift = np.linalg.norm(rel - ep.held_rel0, axis=1)
        else:
            drift = np.zeros(0)
        return {
            "succ": R.reward_succ(cfg.r_succ),
            "ina": R.reward_ina(d.qpos[self._idle_qpos], ep.idle_q0),
            "grasp": R.reward_grasp(
                part_dist,
                part_contact,
                lift,
                cfg.reach_scale,
                cfg.w_reach,
                cfg.w_contact,
                cfg.w_lift,
            ),
            "maintain": R.reward_maintain(
                touching, held, drift, cfg.w_maintain, cfg.maintain_scale
            ),
            "avoid": R.reward_avoid(
                c.hand_table,
                p.hand_table_clearance(),
                off_os_contact,
                ep.os_contact_made and not touching,
                cfg.w_table,
                cfg.w_near,
                cfg.near_distance,
                cfg.w_off_os,
            ),
        }

    # ------------------------------------------------------------------ export
    def stage_state(self, action: np.ndarray) -> StageState:
        """The current state as the start state of the next stage (target becomes held)."""
        p, ep = self.physics, self.ep
        if ep.stage >= MAX_STAGES:
            raise ValueError(f"stage {ep.stage} is the last stage: no next stage to start")
        slots = list(range(ep.stage))
        dofs = np.concatenate([p.arm_dof, p.hand_dof])
        return StageState(
            history=ep.history + [ep.opposition],
            objects=list(ep.objects),
            robot_qpos=p.robot_qpos(),
            robot_qvel=p.data.qvel[dofs].copy(),
            object_qpos=np.array([p.data.qpos[p.slot_qpos[s]] for s in slots]),
            object_qvel=np.array([p.data.qvel[p.slot_dof[s]] for s in slots]),
            action=np.asarray(action, dtype=np.float64).copy(),
        )

    def table_state(self) -> dict:
        """The objects waiting on the table for later stages (clutter), with their poses and
        velocities: the ``table_state`` that continues the scene at the next stage, where the
        first of them becomes the target and the rest keep waiting."""
        p, ep = self.physics, self.ep
        slots = range(ep.stage, ep.stage + len(ep.waiting))
        return {
            "objects": list(ep.waiting),
            "object_qpos": np.array([p.data.qpos[p.slot_qpos[s]] for s in slots]),
            "object_qvel": np.array([p.data.qvel[p.slot_dof[s]] for s in slots]),
        }


def check_object_poses(object_qpos: np.ndarray, name: str) -> None:
    """Free-joint poses (K, 7) of objects to start a stage with: positions inside the
    workspace (plus :data:`OBJECT_WORKSPACE_MARGIN`), unit quaternions."""
    qpos = np.reshape(object_qpos, (-1, 7))
    for k, pos in enumerate(qpos[:, :3]):
        check_within(
            pos,
            POSITION_LOW,
            POSITION_HIGH,
            f"{name} row {k} position (m)",
            tolerance=OBJECT_WORKSPACE_MARGIN,
        )
    check_unit_quaternions(qpos[:, 3:], name)


def action_to_targets(action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a (22,) action into (position (3,), quaternion (4,), hand joint targets (16,))."""
    return action[:3], axis_angle_to_quat(action[3:6]), action[6:]
