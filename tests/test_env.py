"""SeqGrasp-v0 conformance: API checks, determinism, bad input, rendering, a real grasp."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from seqgrasp_env import rewards as R
from seqgrasp_env.expert import run_expert_episode
from seqgrasp_env.objects import OBJECT_NAMES
from seqgrasp_env.opposition import OPPOSITION_SPACES
from seqgrasp_env.state import StageState


def _rollout(env, seed, n=15):
    obs, info = env.reset(seed=seed, options={"opposition": "f1", "object": "box_m"})
    start = env.unwrapped.task.ep.start_action.astype(np.float32)
    traj = [obs]
    rng = np.random.default_rng(0)
    for _ in range(n):
        a = start + rng.normal(0, 0.02, 22).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        traj.append(obs)
    return traj, env.unwrapped.physics.data.qpos.copy()


def test_gymnasium_check_env(env):
    check_env(env.unwrapped, skip_render_check=True)


def test_sb3_check_env():
    from stable_baselines3.common import env_checker as sb3

    sb3.check_env(gym.make("SeqGrasp-v0").unwrapped, warn=True)


def test_spaces_match_design():
    e = gym.make("SeqGrasp-v0", n_points=128)
    obs_space = e.observation_space
    assert obs_space["opposition"].shape == (4,)
    assert obs_space["history"].shape == (8,)
    assert obs_space["qpos"].shape == (23,)
    assert obs_space["point_cloud"].shape == (128, 3)
    assert e.action_space.shape == (22,)
    obs, _ = e.reset(seed=0)
    assert obs["point_cloud"].shape == (128, 3)
    np.testing.assert_array_equal(obs["history"], -np.ones(8, np.float32))
    assert e.unwrapped.dt == pytest.approx(0.05)


def test_spaces_module_agrees_with_models_and_env():
    from seqgrasp_env import spaces as S
    from seqgrasp_env.models import allegro, panda

    assert S.ARM_DOF == len(panda.JOINT_NAMES) and S.HAND_DOF == len(allegro.JOINT_NAMES)
    assert S.QPOS_DIM == 23 and S.ACTION_DIM == 22 and S.HISTORY_DIM == 8
    e = gym.make("SeqGrasp-v0", n_points=64).unwrapped
    assert e.observation_space == S.observation_space(64)
    assert e.action_space == S.action_space()
    assert set(e.observation_space.spaces) == set(S.OBS_KEYS)
    assert e.physics.robot_qpos().shape == (S.QPOS_DIM,)


def test_same_seed_is_bit_identical(env):
    a, qa = _rollout(env, seed=7)
    b, qb = _rollout(env, seed=7)
    np.testing.assert_array_equal(qa, qb)
    for oa, ob in zip(a, b):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])


def test_different_seeds_give_different_target_poses(env):
    poses = []
    for seed in range(4):
        env.reset(seed=seed, options={"object": "box_m", "opposition": "f1"})
        p = env.unwrapped.physics
        poses.append(np.concatenate([p.slot_pos(0), p.slot_quat(0)]))
    poses = np.array(poses)
    assert len({tuple(np.round(x, 6)) for x in poses}) == 4
    offsets = poses[:, :2] - [0.6, 0.0]
    assert np.all(np.abs(offsets) <= 0.1 + 1e-9)


def test_bad_actions_raise(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(21, np.float32))
    a = env.action_space.sample()
    a[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(a)
    a[3] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(a)


def test_out_of_range_action_is_clipped_and_counted(env):
    env.reset(seed=0, options={"opposition": "f1"})
    a = env.unwrapped.task.ep.start_action.astype(np.float32)
    a[6] = 5.0  # far beyond ffj0's range
    a[0] = -3.0
    _, _, _, _, info = env.step(a)
    assert info["action_clipped"] == 2
    assert info["action_clipped_total"] == 2
    ctrl = env.unwrapped.physics.data.ctrl[env.unwrapped.physics.hand_act[0]]
    assert ctrl == pytest.approx(0.47, abs=1e-6)


def test_reset_options_validation(env):
    with pytest.raises(ValueError, match="unknown object.*valid"):
        env.reset(seed=0, options={"object": "teapot"})
    with pytest.raises(ValueError, match="unknown opposition space.*valid"):
        env.reset(seed=0, options={"opposition": "f9"})
    with pytest.raises(ValueError, match="not an opposition space"):
        env.reset(seed=0, options={"opposition": [1, 0, 1, 0]})
    with pytest.raises(ValueError, match="stage must be one of"):
        env.reset(seed=0, options={"stage": 4})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"colour": "red"})
    obs, info = env.reset(seed=0, options={"opposition": [0, 0, 1, 1], "object": OBJECT_NAMES[3]})
    assert info["opposition"] == "f3" and info["object"] == OBJECT_NAMES[3]
    np.testing.assert_array_equal(obs["opposition"], OPPOSITION_SPACES["f3"])


def test_reward_equals_combination_of_terms(env):
    cfg = R.RewardConfig()
    env.reset(seed=3, options={"opposition": "f1", "object": "sphere_m"})
    start = env.unwrapped.task.ep.start_action.astype(np.float32)
    for _ in range(10):
        obs, r, _, _, info = env.step(start)
        terms = {t: info[f"reward_raw_{t}"] for t in R.TERMS}
        assert r == pytest.approx(R.combine(terms, info["is_success"], cfg))


def test_reward_terms_can_be_switched_off():
    e = gym.make("SeqGrasp-v0", reward_config=R.RewardConfig.without("grasp", "succ"))
    _, info = e.reset(seed=0)
    assert info["reward_grasp"] == 0.0 and info["reward_succ"] == 0.0
    assert info["reward_raw_grasp"] == 0.0 and info["reward_raw_succ"] == 0.0


def test_point_cloud_is_object_points_only_and_seeded(env):
    obs, info = env.reset(seed=5, options={"object": "cylinder_m", "opposition": "f1"})
    cloud = obs["point_cloud"]
    assert cloud.shape == (512, 3) and cloud.dtype == np.float32
    centre = env.unwrapped.physics.slot_pos(0)
    # every point lies on the cylinder (r 2.5 cm, half-height 3 cm)
    radial = np.linalg.norm(cloud[:, :2] - centre[:2], axis=1)
    assert radial.max() < 0.0251 and np.abs(cloud[:, 2] - centre[2]).max() < 0.0301
    assert info["point_cloud_raw_points"] > 100
    obs2, _ = env.reset(seed=5, options={"object": "cylinder_m", "opposition": "f1"})
    np.testing.assert_array_equal(cloud, obs2["point_cloud"])


def test_render_rgb_and_depth():
    e = gym.make("SeqGrasp-v0", render_mode="rgb_array", width=96, height=64)
    e.reset(seed=0)
    frame = e.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 5
    e.close()
    e = gym.make("SeqGrasp-v0", render_mode="depth_array", width=96, height=64)
    e.reset(seed=0)
    depth = e.render()
    assert depth.shape == (64, 96) and np.isfinite(depth).all() and depth.max() > depth.min()
    e.close()


def test_physics_blow_up_truncates_instead_of_crashing(env):
    env.reset(seed=0, options={"opposition": "f1"})
    p = env.unwrapped.physics
    p.data.qvel[p.slot_dof[0]] = 1e12  # an absurd state: MuJoCo flags it
    a = env.unwrapped.task.ep.start_action.astype(np.float32)
    obs, r, term, trunc, info = env.step(a)
    assert trunc and not term and info["sim_unstable"]
    assert all(np.isfinite(v).all() for v in obs.values())
    assert env.observation_space.contains(obs)


def test_scripted_f1_grasp_lifts_a_small_object(env):
    """No learning: the expert's thumb-index pinch lifts a 2 cm sphere by 10 cm."""
    res = run_expert_episode(env, seed=1, options={"opposition": "f1", "object": "sphere_s"})
    info = res["info"]
    assert info["target_dz"] >= 0.10, info
    assert info["target_held"] and info["is_success"]
    assert info["reward_succ"] > 0


