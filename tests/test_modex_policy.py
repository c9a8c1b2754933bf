"""ModexPolicy: conditioning, ablations, normaliser, and the act() / act_batch() queues."""

import numpy as np
import pytest
import torch

from modex_policies.core.interface import ChunkedPolicy, Policy
from modex_policies.modex.config import get_profile
from modex_policies.modex.policy import ModexPolicy
from seqgrasp_env.data.episodes import OBS_KEYS, StepWindows, synthetic_episodes
from seqgrasp_env.opposition import history_vector, os_vector

torch.set_num_threads(1)


def make_policy(**changes):
    episodes = synthetic_episodes(n_episodes=4, length=12, n_points=32)
    torch.manual_seed(0)
    policy = ModexPolicy(get_profile("test").policy.replace(**changes))
    policy.fit_normalizer(episodes)
    return policy.eval(), episodes


def obs_batch(episodes, n=4):
    return StepWindows(episodes, 2, 16).batch(np.arange(n))["obs"]


def chunk(policy, obs, seed=0):
    return policy.predict_chunk(obs, generator=torch.Generator().manual_seed(seed))


def test_interface_and_shapes():
    policy, episodes = make_policy()
    assert isinstance(policy, Policy) and isinstance(policy, ChunkedPolicy)
    assert policy.unet.down[0][0].block1[0].in_channels == 26  # 22 actions + f_i
    assert policy.unet.final[-1].out_channels == 22  # only the action part is denoised
    out = chunk(policy, obs_batch(episodes))
    assert out.shape == (4, 16, 22) and out.dtype == np.float32
    loss, metrics = policy.compute_loss(StepWindows(episodes, 2, 16).batch(np.arange(4)))
    assert loss.requires_grad and set(metrics) == {"loss"}


def test_opposition_and_history_change_the_prediction():
    policy, episodes = make_policy()
    obs = obs_batch(episodes)
    base = chunk(policy, obs)
    other_os = {
        **obs,
        "opposition": np.broadcast_to(os_vector("f4"), obs["opposition"].shape).copy(),
    }
    other_h = {
        **obs,
        "history": np.broadcast_to(history_vector(["f2"]), obs["history"].shape).copy(),
    }
    assert not np.allclose(chunk(policy, other_os), base)
    assert not np.allclose(chunk(policy, other_h), base)


def test_ablations_ignore_the_removed_signal():
    no_os, episodes = make_policy(use_os_conditioning=False)
    assert no_os.unet.down[0][0].block1[0].in_channels == 22
    obs = obs_batch(episodes)
    other_os = {
        **obs,
        "opposition": np.broadcast_to(os_vector("f4"), obs["opposition"].shape).copy(),
    }
    np.testing.assert_array_equal(chunk(no_os, other_os), chunk(no_os, obs))
    no_h, _ = make_policy(use_history=False)
    assert no_h.context_encoder.mlp[0].in_features == 23
    other_h = {
        **obs,
        "history": np.broadcast_to(history_vector(["f2", "f3"]), obs["history"].shape).copy(),
    }
    np.testing.assert_array_equal(chunk(no_h, other_h), chunk(no_h, obs))


def test_normaliser_maps_data_to_unit_box_and_back():
    policy, episodes = make_policy()
    actions = torch.as_tensor(np.concatenate([e.actions for e in episodes]))
    norm = policy.action_normalizer.normalize(actions)
    assert norm.min() >= -1 - 1e-5 and norm.max() <= 1 + 1e-5
    torch.testing.assert_close(policy.action_normalizer.unnormalize(norm), actions)
    # Constant dimensions (the fixed wrist orientation here) map to 0, not to NaN.
    assert torch.all(norm[:, 3] == 0)
    assert "action_normalizer.centre" in policy.state_dict()


