"""Small kinematics helpers on top of MuJoCo: pose errors and damped-least-squares IK.

Used to find the home configuration and by the expert to seed arm postures; the env itself
drives the arm with the operational-space controller, not with IK.
"""

from __future__ import annotations

import mujoco
import numpy as np


def axis_angle_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """(3,) axis-angle -> (4,) unit quaternion (w, x, y, z), through ``mju_axisAngle2Quat``."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    quat = np.zeros(4)
    if angle < 1e-12:
        quat[0] = 1.0
        return quat
    mujoco.mju_axisAngle2Quat(quat, rotvec / angle, angle)
    return quat


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """(4,) quaternion -> (3,) axis-angle with angle in [0, pi], through ``mju_quat2Vel``."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, q, 1.0)
    return vel


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=np.float64).reshape(-1))
    return quat


def orientation_error(target_quat: np.ndarray, current_quat: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) that takes ``current`` to ``target``."""
    err = np.zeros(3)
    mujoco.mju_subQuat(err, target_quat, current_quat)  # expressed in the current frame
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, current_quat)
    return rot.reshape(3, 3) @ err


def solve_ik(
    model: mujoco.MjModel, data: mujoco.MjData, site: str, target_pos, target_quat,
    dof_ids: np.ndarray, qpos_ids: np.ndarray, *, posture: np.ndarray | None = None,
    iters: int = 300, damping: float = 1e-3, posture_gain: float = 0.05, tol: float = 1e-6,
) -> tuple[np.ndarray, float, float]:
    """Damped least-squares IK for ``site`` over the joints ``dof_ids`` (hinges only).

    Modifies ``data.qpos`` in place and returns (q, position error m, orientation error rad).
    A small null-space pull toward ``posture`` keeps the solution near a chosen posture.
    """
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    lo, hi = model.jnt_range[model.dof_jntid[dof_ids]].T
    target_quat = np.asarray(target_quat, float)
    for _ in range(iters):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        pos_err = np.asarray(target_pos) - data.site_xpos[sid]
        ori_err = orientation_error(target_quat, mat_to_quat(data.site_xmat[sid]))
        err = np.concatenate([pos_err, ori_err])
        if np.linalg.norm(err) < tol:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, sid)
        jac = np.vstack([jacp, jacr])[:, dof_ids]
        jjt = jac @ jac.T + damping * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, err)
        if posture is not None:
            null = np.eye(len(dof_ids)) - np.linalg.pinv(jac) @ jac
            dq += posture_gain * null @ (posture - data.qpos[qpos_ids])
        data.qpos[qpos_ids] = np.clip(data.qpos[qpos_ids] + dq, lo, hi)
    mujoco.mj_kinematics(model, data)
    pos_err = float(np.linalg.norm(np.asarray(target_pos) - data.site_xpos[sid]))
    ori_err = float(np.linalg.norm(orientation_error(target_quat, mat_to_quat(data.site_xmat[sid]))))
    return data.qpos[qpos_ids].copy(), pos_err, ori_err