def test_stage2_from_a_stage1_end_state_starts_with_the_object_held(env):
    res = run_expert_episode(env, seed=1, options={"opposition": "f1", "object": "sphere_s"})
    assert res["success"]
    state = env.unwrapped.stage_state()
    assert isinstance(state, StageState) and state.history == ["f1"]
    restored = StageState.from_dict(state.to_dict())
    with pytest.raises(ValueError, match="already in the grasp history"):
        env.reset(seed=2, options={"init_state": restored, "opposition": "f1"})
    obs, info = env.reset(
        seed=2, options={"init_state": restored, "opposition": "f4", "object": "box_m"}
    )
    assert info["stage"] == 2 and info["held_objects"] == ["sphere_s"]
    assert info["held"].tolist() == [True]
    np.testing.assert_array_equal(obs["history"][:4], OPPOSITION_SPACES["f1"])
    np.testing.assert_array_equal(obs["history"][4:], -np.ones(4))
    start = env.unwrapped.task.ep.start_action.astype(np.float32)
    for _ in range(10):  # holding still keeps the grip
        _, _, _, _, info = env.step(start)
    assert info["held"].tolist() == [True]


def test_os_respected_flags_a_grasp_with_the_wrong_fingers(env):
    """is_success follows the paper (lifted + held); os_respected tells whether f_i was used."""
    from seqgrasp_env.expert import scripted_actions
    from seqgrasp_env.expert.rollout import plan_for_env

    res = run_expert_episode(env, seed=1, options={"opposition": "f1", "object": "box_m"})
    assert res["info"]["is_success"] and res["info"]["os_respected"]
    # Command f3 (middle + ring) but pinch with thumb + index: lifted, yet not the OS asked for.
    env.reset(seed=1, options={"opposition": "f1", "object": "box_m"})
    plan, start = plan_for_env(env)
    env.reset(seed=1, options={"opposition": "f3", "object": "box_m"})
    for a in scripted_actions(plan, start):
        _, _, _, _, info = env.step(a.astype(np.float32))
    assert info["is_success"] and not info["os_respected"]


def test_hand_table_contact_is_reported_in_info(env):
    """info["hand_table"] (what the benchmark's hand-table failure category counts): False at
    the home posture, True once the hand is driven down into the table away from the object."""
    _, info = env.reset(seed=5, options={"opposition": "f1", "object": "sphere_s"})
    assert info["hand_table"] is False
    target = env.unwrapped.task.ep.start_action.astype(np.float32).copy()
    u = env.unwrapped
    obj = u.physics.slot_pos(u.task.ep.target_slot)
    target[:2] = [obj[0], obj[1] + (0.2 if obj[1] < 0 else -0.2)]  # 20 cm beside the object
    target[2] = -0.05  # below the table top
    contact = []
    for _ in range(60):
        _, _, _, _, info = env.step(target)
        contact.append(info["hand_table"])
    assert any(contact) and info["reward_raw_avoid"] > 0
