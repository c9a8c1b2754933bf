"""Small rotation helpers on top of MuJoCo's ``mju_*`` functions: conversions and pose errors.

Used by the task (action <-> targets), the expert (grasp orientations) and the
operational-space controller (its orientation error is :func:`orientation_error`).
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


def orientation_error(
    target_quat: np.ndarray,
    current_quat: np.ndarray,
    current_mat: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Rotation vector (world frame) that takes ``current`` to ``target``.

    ``mju_subQuat`` gives the error in the current frame; it is rotated to the world by the
    current rotation matrix. Pass ``current_mat`` ((9,) or (3, 3), the matrix of
    ``current_quat``) when it is at hand, as the controller does with ``site_xmat``: it is then
    used as is instead of being rebuilt with ``mju_quat2Mat``. ``out``, a (3,) float64 buffer,
    receives the current-frame error (no allocation for it).
    """
    err = np.zeros(3) if out is None else out
    mujoco.mju_subQuat(err, target_quat, current_quat)  # expressed in the current frame
    if current_mat is None:
        current_mat = np.zeros(9)
        mujoco.mju_quat2Mat(current_mat, current_quat)
    return current_mat.reshape(3, 3) @ err
