"""Operational-space controller (OSC) for the Panda: hand-base pose target -> joint torques.

The law of robosuite's ``OSC_POSE`` (Khatib 1987), evaluated at every physics step:

    F      = Lambda (kp * e - kd * J qdot),           kd = 2 * zeta * sqrt(kp), zeta = 1
    tau    = J^T F + N^T M (kp_null (q_rest - q) - kd_null qdot) + c(q, qdot)

with the 6x7 Jacobian ``J`` of the hand-base site, the arm block ``M`` of the joint-space
inertia (it includes the hand carried by the arm), the task-space inertia
``Lambda = (J M^-1 J^T)^-1``, the dynamically consistent null-space projector
``N = I - J^+ J`` with ``J^+ = M^-1 J^T Lambda``, and the bias forces ``c`` (gravity and
Coriolis) from ``mjData.qfrc_bias``: the gravity compensation. Defaults (kp 150, damping
ratio 1) are robosuite's ``controllers/config/default/parts/osc_pose.json``; torques are
clipped to Franka's limits.

The controller runs between ``mj_step1`` and ``mj_step2`` so that every quantity belongs to
the current state (no one-step lag).

:class:`PluginOSC` is the same law compiled into the model as the MuJoCo actuator plugin
``seqgrasp.osc`` (``seqgrasp_env/native/osc_plugin.c``, ``SceneConfig(arm_actuation=
"osc_plugin")``): MuJoCo evaluates it inside ``mj_fwdActuation`` on the same state, so a
control step is one ``mujoco.mj_step(m, d, nstep)`` with no Python per physics step; the class
only writes the target into the arm actuators' ``ctrl``. The study that compared the two
(``git show 16a51ba:benchmarks/osc_equivalence.py``) is summarised in docs/design.md.
"""

from __future__ import annotations

import mujoco
import numpy as np

from seqgrasp_env.kinematics import orientation_error
from seqgrasp_env.models.arm_config import ARM_HOME, OSCConfig
from seqgrasp_env.native import plugin_config


def site_pose_error(
    data,
    site: int,
    target_pos: np.ndarray,
    target_quat: np.ndarray,
    quat_buf: np.ndarray,
    err_buf: np.ndarray,
) -> np.ndarray:
    """(6,) [position error, rotation-vector error] of ``site`` to the target, world frame.

    ``quat_buf`` (4,) and ``err_buf`` (3,) are caller-owned scratch buffers (no allocation per
    physics step beyond the result)."""
    e = np.empty(6)
    e[:3] = target_pos - data.site_xpos[site]
    xmat = data.site_xmat[site]
    mujoco.mju_mat2Quat(quat_buf, xmat)
    e[3:] = orientation_error(target_quat, quat_buf, xmat, out=err_buf)
    return e


