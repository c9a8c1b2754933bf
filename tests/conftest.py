import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402

import seqgrasp_env  # noqa: E402,F401  (registers SeqGrasp-v0)


@pytest.fixture
def env():
    e = gym.make("SeqGrasp-v0")
    yield e
    e.close()


def save_tiny_modex_bc(path, extra_metadata=None):
    """A tiny MoDex-BC checkpoint for DPPO tests (test profile, 5 DDIM steps, Tp 8, Ta 4)."""
    import torch

    from modex_policies.core.checkpoint import save_policy
    from modex_policies.modex.config import get_profile
    from modex_policies.modex.policy import ModexPolicy
    from seqgrasp_env.data.episodes import synthetic_episodes

    torch.manual_seed(0)
    cfg = get_profile("test").policy.replace(
        horizon=8, n_action_steps=4, num_inference_steps=5, num_train_timesteps=20
    )
    policy = ModexPolicy(cfg)
    policy.fit_normalizer(synthetic_episodes(n_episodes=2, length=10, n_points=16))
    save_policy(policy, path, method="modex-bc", extra_metadata=extra_metadata)
    return path
