"""SeqDiffuser's motion side: reachability (IK), MuJoCo collision checks and an OMPL RRTConnect
arm path in the Panda's 7-D joint space.

A :class:`PlanningScene` is a private ``MjData`` on the env's model with a snapshot of the
env's state: checking a configuration never touches the simulation. The objects already in
hand move rigidly with the hand base (their pose relative to it is taken at the snapshot), the
hand's joints are set to the posture the path is flown with, and a configuration is in
collision when the robot or a held object penetrates the table or the target (the floor geom
collides with nothing, scene.py).

IK is dm_control's damped least squares (``dm_control.utils.inverse_kinematics``) on the hand
base site, from a given seed configuration; a solution outside the Panda's joint limits or off
the pose by more than the tolerances is refused. Planning first checks the straight joint-space
segment (deterministic, and enough in most of these table-top scenes); only if it collides does
OMPL's RRTConnect (the planner SeqGrasp and most grasp-then-plan pipelines use) run, followed by
OMPL's path simplifier. OMPL draws from its own process-wide seed generator; it is re-seeded
before every query from :data:`OMPL_SEED` and the query itself (:func:`query_seed`), so a path
depends only on its query, not on how many plans the process (an evaluation worker) made before.
What still varies is a query RRTConnect solves only near its time budget, on a slower machine.
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass

import mujoco
import numpy as np

from seqgrasp_env.kinematics import mat_to_quat
from seqgrasp_env.models import panda
from seqgrasp_env.physics import ARM_HOME

_OMPL_QUIET = False
#: Base of OMPL's per-query seed (:func:`query_seed`).
OMPL_SEED = 20261215


def _ompl():
    """Import OMPL (the ``ompl`` wheel, 2.x) and silence its info logging, once."""
    global _OMPL_QUIET
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError(
            "SeqDiffuser's planner needs OMPL: pip install 'ompl>=2.0.1,<3' "
            "(in the project's [policies] extra)"
        ) from e
    if not _OMPL_QUIET:
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)
        _OMPL_QUIET = True
    return ob, og


def query_seed(start_q: np.ndarray, goal_q: np.ndarray, hand_q: np.ndarray) -> int:
    """OMPL's seed for one query: :data:`OMPL_SEED` mixed with the query's exact float bytes
    (a pure function of the query; OMPL refuses 0)."""
    raw = np.concatenate([np.asarray(q, np.float64).ravel() for q in (start_q, goal_q, hand_q)])
    return 1 + (zlib.crc32(raw.tobytes(), OMPL_SEED) % (2**31 - 2))


def _seed_ompl(seed: int) -> None:
    """Re-seed OMPL's seed generator, from which the samplers and the path simplifier that a
    fresh ``SimpleSetup`` creates draw their seeds. OMPL logs an error when seeds were drawn
    before ("changing seed now will not lead to deterministic sampling"); that is about the
    generators that already exist, which a new query never uses, so the message is silenced."""
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed))
    finally:
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)


@dataclass(frozen=True)
class PlannerConfig:
    """Reachability, collision and RRTConnect settings.

    Attributes:
        ik_pos_tol: largest IK position error accepted (m).
        ik_rot_tol: largest IK orientation error accepted (rad).
        ik_max_steps: dm_control IK iterations per seed.
        ik_restarts: random seed postures tried after the given seed and home.
        table_depth: deepest allowed penetration (m) of robot or held objects into the table,
            floor or target along the path (0 = none).
        grasp_table_depth: the same at the grasp pose itself, where fingertips meet the table
            top and are pushed up by the contact: only gross collisions (palm or links into the
            table) are refused, 2 cm; the expert's own grasps reach 3.8 mm at p95 and 8 mm at
            most (training-side calibration in docs/methods/seqdiffuser.md). Shallower contact only
            lowers a candidate's rank.
        plan_time: RRTConnect time budget per query (s).
        resolution: state-validity checking resolution along a segment, as a fraction of the
            joint space's extent (~13 rad for the Panda): 0.001 = every ~0.013 rad, about 1 cm
            at the hand.
        waypoints: states of the interpolated path handed to the executor.
    """

    ik_pos_tol: float = 0.01
    ik_rot_tol: float = 0.05
    ik_max_steps: int = 100
    ik_restarts: int = 2
    table_depth: float = 0.0
    grasp_table_depth: float = 0.02
    plan_time: float = 1.0
    resolution: float = 0.001
    waypoints: int = 26


class PlanningScene:
    """Collision checks, FK and IK on a snapshot of a SeqGrasp env.

    Args:
        env: a reset ``SeqGrasp-v0`` env (wrappers allowed).
        config: :class:`PlannerConfig`.
    """

    def __init__(self, env, config: PlannerConfig = PlannerConfig()):
        base = env.unwrapped
        p, ep = base.physics, base.task.ep
        self.config = config
        self.model = p.model
        self.data = mujoco.MjData(self.model)
        mujoco.mj_copyData(self.data, self.model, p.data)
        mujoco.mj_kinematics(self.model, self.data)
        self.physics = p
        self.arm_qpos, self.hand_qpos = p.arm_qpos, p.hand_qpos
        self.hand_site = p.hand_site
        m = self.model
        robot_root = m.body_rootid[m.site_bodyid[p.hand_site]]
        geom_root = m.body_rootid[m.geom_bodyid]
        self.held_slots = list(ep.held_slots)
        held_geoms = [int(p.active_slot_geom[s]) for s in self.held_slots]
        self.target_geom = int(p.active_slot_geom[ep.target_slot])
        #: Geoms that move with the arm (robot links, hand, held objects) and the obstacles.
        self.moving = np.zeros(m.ngeom, dtype=bool)
        self.moving[geom_root == robot_root] = True
        self.moving[held_geoms] = True
        #: Held objects among the moving geoms (they may press on the target at the grasp).
        self.held_geom = np.zeros(m.ngeom, dtype=bool)
        self.held_geom[held_geoms] = True
        self.obstacle = np.zeros(m.ngeom, dtype=bool)
        self.obstacle[[p.table_geom, self.target_geom]] = True
        # Held objects' poses in the hand-base frame, fixed for the whole plan.
        hpos, hrot = self._hand_pose()
        self._held_rel = []
        for s in self.held_slots:
            adr = p.slot_qpos[s]
            pos = self.data.qpos[adr[:3]].copy()
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, self.data.qpos[adr[3:]])
            self._held_rel.append((adr, hrot.T @ (pos - hpos), hrot.T @ rot.reshape(3, 3)))
        self.lower = m.jnt_range[[m.jnt_qposadr.tolist().index(a) for a in self.arm_qpos], 0]
        self.upper = m.jnt_range[[m.jnt_qposadr.tolist().index(a) for a in self.arm_qpos], 1]
        self.start_arm = self.data.qpos[self.arm_qpos].copy()
        self.start_hand = self.data.qpos[self.hand_qpos].copy()
        self._ik_physics = None

    # ---- configurations ----------------------------------------------------------------------
    def _hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            self.data.site_xpos[self.hand_site].copy(),
            self.data.site_xmat[self.hand_site].reshape(3, 3).copy(),
        )

    def set_configuration(self, arm_q: np.ndarray, hand_q: np.ndarray | None = None) -> None:
        """Put the robot at (arm_q, hand_q) and the held objects with the hand; kinematics."""
        d = self.data
        d.qpos[self.arm_qpos] = arm_q
        if hand_q is not None:
            d.qpos[self.hand_qpos] = hand_q
        mujoco.mj_kinematics(self.model, d)
        if self._held_rel:
            hpos, hrot = self._hand_pose()
            for adr, rel_pos, rel_rot in self._held_rel:
                d.qpos[adr[:3]] = hpos + hrot @ rel_pos
                d.qpos[adr[3:]] = mat_to_quat(hrot @ rel_rot)
            mujoco.mj_kinematics(self.model, d)

    def hand_pose(self, arm_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """FK: hand-base position (3,) and quaternion (4,) at arm configuration ``arm_q``."""
        self.set_configuration(arm_q)
        pos, rot = self._hand_pose()
        return pos, mat_to_quat(rot)

    def penetrations(
        self, arm_q: np.ndarray, hand_q: np.ndarray | None = None
    ) -> list[tuple[int, int, float]]:
        """(moving geom, obstacle geom, depth) of every penetration at this configuration."""
        self.set_configuration(arm_q, hand_q)
        d = self.data
        mujoco.mj_collision(self.model, d)
        out = []
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if self.moving[g1] and self.obstacle[g2]:
                out.append((g1, g2, -float(c.dist)))
            elif self.moving[g2] and self.obstacle[g1]:
                out.append((g2, g1, -float(c.dist)))
        return [x for x in out if x[2] > 0.0]

    def in_collision(
        self,
        arm_q: np.ndarray,
        hand_q: np.ndarray | None = None,
        target_depth: float | None = None,
        table_depth: float | None = None,
        held_target_depth: float | None = None,
    ) -> bool:
        """Penetration deeper than ``table_depth`` (default ``config.table_depth``) into the
        table, or into the target deeper than ``target_depth`` (robot geoms) /
        ``held_target_depth`` (held objects; both default to the table's tolerance)."""
        tol = self.config.table_depth if table_depth is None else table_depth
        ttol = tol if target_depth is None else target_depth
        htol = ttol if held_target_depth is None else held_target_depth

        def limit(geom: int, obst: int) -> float:
            if obst != self.target_geom:
                return tol
            return htol if self.held_geom[geom] else ttol

        return any(depth > limit(g, obst) for g, obst, depth in self.penetrations(arm_q, hand_q))

    def within_limits(self, arm_q: np.ndarray) -> bool:
        return bool(np.all(arm_q >= self.lower) and np.all(arm_q <= self.upper))

    # ---- IK -----------------------------------------------------------------------------------
    def ik(
        self, pos: np.ndarray, quat: np.ndarray, seed_q: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Arm joints (7,) that put the hand base at (pos, quat), or None if unreachable.

        dm_control's IK from ``seed_q`` (default the snapshot's arm), then, if that fails, from
        the home posture and ``config.ik_restarts`` fixed random postures (damped least
        squares gets stuck at joint limits from a bad seed); limits and tolerances are checked
        on each result."""
        seeds = [self.start_arm if seed_q is None else np.asarray(seed_q, float), ARM_HOME]
        rng = np.random.default_rng(0)  # fixed: the same pose always gets the same answer
        seeds += [rng.uniform(self.lower, self.upper) for _ in range(self.config.ik_restarts)]
        for seed in seeds:
            q = self._ik_from(pos, quat, seed)
            if q is not None:
                return q
        return None

    def _ik_from(self, pos, quat, seed: np.ndarray) -> np.ndarray | None:
        from dm_control.mujoco import Physics, wrapper
        from dm_control.utils.inverse_kinematics import qpos_from_site_pose

        if self._ik_physics is None:  # dm_control wraps the same compiled model, own data
            self._ik_physics = Physics.from_model(wrapper.MjModel(self.model))
            # An unreachable pose is an expected answer here, not a warning per candidate.
            logging.getLogger("absl").setLevel(logging.ERROR)
        phys = self._ik_physics
        phys.data.qpos[:] = self.data.qpos
        phys.data.qpos[self.arm_qpos] = seed
        res = qpos_from_site_pose(
            phys,
            "hand_base",
            target_pos=np.asarray(pos, float),
            target_quat=np.asarray(quat, float),
            joint_names=list(panda.JOINT_NAMES),
            max_steps=self.config.ik_max_steps,
            inplace=True,
        )
        q = np.asarray(res.qpos)[self.arm_qpos].copy()
        if not self.within_limits(q):
            return None
        got_pos, got_quat = self.hand_pose(q)
        err = np.zeros(3)
        mujoco.mju_subQuat(err, np.asarray(quat, float), got_quat)
        if (
            np.linalg.norm(got_pos - pos) > self.config.ik_pos_tol
            or np.linalg.norm(err) > self.config.ik_rot_tol
        ):
            return None
        return q

    # ---- planning -----------------------------------------------------------------------------
    def segment_free(
        self, q0: np.ndarray, q1: np.ndarray, hand_q: np.ndarray | None = None
    ) -> bool:
        """The straight joint-space segment q0 -> q1 is collision-free at ``config.resolution``."""
        extent = float(np.linalg.norm(self.upper - self.lower))
        n = max(int(np.ceil(np.linalg.norm(q1 - q0) / (self.config.resolution * extent))), 1)
        return not any(self.in_collision(q0 + (k / n) * (q1 - q0), hand_q) for k in range(n + 1))

    def resample(self, path: np.ndarray) -> np.ndarray:
        """(P, 7) path -> exactly ``config.waypoints`` states, evenly spaced by joint-space arc
        length (start and goal kept)."""
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        if s[-1] <= 0:
            return np.repeat(path[:1], self.config.waypoints, axis=0)
        t = np.linspace(0.0, s[-1], self.config.waypoints)
        return np.stack([np.interp(t, s, path[:, j]) for j in range(path.shape[1])], axis=1)

    def plan(
        self,
        start_q: np.ndarray,
        goal_q: np.ndarray,
        hand_q: np.ndarray | None = None,
        time_limit: float | None = None,
    ) -> tuple[np.ndarray | None, str]:
        """A collision-free path from ``start_q`` to ``goal_q`` with the hand at ``hand_q``:
        the straight segment if it is free, else RRTConnect + simplification.

        Returns ``(path, "")`` with ``path`` (W, 7) (W = ``config.waypoints``, start and goal
        included, evenly spaced) or ``(None, reason)``: the start or goal in collision or
        outside the limits, or no path found in the time budget. Never raises for an
        infeasible query.
        """
        start_q, goal_q = np.asarray(start_q, float), np.asarray(goal_q, float)
        for name, q in (("start", start_q), ("goal", goal_q)):
            if not self.within_limits(q):
                return None, f"{name} configuration outside the joint limits"
            if self.in_collision(q, hand_q):
                return None, f"{name} configuration in collision"
        if self.segment_free(start_q, goal_q, hand_q):
            return self.resample(np.stack([start_q, goal_q])), ""
        return self._rrt_connect(start_q, goal_q, hand_q, time_limit)

    def _rrt_connect(self, start_q, goal_q, hand_q, time_limit) -> tuple[np.ndarray | None, str]:
        ob, og = _ompl()
        _seed_ompl(query_seed(start_q, goal_q, hand_q))
        space = ob.RealVectorStateSpace(len(start_q))
        bounds = ob.RealVectorBounds(len(start_q))
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper)):
            bounds.setLow(i, float(lo))
            bounds.setHigh(i, float(hi))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        buf = np.zeros(len(start_q))

        def valid(state) -> bool:
            for i in range(len(buf)):
                buf[i] = state[i]
            return not self.in_collision(buf, hand_q)

        ss.setStateValidityChecker(valid)
        ss.getSpaceInformation().setStateValidityCheckingResolution(self.config.resolution)
        start, goal = space.allocState(), space.allocState()
        for i in range(len(start_q)):
            start[i], goal[i] = float(start_q[i]), float(goal_q[i])
        ss.setStartAndGoalStates(start, goal)
        ss.setPlanner(og.RRTConnect(ss.getSpaceInformation()))
        solved = ss.solve(float(self.config.plan_time if time_limit is None else time_limit))
        if not (solved and ss.haveExactSolutionPath()):
            return None, "RRTConnect found no path in the time budget"
        ss.simplifySolution()
        path = ss.getSolutionPath()
        # Dense enough that resampling stays on the collision-checked segments' polyline.
        path.interpolate(max(4 * self.config.waypoints, path.getStateCount()))
        states = np.array(
            [
                [path.getState(k)[i] for i in range(len(start_q))]
                for k in range(path.getStateCount())
            ]
        )
        del path  # nanobind: do not keep OMPL's path object alive to interpreter exit
        return self.resample(states), ""
