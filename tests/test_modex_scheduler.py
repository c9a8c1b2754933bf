"""DDIM sampler: agreement with diffusers, exposed step Gaussians reproduce the sampler."""

import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler

from modex_policies.modex.config import get_profile
from modex_policies.modex.policy import ModexPolicy
from modex_policies.modex.scheduler import DiffusionSchedule, gaussian_log_prob, sample_from_step
from seqgrasp_env.data.episodes import StepWindows, synthetic_episodes

torch.set_num_threads(1)


@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_ddim_steps_match_diffusers(eta):
    ours = DiffusionSchedule(100, 10, clip_sample=True)
    ref = DDIMScheduler(
        num_train_timesteps=100,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        set_alpha_to_one=True,
        steps_offset=0,
        prediction_type="epsilon",
    )
    ref.set_timesteps(10)
    assert ours.timesteps.tolist() == ref.timesteps.tolist()
    torch.testing.assert_close(ours.alphas_cumprod, ref.alphas_cumprod)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 16, 22, generator=g)
    for t in ours.timesteps.tolist():
        eps = 2.0 * torch.randn(x.shape, generator=g)  # large, so clipping matters
        z = torch.randn(x.shape, generator=g)
        step = ours.ddim_step_gaussian(x, eps, t, eta=eta)
        mine = step.mean + step.std * z
        theirs = ref.step(eps, t, x, eta=eta, variance_noise=z).prev_sample
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-5)
        x = theirs
    assert step.std == 0.0  # the step into x_0 is deterministic even at eta = 1


def test_oracle_noise_recovers_the_clean_chunk():
    sched = DiffusionSchedule(100, 10)
    x0 = torch.rand(2, 16, 22) * 2 - 1
    x = torch.randn(2, 16, 22)
    for t in sched.timesteps.tolist():
        a = sched.alphas_cumprod[t]
        x = sample_from_step(sched.ddim_step_gaussian(x, (x - a.sqrt() * x0) / (1 - a).sqrt(), t))
    torch.testing.assert_close(x, x0, atol=1e-5, rtol=0)


def test_exposed_step_gaussians_reproduce_the_sampler():
    eps = synthetic_episodes(n_episodes=2, length=12, n_points=32)
    cfg = get_profile("test").policy.replace(ddim_eta=1.0)
    torch.manual_seed(0)
    policy = ModexPolicy(cfg)
    policy.fit_normalizer(eps)
    obs = StepWindows(eps, cfg.n_obs_steps, cfg.horizon).batch(np.arange(4))["obs"]
    with torch.no_grad():
        cond = policy.encode_condition(policy._obs_tensors(obs))
        chain = policy.sample_chain(cond, generator=torch.Generator().manual_seed(3), min_std=0.05)
        final = policy.sample_chain(
            cond, generator=torch.Generator().manual_seed(3), min_std=0.05, record=False
        )
        # Replay: the same generator gives the same initial noise and per-step noise.
        g = torch.Generator().manual_seed(3)
        x = torch.randn(chain.chunks[:, 0].shape, generator=g)
        torch.testing.assert_close(x, chain.chunks[:, 0])
        for s, t in enumerate(chain.timesteps.tolist()):
            step = policy.step_gaussian(cond, x, t, eta=1.0)  # un-cached FiLM path
            torch.testing.assert_close(step.mean, chain.means[:, s], atol=1e-5, rtol=1e-5)
            std = max(float(step.std), 0.05)
            assert float(chain.stds[s]) == pytest.approx(std)
            x = step.mean + std * torch.randn(x.shape, generator=g)
            torch.testing.assert_close(x, chain.chunks[:, s + 1], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(final, chain.chunks[:, -1])
    assert chain.chunks.shape == (4, cfg.num_inference_steps + 1, cfg.horizon, cfg.action_dim)


def test_log_prob_is_the_gaussian_density_with_a_floored_std():
    mean, x = torch.zeros(2, 3, 4), torch.full((2, 3, 4), 0.5)
    lp = gaussian_log_prob(x, mean, torch.tensor(0.0), min_std=0.1)
    ref = torch.distributions.Normal(mean, 0.1).log_prob(x).flatten(1).sum(1)
    torch.testing.assert_close(lp, ref)
    assert torch.isfinite(lp).all()
