"""The planners work around the objects already in hand."""

import gymnasium as gym
import numpy as np
import pytest

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
from seqgrasp_env.expert import run_expert_episode
from seqgrasp_env.expert.poses import (
    F1_CLEAR_ROLLS,
    HELD_CLEARANCE,
    R_TOP,
    _roll_to_clear,
    held_drop,
    plan_f4,
    rot_z,
)
from seqgrasp_env.expert.rollout import held_points_in_palm
from seqgrasp_env.objects import get_object


def test_held_drop_is_the_lowest_held_point_below_the_hand():
    pts = np.array([[0.10, 0.0, 0.0], [0.14, -0.02, 0.01]])  # palm x points down in R_TOP
    assert held_drop(R_TOP, pts) == pytest.approx(0.14)
    assert held_drop(R_TOP, None) == 0.0 and held_drop(R_TOP, np.zeros((0, 3))) == 0.0
    # rolling the index side (+y) down lifts a point on the ring side (-y)
    assert held_drop(R_TOP @ rot_z(-0.5), pts[1:]) < 0.14


def test_roll_is_zero_without_held_objects_and_clears_when_it_can():
    pos, grip = np.array([0.6, 0.0, 0.03]), np.array([0.10, 0.035, 0.0])
    assert np.array_equal(_roll_to_clear(R_TOP, pos, grip, None), R_TOP)
    # an f3-like object hanging on the ring side, 3 cm below the pinch point
    held = np.array([[0.13, -0.03, 0.02]])
    rot = _roll_to_clear(R_TOP, pos, grip, held)
    assert not np.allclose(rot, R_TOP)
    room = (pos - rot @ grip)[2] - held_drop(rot, held) - HELD_CLEARANCE
    assert room >= 0.0
    rolls = [np.allclose(rot, R_TOP @ rot_z(r)) for r in F1_CLEAR_ROLLS]
    assert any(rolls)


def test_f4_comes_down_from_above_when_a_held_object_sticks_out_in_front():
    obj = get_object("box_m")
    pos = np.array([0.6, 0.0, obj.half_height])
    plain = plan_f4(obj, pos, 0.0, np.zeros(16))
    assert plain.approach[2] == pytest.approx(0.0)  # along the palm normal, horizontal
    front = np.array([[0.12, 0.02, 0.0]])  # an f2 object 12 cm in front of the palm
    held = plan_f4(obj, pos, 0.0, np.zeros(16), busy={"index", "middle"}, held_points=front)
    assert np.allclose(held.approach, [0.0, 0.0, -1.0])
    assert np.allclose(held.hand_pos, plain.hand_pos)


@pytest.fixture(scope="module")
def env():
    e = gym.make("SeqGrasp-v0", point_cloud=False)
    yield e
    e.close()


def test_held_points_follow_the_held_object(env):
    r = run_expert_episode(env, seed=3, options={"opposition": "f2", "object": "sphere_m"})
    assert r["success"]
    base = env.unwrapped
    pts = held_points_in_palm(base.physics, [0])
    centre = pts.mean(axis=0)
    hand_pos, hand_rot = base.physics.hand_pose()
    assert np.allclose(hand_pos + hand_rot @ centre, base.physics.slot_pos(0), atol=1e-9)
    # 24 points per great circle: the extent along any palm axis is within 1 % of the diameter
    assert np.ptp(pts, axis=0).max() == pytest.approx(2 * get_object("sphere_m").size[0], rel=0.01)


def test_f2_then_f4_lifts_both(env):
    """A large f4 target that the held f2 object used to push away during the side approach."""
    r1 = run_expert_episode(env, seed=11, options={"opposition": "f2", "object": "sphere_m"})
    assert r1["success"]
    r2 = run_expert_episode(
        env,
        seed=12,
        options={"init_state": env.unwrapped.stage_state(), "opposition": "f4", "object": "box_l"},
    )
    assert r2["success"], r2["info"]
    assert r2["info"]["held"].all() and r2["info"]["target_dz"] >= 0.10


