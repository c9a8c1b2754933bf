"""Run the expert in a SeqGrasp env: plan from the privileged object pose, then execute."""

from __future__ import annotations

import mujoco
import numpy as np

from seqgrasp_env.expert.executor import ExecutorConfig, scripted_actions
from seqgrasp_env.expert.poses import GraspPlan, plan_grasp
from seqgrasp_env.objects import get_object


def _yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _surface_points(obj) -> np.ndarray:
    """(N, 3) points on the object's surface in its own frame that include its extreme points
    along every direction the planners tilt the hand by (corners, rims, a sphere's axes and
    diagonals)."""
    if obj.kind == "box":
        return np.array(np.meshgrid(*[(-h, h) for h in obj.size])).reshape(3, -1).T
    ang = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    if obj.kind == "cylinder":
        r, h = obj.size
        return np.concatenate([r * ring + [0, 0, h], r * ring - [0, 0, h]])
    r = obj.size[0]
    dirs = np.concatenate([ring, np.roll(ring, 1, axis=1), np.roll(ring, 2, axis=1)])
    return r * dirs


def held_points_in_palm(p, slots: list[int]) -> np.ndarray:
    """(N, 3) surface points of the objects already in hand, in the palm frame (empty with none).

    The fingers that hold them keep their joint targets in later stages, so these points move
    rigidly with the palm: a planner finds how low they reach for any hand orientation it tries
    (:func:`seqgrasp_env.expert.poses.held_drop`)."""
    if not slots:
        return np.zeros((0, 3))
    hand_pos, hand_rot = p.hand_pose()
    pts = []
    for s in slots:
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(p.slot_quat(s), dtype=np.float64))
        world = p.slot_pos(s) + _surface_points(get_object(p.slot_objects[s])) @ rot.reshape(3, 3).T
        pts.append((world - hand_pos) @ hand_rot)
    return np.concatenate(pts)


def plan_for_env(env) -> tuple[GraspPlan, np.ndarray]:
    """Plan the current stage's grasp of a freshly reset env; returns (plan, start action)."""
    base = env.unwrapped
    task, p = base.task, base.physics
    ep = task.ep
    obj = get_object(ep.objects[-1])
    pos, quat = p.slot_pos(ep.target_slot), p.slot_quat(ep.target_slot)
    start = ep.start_action.copy()
    hand_q = p.data.qpos[p.hand_qpos].copy()
    plan = plan_grasp(
        ep.opposition,
        obj,
        pos,
        _yaw(quat),
        start[6:],
        ep.history,
        hand_q=hand_q,
        held_points=held_points_in_palm(p, ep.held_slots),
    )
    return plan, start


def execute(env, actions: list[np.ndarray], on_step=None) -> tuple[dict, bool]:
    """Step ``env`` through ``actions`` (stopping at the episode's end); returns (last info,
    truncated). ``on_step(k, action, obs, reward, info)`` runs after step k, e.g. to record."""
    info, truncated = {}, False
    for k, a in enumerate(actions):
        a = a.astype(np.float32)
        obs, r, terminated, truncated, info = env.step(a)
        if on_step is not None:
            on_step(k, a, obs, r, info)
        if terminated or truncated:
            break
    return info, truncated


def run_expert_episode(
    env,
    seed: int | None = None,
    options: dict | None = None,
    cfg: ExecutorConfig = ExecutorConfig(),  # noqa: B008  (frozen: immutable)
    record: bool = False,
    on_step=None,
) -> dict:
    """Reset, plan, execute. Returns success, final info and (optionally) the trajectory.

    ``on_step`` is passed to :func:`execute` (called after every step)."""
    obs, info = env.reset(seed=seed, options=options)
    plan, start = plan_for_env(env)
    actions = scripted_actions(plan, start, cfg)
    traj = {"observations": [obs], "actions": [], "rewards": [], "infos": [info]}

    def step_hook(k, a, obs, r, info):
        if record:
            traj["observations"].append(obs)
            traj["actions"].append(a)
            traj["rewards"].append(r)
            traj["infos"].append(info)
        if on_step is not None:
            on_step(k, a, obs, r, info)

    info, truncated = execute(env, actions, step_hook)
    return {
        "success": bool(info["is_success"]),
        "info": info,
        "plan": plan,
        "trajectory": traj if record else None,
        "steps": len(actions),
        "truncated": truncated,
    }


def hold(infos: list[dict]) -> bool:
    """Hold(tau, h_{i-1}) of Algorithm 1: every earlier object is still held at the end of the
    trajectory (own contact with the hand, not on the table; ``info["held"]`` from the env)."""
    if not infos:
        raise ValueError("Hold needs a non-empty trajectory of env infos")
    return bool(np.all(infos[-1]["held"]))


def trial_succeeded(infos: list[dict], lift_height: float = 0.10) -> bool:
    """Algorithm 1's acceptance test: Delta z_b(tau) > 10 cm and Hold(tau, h_{i-1})."""
    last = infos[-1]
    return bool(last["target_dz"] >= lift_height and last["target_held"] and hold(infos))
