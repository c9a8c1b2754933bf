"""OSC-scripted executor: pre-grasp, approach, closure of the OS fingers, lift, hold.

It turns a :class:`GraspPlan` into actions of the env's own ``Box(22)`` action space (absolute
hand-base pose + hand joint targets), so an expert trajectory replays in the env exactly like a
learned policy's. Each phase linearly interpolates the target from where the previous phase
ended (orientation by quaternion slerp through ``mujoco.mju_*``), then dwells to let the
controller settle.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from seqgrasp_env.expert.poses import GraspPlan
from seqgrasp_env.kinematics import axis_angle_to_quat, quat_to_axis_angle


@dataclass(frozen=True)
class ExecutorConfig:
    """Phase durations in control steps (20 Hz) and the lift height.

    The sum (default 110 steps, 5.5 s) must fit the env's horizon (default 150).
    """

    pregrasp_steps: int = 25
    approach_steps: int = 20
    close_steps: int = 15
    lift_steps: int = 25
    settle_steps: int = 5
    hold_steps: int = 10
    #: Lift of the hand (m): above the 10 cm success line with margin for slip.
    lift_height: float = 0.15

    @property
    def total_steps(self) -> int:
        return (
            self.pregrasp_steps
            + self.approach_steps
            + self.close_steps
            + self.lift_steps
            + 3 * self.settle_steps
            + self.hold_steps
        )


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Quaternion slerp via MuJoCo: q0 * exp(t * log(q0^-1 q1))."""
    if np.dot(q0, q1) < 0:
        q1 = -q1
    vel = np.zeros(3)
    mujoco.mju_subQuat(vel, q1, q0)  # q1 = q0 * exp(vel)
    out = q0.copy()
    mujoco.mju_quatIntegrate(out, vel, t)
    return out


def _segment(a0: np.ndarray, a1: np.ndarray, steps: int) -> list[np.ndarray]:
    """``steps`` actions moving from a0 to a1 (a1 included), smooth-step timing."""
    q0, q1 = axis_angle_to_quat(a0[3:6]), axis_angle_to_quat(a1[3:6])
    out = []
    for k in range(1, steps + 1):
        s = k / steps
        s = s * s * (3 - 2 * s)  # zero velocity at both ends
        a = a0 + s * (a1 - a0)
        a[3:6] = quat_to_axis_angle(_slerp(q0, q1, s))
        out.append(a)
    return out


def _action(pos, quat, hand_q) -> np.ndarray:
    return np.concatenate([pos, quat_to_axis_angle(quat), hand_q])


def scripted_actions(
    plan: GraspPlan, start_action: np.ndarray, cfg: ExecutorConfig = ExecutorConfig()
) -> list[np.ndarray]:
    """The whole open-loop action sequence of one grasp, starting from ``start_action``."""
    start = np.asarray(start_action, dtype=np.float64).copy()
    pre_pos = plan.hand_pos - plan.approach * plan.approach_distance
    pre = _action(pre_pos, plan.hand_quat, plan.open_q)
    at = _action(plan.hand_pos, plan.hand_quat, plan.open_q)
    close_pos = plan.hand_pos if plan.close_pos is None else plan.close_pos
    closed = _action(close_pos, plan.hand_quat, plan.close_q)
    lifted = closed.copy()
    lifted[2] += cfg.lift_height
    acts: list[np.ndarray] = []
    acts += _segment(start, pre, cfg.pregrasp_steps) + [pre] * cfg.settle_steps
    acts += _segment(pre, at, cfg.approach_steps) + [at] * cfg.settle_steps
    acts += _segment(at, closed, cfg.close_steps) + [closed] * cfg.settle_steps
    acts += _segment(closed, lifted, cfg.lift_steps) + [lifted] * cfg.hold_steps
    return acts