@pytest.mark.parametrize("seed", [20, 21, 22, 23])
def test_f2_then_f1_pinches_a_flat_topped_target_against_the_straight_index(env, seed):
    """Without the approach clearance (F1_FIXED_CLEAR = 0) the descending index tip caught the
    cylinder's rim and shoved it along the fingers, out of the thumb's sweep: all four of these
    seeds failed (and 13 of 24 cylinder/box trials after this f2 grasp)."""
    r1 = run_expert_episode(env, seed=11, options={"opposition": "f2", "object": "sphere_m"})
    assert r1["success"]
    r2 = run_expert_episode(
        env,
        seed=seed,
        options={
            "init_state": env.unwrapped.stage_state(),
            "opposition": "f1",
            "object": "cylinder_ms",
        },
    )
    assert r2["success"], r2["info"]
    assert r2["info"]["held"].all() and r2["info"]["target_dz"] >= 0.10


def test_f1_against_a_straight_index_leaves_the_approach_clearance():
    from seqgrasp_env.expert.poses import (
        F1_FIXED_CLEAR,
        F1_INDEX_AXIS_Z,
        F1_INDEX_HALF,
        _finger_y0,
        plan_f1,
    )

    obj = get_object("cylinder_ms")
    pos = np.array([0.6, 0.0, obj.half_height])
    hand_q = np.zeros(16)
    hand_q[1] = 1.57  # the index straight down, holding an f2 object
    plan = plan_f1(obj, pos, 0.0, hand_q.copy(), busy={"index", "middle"}, hand_q=hand_q)
    rot = np.zeros(9)
    import mujoco

    mujoco.mju_quat2Mat(rot, plan.hand_quat)
    p_obj = rot.reshape(3, 3).T @ (pos - plan.hand_pos)  # the object centre, palm frame
    gap = np.hypot(p_obj[1] - _finger_y0("index"), p_obj[2] - F1_INDEX_AXIS_Z)
    assert F1_FIXED_CLEAR > 0
    assert gap == pytest.approx(obj.half_width + F1_INDEX_HALF + F1_FIXED_CLEAR, abs=1e-9)


@pytest.fixture(scope="module")
def f1_sphere_state(env):
    r = run_expert_episode(env, seed=11, options={"opposition": "f1", "object": "sphere_m"})
    assert r["success"]
    return env.unwrapped.stage_state()


@pytest.mark.parametrize("target", ["sphere_ms", "cylinder_ms"])
@pytest.mark.parametrize("seed", [30, 31, 32, 33])
def test_f1_then_f2_clamps_beside_the_pinched_sphere(env, f1_sphere_state, target, seed):
    """With the symmetric clamp plan the target overlapped the pinched sphere and all eight of
    these trials failed (the sphere rolled out of the pinch, or the target was never held)."""
    r = run_expert_episode(
        env,
        seed=seed,
        options={"init_state": f1_sphere_state, "opposition": "f2", "object": target},
    )
    assert r["success"], r["info"]
    assert r["info"]["held"].all() and r["info"]["target_dz"] >= 0.10
    assert r["info"]["os_respected"]  # the index's inner face and the middle touch the target


def test_f2_beside_a_pinch_keeps_clear_of_the_pinched_object_and_the_table(env, f1_sphere_state):
    """The plan itself: the target's centre is farther from every surface point of the pinched
    object than the target's half-width (the symmetric clamp plan was not), and the pitched
    hand keeps the pinched object above the table."""
    import mujoco

    from seqgrasp_env.expert.poses import plan_clamp, plan_f2

    env.reset(
        seed=30, options={"init_state": f1_sphere_state, "opposition": "f2", "object": "sphere_ms"}
    )
    base = env.unwrapped
    p = base.physics
    held = held_points_in_palm(p, base.task.ep.held_slots)
    hand_q = p.data.qpos[p.hand_qpos].copy()
    start_q = base.task.ep.start_action[6:].copy()
    obj = get_object("sphere_ms")
    pos = np.array([0.6, 0.0, obj.half_height])

    def centre_in_palm(plan):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, plan.hand_quat)
        rot = rot.reshape(3, 3)
        return rot, rot.T @ (pos - plan.hand_pos)

    kw = dict(busy={"thumb", "index"}, hand_q=hand_q, held_points=held)
    plan = plan_f2(obj, pos, 0.0, start_q.copy(), **kw)
    rot, c = centre_in_palm(plan)
    assert np.linalg.norm(held - c, axis=1).min() > obj.half_width
    assert held_drop(rot, held) + HELD_CLEARANCE <= plan.hand_pos[2] + 1e-9
    assert not np.allclose(rot, R_TOP)  # pitched: top-down, the sphere would reach the table
    _, c_sym = centre_in_palm(plan_clamp("f2", obj, pos, 0.0, start_q.copy(), **kw))
    assert np.linalg.norm(held - c_sym, axis=1).min() < obj.half_width
