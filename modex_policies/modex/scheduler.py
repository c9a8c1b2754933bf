"""DDPM training schedule and a DDIM sampler that exposes every step's Gaussian.

Written here rather than taken from ``diffusers`` because DPPO (a later issue) needs, for every
denoising step k, the Gaussian ``N(mean_k, std_k^2 I)`` the step samples from, to compute
log-probabilities of the chain. ``diffusers.DDIMScheduler.step`` returns only the sample, so the
mean and std would have to be rebuilt from its private state anyway. The maths below follows
``DDIMScheduler`` (``timestep_spacing="leading"``, ``set_alpha_to_one=True``, epsilon
prediction, ``clip_sample``, ``use_clipped_model_output=False``); a test checks it against
``diffusers`` step by step.

Shape glossary:
    B   batch
    Tp  predicted action steps (horizon)
    Da  action dimension (22)
    K   training diffusion steps (num_train_timesteps)
    S   inference (DDIM) steps
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


def squaredcos_cap_v2_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """Cosine schedule of Nichol & Dhariwal (2021), as diffusers' ``squaredcos_cap_v2``: (K,)."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [
        min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta)
        for i in range(num_steps)
    ]
    return torch.tensor(betas, dtype=torch.float32)


@dataclass
class StepGaussian:
    """One DDIM step ``x_{k-1} ~ N(mean, std^2 I)`` and the clean chunk it aims at.

    Attributes:
        mean: (B, Tp, Da).
        std: scalar tensor (the same for every element of the step).
        pred_x0: (B, Tp, Da), the (clipped) clean-chunk estimate.
    """

    mean: torch.Tensor
    std: torch.Tensor
    pred_x0: torch.Tensor


class DiffusionSchedule:
    """DDPM forward process for training and DDIM reverse steps for sampling.

    Args:
        num_train_timesteps: K.
        num_inference_steps: S; DDIM visits timesteps ``(S-1)*K/S, ..., K/S, 0``.
        clip_sample: clip predicted x0 to ``[-clip_sample_range, clip_sample_range]``.
        clip_sample_range: see above.
    """

    def __init__(
        self,
        num_train_timesteps: int = 100,
        num_inference_steps: int = 10,
        clip_sample: bool = True,
        clip_sample_range: float = 1.0,
    ):
        if num_train_timesteps % num_inference_steps:
            raise ValueError(
                f"num_train_timesteps ({num_train_timesteps}) must be a multiple of "
                f"num_inference_steps ({num_inference_steps})"
            )
        self.num_train_timesteps = num_train_timesteps
        self.num_inference_steps = num_inference_steps
        self.clip_sample = clip_sample
        self.clip_sample_range = clip_sample_range
        self.betas = squaredcos_cap_v2_betas(num_train_timesteps)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        step_ratio = num_train_timesteps // num_inference_steps
        #: (S,) int64, descending: the DDIM timesteps ("leading" spacing, as DP3 uses).
        self.timesteps = (
            torch.arange(num_inference_steps - 1, -1, -1, dtype=torch.int64) * step_ratio
        )
        self.step_ratio = step_ratio

    # ---- training -------------------------------------------------------------------------

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """q(x_t | x_0) = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise; x0, noise (B, ...), t (B,)"""
        abar = self.alphas_cumprod.to(x0.device)[t].view(-1, *([1] * (x0.ndim - 1)))
        return abar.sqrt() * x0 + (1.0 - abar).sqrt() * noise

    # ---- sampling -------------------------------------------------------------------------

    def alpha_prod_prev(self, t: int) -> float:
        prev = t - self.step_ratio
        # set_alpha_to_one=True: the step into x_0 uses abar = 1.
        return float(self.alphas_cumprod[prev]) if prev >= 0 else 1.0

    def step_std(self, t: int, eta: float) -> float:
        """sigma_t of DDIM (Song et al. 2021, Eq. 16) for the step from timestep ``t``."""
        a_t = float(self.alphas_cumprod[t])
        a_prev = self.alpha_prod_prev(t)
        variance = (1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)
        return eta * math.sqrt(max(variance, 0.0))

    def ddim_step_gaussian(
        self,
        x_t: torch.Tensor,
        model_output: torch.Tensor,
        t: int,
        eta: float = 0.0,
        prediction_type: str = "epsilon",
    ) -> StepGaussian:
        """The Gaussian of one DDIM step from timestep ``t`` given the network's output.

        Args:
            x_t: (B, Tp, Da) current noisy chunk.
            model_output: (B, Tp, Da) predicted noise epsilon_theta(x_t, o, t), or the
                predicted clean chunk if ``prediction_type == "sample"``.
            t: timestep (one of :attr:`timesteps`).
            eta: DDIM stochasticity (0 = deterministic, 1 = DDPM-like variance).
            prediction_type: ``epsilon`` or ``sample``.
        """
        a_t = float(self.alphas_cumprod[t])
        a_prev = self.alpha_prod_prev(t)
        if prediction_type == "epsilon":
            eps = model_output
            pred_x0 = (x_t - math.sqrt(1 - a_t) * eps) / math.sqrt(a_t)
        elif prediction_type == "sample":
            pred_x0 = model_output
            eps = (x_t - math.sqrt(a_t) * pred_x0) / math.sqrt(1 - a_t)
        else:
            raise ValueError(f"unknown prediction_type {prediction_type!r}")
        if self.clip_sample:
            # Only x0 is clipped; the noise direction keeps the network's epsilon, as diffusers
            # does with its default use_clipped_model_output=False (what DP3 runs).
            pred_x0 = pred_x0.clamp(-self.clip_sample_range, self.clip_sample_range)
        std = self.step_std(t, eta)
        direction = math.sqrt(max(1 - a_prev - std**2, 0.0)) * eps
        mean = math.sqrt(a_prev) * pred_x0 + direction
        return StepGaussian(mean=mean, std=torch.tensor(std, dtype=x_t.dtype), pred_x0=pred_x0)


