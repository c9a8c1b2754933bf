"""The shipped MoDex-BC checkpoint stays loadable and acts on a real env observation."""

from pathlib import Path

import gymnasium as gym
import numpy as np

import torch  # noqa: E402

CKPT = Path(__file__).resolve().parents[1] / "checkpoints" / "modex_bc_cpu.safetensors"


def test_shipped_policy_acts_in_the_env():
    from modex_policies.core.checkpoint import load_policy

    policy = load_policy(CKPT)
    env = gym.make("SeqGrasp-v0")
    obs, _ = env.reset(seed=123, options={"opposition": "f3", "object": "sphere_m"})
    torch.manual_seed(0)
    policy.reset()
    a1 = policy.act(obs)
    torch.manual_seed(0)
    policy.reset()
    a2 = policy.act(obs)
    assert a1.shape == (22,) and np.isfinite(a1).all()
    np.testing.assert_array_equal(a1, a2)
    # a trained policy starts near the expert's first target: the home pose, f3 fingers open
    home = env.unwrapped.task.ep.start_action
    assert np.linalg.norm(a1[:3] - home[:3]) < 0.05
    obs, *_ = env.step(a1)
    assert env.observation_space.contains(obs)
