"""Operational-space controller: converges, holds, and carries the arm against gravity."""

import mujoco
import numpy as np

from seqgrasp_env.controller import OperationalSpaceController
from seqgrasp_env.kinematics import axis_angle_to_quat, mat_to_quat, orientation_error
from seqgrasp_env.models.scene import SceneConfig
from seqgrasp_env.physics import ARM_HOME, Physics


def _setup():
    p = Physics(SceneConfig(arm_actuation="motor"))  # the Python OSC drives torque motors
    p.go_home()
    ctrl = OperationalSpaceController(
        p.model, p.data, p.hand_site, p.arm_dof, p.arm_qpos, p.arm_torque_limit, ARM_HOME
    )
    return p, ctrl


def _run(p, ctrl, seconds):
    errs = []
    for _ in range(int(seconds / p.model.opt.timestep)):
        mujoco.mj_step1(p.model, p.data)
        p.data.ctrl[p.arm_act] = ctrl.compute_torque()
        mujoco.mj_step2(p.model, p.data)
        e = ctrl.pose_error()
        errs.append((np.linalg.norm(e[:3]), np.linalg.norm(e[3:])))
    return np.array(errs)


def test_osc_pose_step_converges_and_holds():
    p, ctrl = _setup()
    pos0, rot0 = p.hand_pose()
    target_pos = pos0 + np.array([0.06, -0.05, -0.06])  # |d| = 0.098 m
    assert np.linalg.norm(target_pos - pos0) > 0.095
    turn = axis_angle_to_quat(np.deg2rad(30) * np.array([0.0, 0.0, 1.0]))
    q0 = mat_to_quat(rot0)
    target_quat = np.zeros(4)
    mujoco.mju_mulQuat(target_quat, turn, q0)  # 30 deg about world z
    ctrl.set_target(target_pos, target_quat)
    errs = _run(p, ctrl, 2.0)
    pos_err, ori_err = errs[-1]
    assert pos_err < 0.005, f"position error after 2 s: {pos_err * 1e3:.2f} mm"
    assert np.rad2deg(ori_err) < 3.0, f"orientation error after 2 s: {np.rad2deg(ori_err):.2f} deg"
    # and it holds: one more second stays inside the tolerance
    hold = _run(p, ctrl, 1.0)
    assert hold[:, 0].max() < 0.005 and np.rad2deg(hold[:, 1].max()) < 3.0
    # it really moved (not a trivially satisfied target)
    pos1, rot1 = p.hand_pose()
    assert np.linalg.norm(pos1 - pos0) > 0.09
    assert np.linalg.norm(orientation_error(mat_to_quat(rot1), q0)) > np.deg2rad(27)


def test_arm_does_not_sag_under_gravity():
    p, ctrl = _setup()
    pos0, rot0 = p.hand_pose()
    ctrl.set_target(pos0, mat_to_quat(rot0))
    errs = _run(p, ctrl, 2.0)
    assert errs[:, 0].max() < 1e-3, f"sag {errs[:, 0].max() * 1e3:.3f} mm"


def test_without_gravity_compensation_the_arm_would_sag():
    """The bias term is what holds the arm: zero torque lets it fall (the test above can fail)."""
    p, _ = _setup()
    pos0, _ = p.hand_pose()
    for _ in range(250):
        mujoco.mj_step(p.model, p.data)
    assert np.linalg.norm(p.hand_pose()[0] - pos0) > 0.01


def test_pose_error_is_kinematics_orientation_error():
    """One orientation error: the controller's equals kinematics.orientation_error bit for bit
    when given the site matrix, and the quaternion-only path agrees to rounding."""
    p, ctrl = _setup()
    pos0, rot0 = p.hand_pose()
    turn = axis_angle_to_quat(np.array([0.2, -0.3, 0.4]))
    target = np.zeros(4)
    mujoco.mju_mulQuat(target, turn, mat_to_quat(rot0))
    ctrl.set_target(pos0 + 0.01, target)
    _run(p, ctrl, 0.05)  # somewhere off the target
    e = ctrl.pose_error()
    xmat = p.data.site_xmat[p.hand_site]
    quat = mat_to_quat(xmat)
    assert np.linalg.norm(e[3:]) > 0.1
    np.testing.assert_array_equal(e[3:], orientation_error(target, quat, xmat))
    np.testing.assert_allclose(e[3:], orientation_error(target, quat), rtol=0, atol=1e-12)