class OperationalSpaceController:
    """Computes arm torques for a hand-base pose target.

    Args:
        model, data: the MuJoCo model and data.
        site: id of the controlled site (hand base).
        arm_dof: (7,) dof indices of the arm joints; arm_qpos: their qpos indices.
        torque_limit: (7,) symmetric torque limits.
        rest_posture: (7,) null-space posture target.
        arm_act: (7,) ids of the arm's torque motors, for :meth:`step` (``compute_torque``
            alone does not need them).
    """

    def __init__(
        self,
        model,
        data,
        site: int,
        arm_dof,
        arm_qpos,
        torque_limit,
        rest_posture,
        config: OSCConfig = OSCConfig(),  # noqa: B008  (frozen: immutable)
        arm_act=None,
    ):
        self.model, self.data, self.site = model, data, site
        self.arm_act = None if arm_act is None else np.asarray(arm_act)
        self.arm_dof = np.asarray(arm_dof)
        self.arm_qpos = np.asarray(arm_qpos)
        self.torque_limit = np.asarray(torque_limit, dtype=np.float64)
        self.rest_posture = np.asarray(rest_posture, dtype=np.float64)
        self.config = config
        self.kp = np.array([config.kp_pos] * 3 + [config.kp_ori] * 3)
        self.kd = 2.0 * config.damping_ratio * np.sqrt(self.kp)
        self.kd_null = 2.0 * np.sqrt(config.kp_null)
        nv = model.nv
        self._jac = np.zeros((6, nv))
        self._mfull = np.zeros((nv, nv))
        self._quat = np.zeros(4)
        self._err_ori = np.zeros(3)
        self._arm_block = np.ix_(self.arm_dof, self.arm_dof)
        # Contiguous arm dofs allow slicing instead of fancy indexing (cheaper per step).
        lo = int(self.arm_dof[0])
        self._contiguous = bool(np.array_equal(self.arm_dof, np.arange(lo, lo + len(self.arm_dof))))
        self._sl = slice(lo, lo + len(self.arm_dof))
        self.target_pos = np.zeros(3)
        self.target_quat = np.array([1.0, 0.0, 0.0, 0.0])

    def set_target(self, pos: np.ndarray, quat: np.ndarray) -> None:
        self.target_pos = np.asarray(pos, dtype=np.float64).copy()
        self.target_quat = np.asarray(quat, dtype=np.float64).copy()

    def pose_error(self) -> np.ndarray:
        """(6,) [position error, rotation-vector error] of the site, world frame."""
        return site_pose_error(
            self.data, self.site, self.target_pos, self.target_quat, self._quat, self._err_ori
        )

    def step(self, nstep: int) -> bool:
        """Advance ``nstep`` physics steps with the law evaluated every ``update_every`` of them
        (between ``mj_step1`` and ``mj_step2``, the torque held in between); False if the arm
        inertia became singular (the state is already garbage)."""
        if self.arm_act is None:
            raise ValueError("OperationalSpaceController.step needs the arm motors: pass arm_act")
        m, d, act = self.model, self.data, self.arm_act
        hold = self.config.update_every - 1
        for _ in range(nstep // self.config.update_every):
            mujoco.mj_step1(m, d)
            try:
                d.ctrl[act] = self.compute_torque()
            except np.linalg.LinAlgError:
                return False
            mujoco.mj_step2(m, d)
            if hold:
                mujoco.mj_step(m, d, hold)  # torque held (zero-order hold), stepped in C
        return True

    def compute_torque(self) -> np.ndarray:
        """(7,) arm torques for the current state (call after ``mj_step1``)."""
        m, d, cfg = self.model, self.data, self.config
        mujoco.mj_jacSite(m, d, self._jac[:3], self._jac[3:], self.site)
        mujoco.mj_fullM(m, d, self._mfull)
        if self._contiguous:
            jac = self._jac[:, self._sl]
            mass = self._mfull[self._sl, self._sl]
            qvel = d.qvel[self._sl]
            bias = d.qfrc_bias[self._sl]
        else:
            jac = self._jac[:, self.arm_dof]
            mass = self._mfull[self._arm_block]
            qvel = d.qvel[self.arm_dof]
            bias = d.qfrc_bias[self.arm_dof]
        err = self.pose_error()
        pn, on = np.linalg.norm(err[:3]), np.linalg.norm(err[3:])
        if pn > cfg.max_pos_error:
            err[:3] *= cfg.max_pos_error / pn
        if on > cfg.max_ori_error:
            err[3:] *= cfg.max_ori_error / on
        mass_inv = np.linalg.inv(mass)
        jm = jac @ mass_inv  # (6, 7)
        lam = np.linalg.inv(jm @ jac.T)  # (6, 6) task-space inertia
        force = lam @ (self.kp * err - self.kd * (jac @ qvel))
        tau = jac.T @ force
        if cfg.kp_null > 0:
            q = d.qpos[self.arm_qpos]
            tau_null = mass @ (cfg.kp_null * (self.rest_posture - q) - self.kd_null * qvel)
            # N^T tau_null with J^+ = M^-1 J^T Lambda  =>  N^T = I - J^T Lambda J M^-1.
            tau += tau_null - jac.T @ (lam @ (jm @ tau_null))
        tau += bias
        return np.clip(tau, -self.torque_limit, self.torque_limit)


class PluginOSC:
    """Target interface of the OSC compiled into the model (``SceneConfig.arm_actuation =
    "osc_plugin"``, the ``seqgrasp.osc`` actuator plugin of ``seqgrasp_env/native``).

    The law is :class:`OperationalSpaceController`'s, evaluated by MuJoCo inside
    ``mj_fwdActuation`` at every physics step, so a control step is one
    ``mujoco.mj_step(model, data, nstep)``. The gains, clipping, rest posture and controlled
    site live in the plugin instance's config attributes (:attr:`config` reads them back);
    the target lives in the 7 arm actuators' ``ctrl``: position (3) then quaternion (4, w x y z).

    Args:
        model, data: a model built with ``arm_actuation="osc_plugin"`` and its data.
        arm_act: (7,) ids of the arm actuators (all referencing one ``seqgrasp.osc`` instance).
        site: id of the controlled site, for :meth:`pose_error` (default: the plugin's site).
    """

    def __init__(self, model, data, arm_act, site: int | None = None):
        arm_act = np.sort(np.asarray(arm_act))
        inst = model.actuator_plugin[arm_act]
        if len(arm_act) != 7 or np.any(inst < 0) or np.any(inst != inst[0]):
            raise ValueError(
                "PluginOSC needs the 7 arm actuators of one seqgrasp.osc instance; "
                "build the scene with SceneConfig(arm_actuation='osc_plugin')"
            )
        self.model, self.data, self.arm_act = model, data, arm_act
        self.instance = int(inst[0])
        attrs = plugin_config(model, self.instance)
        self.site = (
            site
            if site is not None
            else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, attrs["site"])
        )
        self.config = OSCConfig(
            kp_pos=float(attrs["kp_pos"]),
            kp_ori=float(attrs["kp_ori"]),
            damping_ratio=float(attrs["damping_ratio"]),
            kp_null=float(attrs["kp_null"]),
            max_pos_error=float(attrs["max_pos_error"]),
            max_ori_error=float(attrs["max_ori_error"]),
        )
        self.rest_posture = np.array(attrs["rest"].split(), dtype=np.float64)
        self.ctrl_ids = model.actuator_ctrladr[arm_act].copy()
        self._pos_ids, self._quat_ids = self.ctrl_ids[:3], self.ctrl_ids[3:]
        self._gear = model.actuator_gear[model.actuator_outadr[arm_act], 0].copy()  # per output
        self._quat = np.zeros(4)
        self._err_ori = np.zeros(3)

    def set_target(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Write the hand-base target (world position, unit quaternion w x y z) to ctrl."""
        self.data.ctrl[self._pos_ids] = pos
        self.data.ctrl[self._quat_ids] = quat

    @property
    def target_pos(self) -> np.ndarray:
        return self.data.ctrl[self._pos_ids].copy()

    @property
    def target_quat(self) -> np.ndarray:
        return self.data.ctrl[self._quat_ids].copy()

    def pose_error(self) -> np.ndarray:
        """(6,) [position error, rotation-vector error] of the site, world frame (unclipped)."""
        return site_pose_error(
            self.data, self.site, self.target_pos, self.target_quat, self._quat, self._err_ori
        )

    def step(self, nstep: int) -> bool:
        """Advance ``nstep`` physics steps: one ``mj_step`` call, the law runs inside it."""
        mujoco.mj_step(self.model, self.data, nstep)
        return True

    def torque(self) -> np.ndarray:
        """(7,) joint torques of the last evaluation (``mj_forward``, or the start of the last
        ``mj_step``), clipped to the limits."""
        return self.data.actuator_force[self.model.actuator_outadr[self.arm_act]] * self._gear


def make_arm_controller(physics, osc: OSCConfig) -> OperationalSpaceController | PluginOSC:
    """The arm controller of a :class:`~seqgrasp_env.physics.Physics`, by its
    ``arm_actuation``: the in-model :class:`PluginOSC`, or the Python
    :class:`OperationalSpaceController` driving torque motors with the gains ``osc``. Both give
    ``set_target(pos, quat)`` and ``step(nstep)`` (a control step)."""
    p = physics
    if p.arm_actuation == "osc_plugin":
        return PluginOSC(p.model, p.data, p.arm_act, p.hand_site)
    return OperationalSpaceController(
        p.model,
        p.data,
        p.hand_site,
        p.arm_dof,
        p.arm_qpos,
        p.arm_torque_limit,
        ARM_HOME,
        osc,
        arm_act=p.arm_act,
    )
