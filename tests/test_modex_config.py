"""ModexConfig / TrainConfig defaults, profiles and validation errors."""

import dataclasses

import pytest

from modex_policies.modex.config import PROFILES, ModexConfig, TrainConfig, get_profile


def test_paper_defaults_follow_dp3_and_the_paper():
    cfg = get_profile("paper").policy
    assert (cfg.n_obs_steps, cfg.horizon, cfg.n_action_steps, cfg.n_points) == (2, 16, 8, 512)
    assert (cfg.num_train_timesteps, cfg.num_inference_steps) == (100, 10)
    assert cfg.pointnet_hidden == (64, 128, 256) and cfg.pointnet_out == 64
    assert cfg.down_dims == (512, 1024, 2048) and cfg.kernel_size == 5
    # OS-augmented chunk: 22 action channels + 4 OS channels in, 22 out.
    assert cfg.unet_input_dim == 26 and cfg.action_dim == 22
    train = get_profile("paper").train
    assert (train.lr, train.weight_decay, train.warmup_steps, train.ema_power) == (
        1e-4,
        1e-6,
        500,
        0.75,
    )


def test_ablation_switches_change_the_network_inputs():
    assert ModexConfig(use_os_conditioning=False).unet_input_dim == 22


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"horizon": 10}, "cannot be down-sampled"),
        ({"horizon": 8, "n_action_steps": 9}, "must be <= horizon"),
        ({"down_dims": (60, 128, 256)}, "divisible by n_groups"),
        ({"kernel_size": 4}, "must be odd"),
        ({"num_inference_steps": 7}, "multiple of num_inference_steps"),
        ({"num_inference_steps": 200}, "must be <= num_train_timesteps"),
        ({"beta_schedule": "linear"}, "not supported"),
        ({"n_obs_steps": 0}, "n_obs_steps must be >= 1"),
        ({"ddim_eta": 1.5}, "ddim_eta"),
        ({"down_dims": ()}, "at least one"),
    ],
)
def test_inconsistent_policy_configs_are_rejected(changes, match):
    with pytest.raises(ValueError, match=match):
        ModexConfig(**changes)


def test_inconsistent_train_configs_are_rejected():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="betas"):
        TrainConfig(betas=(0.9, 1.2))


def test_profiles_are_valid_and_independent_copies():
    assert {"paper", "cpu"} <= set(PROFILES)
    prof = get_profile("cpu")
    prof.train.steps = -5  # editing a copy must not change the registry
    assert get_profile("cpu").train.steps > 0
    with pytest.raises(ValueError, match="unknown profile"):
        get_profile("gpu")


def test_config_json_round_trip():
    cfg = dataclasses.replace(get_profile("cpu").policy, use_history=False)
    assert ModexConfig.from_dict(__import__("json").loads(cfg.to_json())) == cfg
    with pytest.raises(ValueError, match="unknown ModexConfig fields"):
        ModexConfig.from_dict({"bogus": 1})