def sample_from_step(
    step: StepGaussian,
    generator: torch.Generator | None = None,
    min_std: float = 0.0,
    noise_clip: float | None = None,
) -> torch.Tensor:
    """Draw ``x_{k-1} = mean + max(std, min_std) * z``, z ~ N(0, I) optionally clipped.

    ``min_std`` and ``noise_clip`` are DPPO's ``min_sampling_denoising_std`` and its +-3 noise
    clamp; BC inference leaves both off.
    """
    std = torch.clamp(step.std, min=min_std)
    if float(std) == 0.0:
        return step.mean
    z = torch.randn(
        step.mean.shape, generator=generator, dtype=step.mean.dtype, device=step.mean.device
    )
    if noise_clip is not None:
        z = z.clamp(-noise_clip, noise_clip)
    return step.mean + std * z


def gaussian_log_prob(
    x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor | float, min_std: float = 0.1
) -> torch.Tensor:
    """Log-density of ``x`` under ``N(mean, max(std, min_std)^2 I)``, summed over (Tp, Da): (B,).

    The last DDIM step (and every step at eta = 0) has std 0, where the density is undefined;
    DPPO floors the std (``min_logprob_denoising_std`` = 0.1) before evaluating it.
    """
    std = torch.clamp(torch.as_tensor(std, dtype=mean.dtype), min=min_std)
    var = std**2
    lp = -0.5 * ((x - mean) ** 2 / var + torch.log(2 * math.pi * var))
    return lp.flatten(1).sum(dim=1)


def ddim_step_gaussian_batched(
    schedule: DiffusionSchedule,
    x_t: torch.Tensor,
    model_output: torch.Tensor,
    t: torch.Tensor,
    eta: float,
    prediction_type: str = "epsilon",
) -> tuple[torch.Tensor, torch.Tensor]:
    """:meth:`DiffusionSchedule.ddim_step_gaussian` with one timestep per sample.

    DPPO's minibatches mix (env step, denoising step) pairs, so every row has its own t. The
    maths is the scalar version's, on tensors (a test checks the two agree row by row).

    Args:
        x_t, model_output: (B, Tp, Da).
        t: (B,) int64 timesteps, each an element of ``schedule.timesteps``.
    Returns:
        mean (B, Tp, Da) and std (B,) of ``x_{t-1} ~ N(mean, std^2 I)``.
    """
    abar = schedule.alphas_cumprod.to(x_t.device)
    a_t = abar[t]
    prev = t - schedule.step_ratio
    a_prev = torch.where(prev >= 0, abar[prev.clamp(min=0)], torch.ones_like(a_t))
    view = (-1,) + (1,) * (x_t.ndim - 1)
    a_t_v, a_prev_v = a_t.view(view), a_prev.view(view)
    if prediction_type == "epsilon":
        eps = model_output
        pred_x0 = (x_t - (1 - a_t_v).sqrt() * eps) / a_t_v.sqrt()
    elif prediction_type == "sample":
        pred_x0 = model_output
        eps = (x_t - a_t_v.sqrt() * pred_x0) / (1 - a_t_v).sqrt()
    else:
        raise ValueError(f"unknown prediction_type {prediction_type!r}")
    if schedule.clip_sample:
        pred_x0 = pred_x0.clamp(-schedule.clip_sample_range, schedule.clip_sample_range)
    variance = ((1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)).clamp(min=0.0)
    std = eta * variance.sqrt()
    direction = (1 - a_prev_v - std.view(view) ** 2).clamp(min=0.0).sqrt() * eps
    mean = a_prev_v.sqrt() * pred_x0 + direction
    return mean, std