def test_unfitted_policy_and_bad_observations_raise_clear_errors():
    policy = ModexPolicy(get_profile("test").policy)
    episodes = synthetic_episodes(n_episodes=1, length=4, n_points=8)
    with pytest.raises(RuntimeError, match="not fitted"):
        policy.predict_chunk(obs_batch(episodes, 1))
    policy.fit_normalizer(episodes)
    obs = {k: v[0] for k, v in episodes[0].observations.items()}
    with pytest.raises(ValueError, match="lacks keys"):
        policy.act({k: obs[k] for k in OBS_KEYS[:2]})
    with pytest.raises(ValueError, match="NaN"):
        policy.act({**obs, "qpos": np.full(23, np.nan, np.float32)})
    with pytest.raises(ValueError, match="history has 1 steps"):
        policy.predict_chunk({k: v[:, -1:] for k, v in obs_batch(episodes, 1).items()})


class CountingPolicy(ChunkedPolicy):
    """Returns chunks whose action k of plan p is p*100 + k, and records its inputs."""

    def __init__(self):
        super().__init__(n_obs_steps=2, n_action_steps=3)
        self.calls = []

    def predict_chunk(self, obs_batch):
        self.calls.append({k: v.copy() for k, v in obs_batch.items()})
        b = obs_batch["qpos"].shape[0]
        plan = len(self.calls) - 1
        chunk = np.zeros((b, 5, 22), np.float32)
        chunk[:, :, 0] = plan * 100 + np.arange(5)
        chunk[:, :, 1] = obs_batch["qpos"][:, -1, 0][:, None]  # which env asked
        return chunk

    def compute_loss(self, batch):
        raise NotImplementedError


def fake_obs(n, value):
    return {
        "opposition": np.zeros((n, 4)),
        "history": -np.ones((n, 8)),
        "qpos": np.full((n, 23), value, np.float32),
        "point_cloud": np.zeros((n, 6, 3)),
    }


def test_act_replans_every_ta_steps_and_pads_history_at_reset():
    policy = CountingPolicy()
    single = {k: v[0] for k, v in fake_obs(1, 0.0).items()}
    actions = []
    for t in range(7):
        single["qpos"] = np.full(23, float(t), np.float32)
        actions.append(policy.act(single)[0])
    # Ta = 3: plans at t = 0, 3, 6, executing the first 3 actions of each chunk.
    assert actions == [0, 1, 2, 100, 101, 102, 200]
    assert len(policy.calls) == 3
    # At t = 0 the first observation is repeated; at t = 3 the history is (t=2, t=3).
    np.testing.assert_array_equal(policy.calls[0]["qpos"][0, :, 0], [0, 0])
    np.testing.assert_array_equal(policy.calls[1]["qpos"][0, :, 0], [2, 3])
    policy.reset()
    single["qpos"] = np.full(23, 9.0, np.float32)
    assert policy.act(single)[0] == 300  # a reset empties the queue: re-plan at once
    np.testing.assert_array_equal(policy.calls[3]["qpos"][0, :, 0], [9, 9])


def test_act_batch_keeps_per_env_queues_and_resets_single_envs():
    policy = CountingPolicy()
    obs = fake_obs(3, 0.0)
    obs["qpos"][:, 0] = [10, 11, 12]
    first = policy.act_batch(obs)
    np.testing.assert_array_equal(first[:, 0], [0, 0, 0])  # one batched plan for all envs
    policy.act_batch(obs)
    policy.reset(env_ids=[1])
    out = policy.act_batch(obs)
    # Env 1 re-plans alone (plan 1, action 0); envs 0 and 2 continue plan 0 (action 2).
    np.testing.assert_array_equal(out[:, 0], [2, 100, 2])
    assert policy.calls[1]["qpos"].shape[0] == 1 and policy.calls[1]["qpos"][0, 0, 0] == 11
    out = policy.act_batch(obs)
    np.testing.assert_array_equal(out[:, 0], [200, 101, 200])  # envs 0, 2 re-plan together
    with pytest.raises(ValueError, match="tracks 3"):
        policy.act_batch(fake_obs(2, 0.0))
