"""DPPO for MoDex: the critic and the pure pieces of the objective (the configuration:
:mod:`modex_policies.modex.dppo_config`).

DPPO (Ren et al. 2025, irom-princeton/dppo ``model/diffusion/diffusion_ppo.py``) treats the K
denoising steps of a diffusion policy as an MDP nested in the environment MDP and optimises the
PPO clipped objective over (env decision, denoising step) pairs; the paper's Eq. (dppo) with the
denoising-discounted advantage. Only the last K' DDIM steps are fine-tuned; each is a Gaussian
whose std is floored for sampling (``min_sampling_std``) and for log-probabilities
(``min_logprob_std``).

Everything here is a pure function or a small module so it can be tested on its own; the loop
that rolls out the env and calls them is :mod:`modex_policies.modex.dppo_trainer`.

Shape glossary:
    D    env decisions in an iteration (n_envs x decisions per episode)
    N    environments
    T    decisions per episode
    K'   fine-tuned denoising steps (``ft_denoising_steps``); index k = 0 is the noisiest
         fine-tuned step, k = K' - 1 the last (clean) one
    B    minibatch of (decision, k) pairs
    Ta   executed actions per decision
    Tp   predicted actions per chunk
    Da   action dimension (22)
    G    global condition of the U-Net (To x per-step feature)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

# The configuration lives in modex.dppo_config; its names stay importable from here.
from modex_policies.modex.dppo_config import DPPO_PROFILES as DPPO_PROFILES
from modex_policies.modex.dppo_config import FINETUNE_SEED_BASE as FINETUNE_SEED_BASE
from modex_policies.modex.dppo_config import UNET_PARTS as UNET_PARTS
from modex_policies.modex.dppo_config import DPPOConfig as DPPOConfig
from modex_policies.modex.dppo_config import get_dppo_profile as get_dppo_profile
from seqgrasp_env.objects import OBJECT_NAMES
from seqgrasp_env.protocol import draw_training_start

# ---- the objective, piece by piece ---------------------------------------------------------


def denoising_discount(k: torch.Tensor, n_ft: int, gamma_denoising: float) -> torch.Tensor:
    """Weight of fine-tuned step k in the advantage: gamma_denoising^(K'-1-k).

    k = K' - 1 (the last, clean step) gets 1 and k = 0 (the noisiest fine-tuned step)
    gamma^(K'-1): the paper's denoising-discounted advantage, DPPO's ``discount``.
    """
    return gamma_denoising ** (n_ft - 1 - k.to(torch.float32))


def clip_coefficient(
    k: torch.Tensor, n_ft: int, base: float, final: float, rate: float
) -> torch.Tensor:
    """PPO ratio clip of step k, rising exponentially from ``base`` (k = 0) to ``final``
    (k = K' - 1), as DPPO interpolates ``clip_ploss_coef_base`` -> ``clip_ploss_coef``."""
    if n_ft == 1:
        return torch.full(k.shape, float(final))
    t = k.to(torch.float32) / (n_ft - 1)
    return base + (final - base) * (torch.exp(rate * t) - 1) / (math.exp(rate) - 1)


def gae_advantages(
    rewards: np.ndarray,
    values: np.ndarray,
    dones: np.ndarray,
    next_values: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over decisions (Schulman et al. 2016).

    Args:
        rewards, values, dones: (T, N); ``dones[t]`` marks the last decision of an episode
            (nothing is bootstrapped after it).
        next_values: (N,) value of the state after the last decision (used where not done).
    Returns:
        advantages and returns (advantages + values), both (T, N).
    """
    t_len = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1])
    for t in reversed(range(t_len)):
        nxt = next_values if t == t_len - 1 else values[t + 1]
        live = 1.0 - dones[t].astype(np.float64)
        delta = rewards[t] + gamma * nxt * live - values[t]
        last = delta + gamma * lam * live * last
        adv[t] = last
    return adv, adv + values


class RunningRewardScaler:
    """Divide rewards by the running std of the discounted return (DPPO's ``reward_scale_running``,
    the scheme of Gymnasium's ``NormalizeReward``): keeps the value targets O(1) whatever r_succ is.

    Its state (``state_dict``) is part of the fine-tuning checkpoint, so a resumed run scales
    exactly as an uninterrupted one.
    """

    def __init__(self, num_envs: int, gamma: float, epsilon: float = 1e-8):
        self.gamma, self.epsilon = gamma, epsilon
        self.mean, self.var, self.count = 0.0, 1.0, epsilon
        self.ret = np.zeros(num_envs)

    def _update(self, x: np.ndarray) -> None:
        batch_mean, batch_var, n = float(x.mean()), float(x.var()), x.size
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var, self.count = m2 / total, total

    def __call__(self, rewards: np.ndarray, firsts: np.ndarray) -> np.ndarray:
        """rewards, firsts: (N, T); ``firsts[:, t]`` is True where a new episode starts at t."""
        out = np.empty_like(rewards, dtype=np.float64)
        for t in range(rewards.shape[1]):
            self.ret = np.where(firsts[:, t], 0.0, self.ret) * self.gamma + rewards[:, t]
            self._update(self.ret)
            out[:, t] = rewards[:, t] / math.sqrt(self.var + self.epsilon)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "mean": self.mean,
            "var": self.var,
            "count": self.count,
            "ret": torch.from_numpy(self.ret.copy()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.mean, self.var, self.count = (
            float(state["mean"]),
            float(state["var"]),
            float(state["count"]),
        )
        self.ret = state["ret"].numpy().astype(np.float64)


def step_log_prob(
    x_next: torch.Tensor,
    mean: torch.Tensor,
    std: torch.Tensor,
    min_std: float,
    n_exec: int,
    clamp: tuple[float, float],
) -> torch.Tensor:
    """Log-probability of one denoising step, as DPPO scores it: the per-element Gaussian
    log-density (std floored at ``min_std``), clamped, averaged over the first ``n_exec``
    actions of the chunk (the executed ones) and the action dims.

    Args:
        x_next, mean: (B, Tp, Da); std: (B,).
    Returns:
        (B,).
    """
    s = std.clamp(min=min_std).view(-1, 1, 1)
    lp = -0.5 * ((x_next - mean) / s) ** 2 - torch.log(s) - 0.5 * math.log(2 * math.pi)
    return lp.clamp(*clamp)[:, :n_exec].mean(dim=(1, 2))


@dataclass
class PolicyLoss:
    """The clipped surrogate of a minibatch and its diagnostics."""

    loss: torch.Tensor
    approx_kl: float
    clip_fraction: float
    ratio_mean: float


def ppo_policy_loss(
    new_logprob: torch.Tensor,
    old_logprob: torch.Tensor,
    advantages: torch.Tensor,
    clip: torch.Tensor,
) -> PolicyLoss:
    """PPO's clipped objective (negated, to minimise) with a per-sample clip range.

    Args:
        new_logprob, old_logprob, advantages, clip: (B,).
    """
    logratio = new_logprob - old_logprob
    ratio = logratio.exp()
    loss = torch.max(
        -advantages * ratio, -advantages * torch.clamp(ratio, 1 - clip, 1 + clip)
    ).mean()
    with torch.no_grad():
        # k3 estimator of KL(old || new) (Schulman's note, as DPPO logs it).
        approx_kl = float(((ratio - 1) - logratio).mean())
        clip_fraction = float(((ratio - 1).abs() > clip).float().mean())
    return PolicyLoss(loss, approx_kl, clip_fraction, float(ratio.mean().detach()))


def value_loss(
    new_values: torch.Tensor, returns: torch.Tensor, old_values: torch.Tensor, clip: float | None
) -> torch.Tensor:
    """0.5 * squared error to the GAE returns, optionally clipped around the rollout's values."""
    unclipped = (new_values - returns) ** 2
    if clip is None:
        return 0.5 * unclipped.mean()
    clipped = old_values + torch.clamp(new_values - old_values, -clip, clip)
    return 0.5 * torch.max(unclipped, (clipped - returns) ** 2).mean()


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """1 - Var(target - pred) / Var(target); NaN when the targets do not vary."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var


# ---- the critic ---------------------------------------------------------------------------


class Critic(nn.Module):
    """V(o): an MLP on the policy's observation encoding (``critic_input="encoding"``) or on its
    own PointNet / context features (``"own"``), plus f_i and the elapsed fraction of the
    stage's horizon.

    The time input makes the finite-horizon value well defined: a stage is scored at its last
    step and nothing after it counts, so the value of a state depends on the steps left. The
    critic is not part of the deployed policy, so it may see what the policy does not
    (an asymmetric actor-critic): with ``privileged_dim`` > 0 it also reads the episode's stage
    and target object (one-hot, :func:`privileged_features`), which set most of a stage's
    difficulty, so the baseline removes that variance from the advantages.

    Args:
        cond_dim: G, size of the observation encoding it reads.
        hidden: MLP widths (DPPO: 256 x 3).
        own_encoder: ``(point_encoder, context_encoder)`` modules of its own, or None.
    """

    def __init__(
        self,
        cond_dim: int,
        hidden: tuple[int, ...] = (256, 256, 256),
        own_encoder: tuple[nn.Module, nn.Module] | None = None,
        privileged_dim: int = 0,
    ):
        super().__init__()
        self.point_encoder, self.context_encoder = own_encoder or (None, None)
        self.privileged_dim = privileged_dim
        layers: list[nn.Module] = []
        width = cond_dim + 4 + 1 + privileged_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Mish()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)

    def forward(
        self,
        cond: torch.Tensor,
        opposition: torch.Tensor,
        time_fraction: torch.Tensor,
        privileged: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """cond (B, G), opposition (B, 4), time_fraction (B,), privileged (B, P) -> values (B,)."""
        parts = [cond, opposition, time_fraction[:, None]]
        if self.privileged_dim:
            parts.append(privileged)
        x = torch.cat(parts, dim=-1)
        return self.mlp(x).squeeze(-1)


def privileged_features(stages: np.ndarray, objects: list[str]) -> np.ndarray:
    """(N,) stages and target-object names -> (N, 3 + 15) one-hots for the critic."""

    out = np.zeros((len(stages), 3 + len(OBJECT_NAMES)), np.float32)
    out[np.arange(len(stages)), np.asarray(stages) - 1] = 1.0
    out[np.arange(len(stages)), [3 + OBJECT_NAMES.index(o) for o in objects]] = 1.0
    return out


PRIVILEGED_DIM = 3 + 15


@dataclass
class EpisodeSpec:
    """Where one fine-tuning episode starts: a pure function of (seed, iteration, env)."""

    stage: int
    opposition: str
    history: tuple[str, ...] | None
    env_seed: int
    options: dict[str, Any] = field(default_factory=dict)


def episode_specs(cfg: DPPOConfig, iteration: int) -> list[EpisodeSpec]:
    """The n_envs episode starts of an iteration (:func:`seqgrasp_env.protocol.draw_training_start`:
    stage uniform in ``cfg.stages``, OS uniform, a feasible history for stages 2/3 under
    ``starts="feasible"``). The env seeds lie above :data:`FINETUNE_SEED_BASE`, outside every
    evaluation range."""

    specs = []
    for env in range(cfg.n_envs):
        rng = np.random.default_rng([cfg.seed, iteration, env, 0xD990])
        opts = draw_training_start(rng, cfg.stages, cfg.starts)
        history = tuple(opts["history"]) if "history" in opts else None
        env_seed = FINETUNE_SEED_BASE + cfg.seed * 2**28 + iteration * 2**12 + env
        specs.append(EpisodeSpec(opts["stage"], opts["opposition"], history, env_seed, opts))
    return specs
