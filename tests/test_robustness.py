"""SeqGrasp-Robust-v0: the perturbations are seeded per episode (every method meets the same),
bounded as configured, undone at the next reset, the identity when switched off, and bad
actions still raise at once."""

import gymnasium as gym
import numpy as np
import pytest

import seqgrasp_env  # noqa: F401
from seqgrasp_env.env import SeqGraspEnv
from seqgrasp_env.robustness import RobustnessConfig, RobustnessWrapper

OPTS = {"opposition": "f1", "object": "box_m"}


def _roll(env, seed, n=6):
    obs, _ = env.reset(seed=seed, options=OPTS)
    start = env.unwrapped.task.ep.start_action.astype(np.float32)
    clouds, qpos = [obs["point_cloud"]], []
    for k in range(n):
        obs, *_ = env.step(start + 0.01 * k)
        clouds.append(obs["point_cloud"])
        qpos.append(obs["qpos"])
    return np.stack(clouds), np.stack(qpos)


def test_identity_when_switched_off():
    off = RobustnessConfig(0, 0, 0, 0, 0, 0, 0)
    a = _roll(RobustnessWrapper(SeqGraspEnv(), off), seed=3)
    b = _roll(SeqGraspEnv(), seed=3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_seeded_bounded_and_undone():
    env = gym.make("SeqGrasp-Robust-v0")
    c1, q1 = _roll(env, seed=5)
    c2, q2 = _roll(env, seed=5)
    np.testing.assert_array_equal(c1, c2)  # same seed, same perturbations
    np.testing.assert_array_equal(q1, q2)
    nominal, _ = _roll(SeqGraspEnv(), seed=5)
    shift = np.linalg.norm(c1[0].mean(0) - nominal[0].mean(0))
    assert 0 < shift < 0.02 + 0.02  # extrinsics (<= 2 cm + 2 deg at ~1 m) and noise
    env.reset(seed=5, options=OPTS)
    base = env.unwrapped
    g = base.physics.active_slot_geom[base.task.ep.target_slot]
    b = base.physics.slot_body[base.task.ep.target_slot]
    ref = SeqGraspEnv()
    ref.reset(seed=5, options=OPTS)
    ratio_mass = base.model.body_mass[b] / ref.model.body_mass[b]
    ratio_fric = base.model.geom_friction[g, 0] / ref.model.geom_friction[g, 0]
    assert 0.7 <= ratio_mass <= 1.3 and ratio_mass != 1.0
    assert 0.7 <= ratio_fric <= 1.3 and ratio_fric != 1.0
    # the state survives mj_setConst: the robot starts where the nominal env starts
    np.testing.assert_allclose(
        base.data.qpos[base.physics.robot_qpos_ids],
        ref.data.qpos[ref.physics.robot_qpos_ids],
        atol=1e-9,
    )
    env.reset(seed=6, options=OPTS)  # another episode: other factors, none compounding
    assert base.model.body_mass[b] / ref.model.body_mass[b] != ratio_mass
    assert 0.7 <= base.model.body_mass[b] / ref.model.body_mass[b] <= 1.3


def test_latency_applies_the_previous_action_and_bad_actions_raise_at_once():
    cfg = RobustnessConfig(0, 0, 0, 0, 0, 0, latency=1)
    lagged = RobustnessWrapper(SeqGraspEnv(), cfg)
    plain = SeqGraspEnv()
    lagged.reset(seed=2, options=OPTS)
    plain.reset(seed=2, options=OPTS)
    start = plain.task.ep.start_action.astype(np.float32)
    moved = start.copy()
    moved[2] -= 0.05
    o1, *_ = lagged.step(moved)  # applies the start action
    p1, *_ = plain.step(start)
    np.testing.assert_array_equal(o1["qpos"], p1["qpos"])
    o2, *_ = lagged.step(moved)  # now applies `moved`
    p2, *_ = plain.step(moved)
    np.testing.assert_array_equal(o2["qpos"], p2["qpos"])
    with pytest.raises(ValueError, match="NaN"):
        lagged.step(np.full(22, np.nan, np.float32))
    with pytest.raises(ValueError, match="dropout"):
        RobustnessConfig(dropout=1.5)


def test_each_point_is_perturbed_through_its_own_camera():
    """The cloud fuses two cameras: depth noise moves every point along the ray of the camera
    that saw it (the sensor records which), and each camera gets its own extrinsic error."""
    noise_only = RobustnessConfig(
        depth_noise_std=0.002,
        dropout=0,
        extrinsic_trans=0,
        extrinsic_rot_deg=0,
        mass_range=0,
        friction_range=0,
        latency=0,
    )
    env = RobustnessWrapper(SeqGraspEnv(), noise_only)
    obs, _ = env.reset(seed=4, options=OPTS)
    nominal, _ = SeqGraspEnv().reset(seed=4, options=OPTS)
    base = env.unwrapped
    which = base.sensor.last_point_cameras
    assert set(np.unique(which)) == {0, 1}  # both cameras see the box at the start
    cams = np.array([base.data.cam_xpos[c.cam_id] for c in base.sensor.cameras])
    moved = obs["point_cloud"].astype(np.float64) - nominal["point_cloud"]
    ray = nominal["point_cloud"] - cams[which]
    cos = np.abs((moved * ray).sum(1)) / (
        np.linalg.norm(moved, axis=1) * np.linalg.norm(ray, axis=1)
    )
    assert np.all(cos > 0.999)  # along its own camera's ray (the other camera's is ~90 deg off)
    # extrinsics only: the two cameras' points move by different rigid errors
    extr = RobustnessConfig(
        depth_noise_std=0,
        dropout=0,
        extrinsic_trans=0.02,
        extrinsic_rot_deg=0,
        mass_range=0,
        friction_range=0,
        latency=0,
    )
    env = RobustnessWrapper(SeqGraspEnv(), extr)
    obs, _ = env.reset(seed=4, options=OPTS)
    shift = obs["point_cloud"].astype(np.float64) - nominal["point_cloud"]
    s0, s1 = shift[which == 0], shift[which == 1]
    np.testing.assert_allclose(s0, s0[:1].repeat(len(s0), 0), atol=1e-6)  # rigid per camera
    np.testing.assert_allclose(s1, s1[:1].repeat(len(s1), 0), atol=1e-6)
    assert np.linalg.norm(s0[0] - s1[0]) > 1e-4
