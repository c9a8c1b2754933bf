"""The native vector env (vector_entry_point): same observations and results as N single envs
with the same seeds and actions, autoreset in next-step mode, masked resets, bad input."""

import gymnasium as gym
import numpy as np
import pytest

from seqgrasp_env.vector import SeqGraspVectorEnv


def _singles_like(n, **kwargs):
    return [gym.make("SeqGrasp-v0", **kwargs) for _ in range(n)]


@pytest.mark.parametrize("point_cloud", [False, True])
def test_native_vector_env_equals_n_single_envs(point_cloud):
    n, horizon = 3, 6
    vec = gym.make_vec(
        "SeqGrasp-v0",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        max_episode_steps=horizon,
        point_cloud=point_cloud,
        stage=2,
    )
    assert isinstance(vec.unwrapped, SeqGraspVectorEnv)
    singles = _singles_like(n, max_episode_steps=horizon, point_cloud=point_cloud, stage=2)
    obs_v, info_v = vec.reset(seed=11)
    for i, env in enumerate(singles):
        obs, info = env.reset(seed=11 + i)  # int seed -> seed + i, as Gymnasium's vector envs
        assert all(np.array_equal(obs[k], obs_v[k][i]) for k in obs)
        assert info["object"] == info_v["object"][i]
    rng = np.random.default_rng(0)
    done = [False] * n
    ends = 0
    for _ in range(2 * horizon + 2):
        actions = rng.uniform(
            vec.single_action_space.low, vec.single_action_space.high, (n, 22)
        ).astype(np.float32)
        obs_v, rew_v, term_v, trunc_v, info_v = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:  # next-step autoreset: this step is the reset
                obs, info = env.reset()
                rew, term, trunc = 0.0, False, False
            else:
                obs, rew, term, trunc, info = env.step(actions[i])
            done[i] = term or trunc
            ends += done[i]
            assert all(np.array_equal(obs[k], obs_v[k][i]) for k in obs)
            assert (rew, term, trunc) == (rew_v[i], term_v[i], trunc_v[i])
            assert info["is_success"] == info_v["is_success"][i]
            assert info["reward_grasp"] == info_v["reward_grasp"][i]
    assert ends == 2 * n  # every env was truncated twice and reset in the vector env too
    vec.close()


def test_masked_reset_and_bad_input():
    vec = SeqGraspVectorEnv(num_envs=2, point_cloud=False)
    obs, _ = vec.reset(seed=[3, 4])
    before = obs["qpos"][1].copy()
    vec.step(np.stack([vec.envs[i].task.ep.start_action for i in range(2)]).astype(np.float32))
    moved = vec._batched_obs()["qpos"][1]
    obs, info = vec.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs["qpos"][1], moved)  # env 1 kept its state
    assert info["_stage"].tolist() == [True, False]
    assert not np.array_equal(before, moved)
    with pytest.raises(ValueError, match="actions must have shape"):
        vec.step(np.zeros((3, 22), np.float32))
    time0 = [e.physics.data.time for e in vec.envs]
    nan = np.zeros((2, 22), np.float32)
    nan[1, 4] = np.nan
    with pytest.raises(ValueError, match=r"envs \[1\] hold NaN"):
        vec.step(nan)
    assert [e.physics.data.time for e in vec.envs] == time0  # no env stepped
    with pytest.raises(ValueError, match="never reset"):
        SeqGraspVectorEnv(num_envs=2, point_cloud=False).reset(
            options={"reset_mask": np.array([True, False])}
        )
    with pytest.raises(ValueError, match="2 entries"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="num_envs"):
        SeqGraspVectorEnv(num_envs=0)
    vec.close()


def test_merged_infos_have_gymnasiums_vector_layout():
    from gymnasium.vector import VectorEnv

    from seqgrasp_env.vector import merge_infos

    envs = [gym.make("SeqGrasp-v0", point_cloud=False, stage=2) for _ in range(3)]
    for i, e in enumerate(envs):
        e.reset(seed=i)
    infos = [e.step(e.action_space.sample())[4] for e in envs]
    infos[1] = dict(infos[1], only_here=1.5)  # a key one env lacks: masked
    ref, base = {}, VectorEnv.__new__(VectorEnv)
    base.num_envs = 3
    for i, info in enumerate(infos):
        ref = base._add_info(ref, info, i)
    ours = merge_infos(infos)
    assert set(ours) == set(ref)
    for k, expected in ref.items():
        assert ours[k].dtype == expected.dtype and ours[k].shape == expected.shape, k
        for x, y in zip(ours[k], expected):
            assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y, k
    assert ours["_only_here"].tolist() == [False, True, False]


def test_per_env_reset_options_start_each_env_where_asked():
    vec = SeqGraspVectorEnv(num_envs=3, point_cloud=False)
    opts = [
        {"stage": 1, "opposition": "f4"},
        {"stage": 2, "opposition": "f1", "history": ["f2"]},
        None,
    ]  # the shared options only
    obs, info = vec.reset(seed=[5, 6, 7], options={"stage": 3, "env_options": opts})
    assert info["stage"].tolist() == [1, 2, 3]
    assert info["opposition"][0] == "f4" and info["opposition"][1] == "f1"
    assert list(info["history"][1]) == ["f2"] and len(info["history"][2]) == 2
    single = gym.make("SeqGrasp-v0", point_cloud=False)
    obs1, _ = single.reset(seed=6, options=opts[1])
    assert all(np.array_equal(obs1[k], obs[k][1]) for k in obs1)
    with pytest.raises(ValueError, match="list of 3 dicts"):
        vec.reset(options={"env_options": opts[:2]})
    vec.close()
