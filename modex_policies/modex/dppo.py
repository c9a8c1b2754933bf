"""DPPO for MoDex: the configuration, the critic and the pure pieces of the objective.

DPPO (Ren et al. 2025, irom-princeton/dppo ``model/diffusion/diffusion_ppo.py``) treats the K
denoising steps of a diffusion policy as an MDP nested in the environment MDP and optimises the
PPO clipped objective over (env decision, denoising step) pairs; the paper's Eq. (dppo) with the
denoising-discounted advantage. Only the last K' DDIM steps are fine-tuned; each is a Gaussian
whose std is floored for sampling (``min_sampling_std``) and for log-probabilities
(``min_logprob_std``).

Everything here is a pure function or a small module so it can be tested on its own; the loop
that rolls out the env and calls them is :mod:`modex_policies.modex.finetune`.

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

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from modex_policies.core.config_io import ConfigIO
from seqgrasp_env.rewards import TERMS

#: Env seeds of fine-tuning start here: above the collection (2**20 .. 2**31 - 1), the
#: evaluation bank (2**31 ..) and the evaluation trials (100000 ..), so no fine-tuning episode
#: can meet an evaluation start (issue #9: every training seed outside the evaluation range).
FINETUNE_SEED_BASE = 2**33

#: The top-level parts of the U-Net (``modex_policies.modex.networks.unet.ConditionalUnet1D``)
#: that ``DPPOConfig.unet_parts`` can restrict fine-tuning to: the diffusion-step embedding,
#: the down path, the middle blocks, the up path and the output convolutions.
UNET_PARTS = ("step_encoder", "down", "mid", "up", "final")


@dataclass
class DPPOConfig(ConfigIO):
    """DPPO fine-tuning of MoDex-BC (defaults: DPPO's published values, ``cfg/`` of
    irom-princeton/dppo, for the state tasks unless noted).

    Attributes:
        iterations: rollout + update iterations.
        n_envs: environments rolled out per iteration (DPPO: 50 state, 1000 furniture); each
            iteration rolls out one whole episode per env (DPPO's ``reset_at_iteration``).
        max_episode_steps: stage horizon (the env's registered 150).
        stages: stages an env is reset to, drawn uniformly.
        starts: how stage-2/3 start states are drawn from the training bank: ``feasible``
            (OS uniform, then a history uniform among the feasible ones for it, as the
            evaluation's headline protocol) or ``all`` (any banked history lacking the OS).
        reward_without: r_base terms switched off (Table 2: ``("grasp",)``, ``("maintain",)``).
        ft_denoising_steps: K', the last K' of the S DDIM steps are fine-tuned (DPPO: all 5 of
            5 DDIM steps for its image tasks, 10 of 20 DDPM steps for state tasks).
        ddim_eta: eta of the stochastic DDIM chain while fine-tuning (DPPO: 1).
        min_sampling_std: floor of each step's std when sampling (DPPO: 0.04-0.1).
        min_logprob_std: floor of each step's std in log-probabilities (DPPO: 0.1).
        noise_clip: clamp of the per-step standard-normal noise (DPPO: 3).
        logprob_clamp: per-element log-probability clamp (DPPO: [-5, 2]).
        finetune_encoder: also fine-tune the point-cloud and context encoders (DPPO fine-tunes
            its vision encoder); off, the condition is computed once per decision.
        unet_parts: the parts of the fine-tuned U-Net that are trained (names of
            :data:`UNET_PARTS`); empty: all of it (DPPO). Ours, for probing where the
            pre-trained policy is fragile: a random 1e-3 step on ``final`` alone costs 17
            stage-1 points (docs/modex_dppo.md).
        gamma: env-MDP discount per decision (DPPO: 0.999).
        gae_lambda: GAE lambda (DPPO: 0.95).
        gamma_denoising: denoising discount (DPPO: 0.99 state, 0.9 image).
        clip_ploss_coef, clip_ploss_coef_base, clip_ploss_coef_rate: PPO ratio clip, rising
            exponentially from ``base`` at the noisiest fine-tuned step to ``clip_ploss_coef``
            at the last (DPPO: 0.01, 0.001, 3).
        clip_vloss_coef: value clipping around the rollout's values (None: off).
        target_kl: stop the epoch loop once the approximate KL exceeds it (DPPO: 1).
        update_epochs: passes over the iteration's samples (DPPO: 5-10).
        batch_size: (decision, denoising step) pairs per minibatch.
        vf_coef: value-loss weight (DPPO: 0.5).
        actor_lr, critic_lr: Adam learning rates (DPPO: 1e-5, 1e-3), warm-up then cosine to
            ``min_lr_fraction`` of each.
        lr_warmup_iterations: linear warm-up iterations (DPPO: 10).
        min_lr_fraction: final LR as a fraction of the initial one (DPPO: 0.1).
        actor_weight_decay, critic_weight_decay: (DPPO: 0, 1e-5).
        n_critic_warmup_itr: iterations that train only the critic (DPPO: 2-5).
        bc_loss_coeff: weight of DPPO's optional BC regulariser (``use_bc_loss``, after
            Eq. 2 of arXiv:2403.03949): minus the log-probability, under the fine-tuned policy,
            of chains the frozen pre-trained policy samples at the same observations; 0: off.
        max_grad_norm: actor gradient clip (DPPO: 1.0 on furniture; None off).
        reward_scale_running: divide rewards by the running std of the discounted return
            (DPPO: on).
        critic_hidden: critic MLP widths (DPPO: 256 x 3).
        critic_input: ``encoding`` (the policy's frozen observation encoding, plus f_i and the
            episode's time fraction) or ``own`` (a PointNet and context encoder of its own).
        critic_privileged: the critic also reads the stage and the target object (one-hot);
            the deployed actor never does.
        seed: seeds the rollouts' env seeds, the chain noise and the minibatch order.
        checkpoint_every: iterations between resumable checkpoints.
        snapshot_every: iterations between kept copies of the policy
            (``policy_itr{N}.safetensors``, for learning-curve evaluations; 0: none).
        num_threads: torch intra-op threads; the native vector env's physics threads.
    """

    iterations: int = 200
    n_envs: int = 50
    max_episode_steps: int = 150
    stages: tuple[int, ...] = (1, 2, 3)
    starts: str = "feasible"
    reward_without: tuple[str, ...] = ()
    ft_denoising_steps: int = 10
    ddim_eta: float = 1.0
    min_sampling_std: float = 0.1
    min_logprob_std: float = 0.1
    noise_clip: float = 3.0
    logprob_clamp: tuple[float, float] = (-5.0, 2.0)
    finetune_encoder: bool = True
    unet_parts: tuple[str, ...] = ()
    gamma: float = 0.999
    gae_lambda: float = 0.95
    gamma_denoising: float = 0.99
    clip_ploss_coef: float = 0.01
    clip_ploss_coef_base: float = 0.001
    clip_ploss_coef_rate: float = 3.0
    clip_vloss_coef: float | None = None
    target_kl: float | None = 1.0
    update_epochs: int = 5
    batch_size: int = 5000
    vf_coef: float = 0.5
    actor_lr: float = 1e-5
    critic_lr: float = 1e-3
    lr_warmup_iterations: int = 10
    min_lr_fraction: float = 0.1
    actor_weight_decay: float = 0.0
    critic_weight_decay: float = 1e-5
    n_critic_warmup_itr: int = 2
    bc_loss_coeff: float = 0.0
    max_grad_norm: float | None = 1.0
    reward_scale_running: bool = True
    critic_hidden: tuple[int, ...] = (256, 256, 256)
    critic_input: str = "encoding"
    critic_privileged: bool = True
    seed: int = 0
    checkpoint_every: int = 1
    snapshot_every: int = 20
    num_threads: int = 2

    def __post_init__(self) -> None:
        self.stages = tuple(int(s) for s in self.stages)
        self.reward_without = tuple(self.reward_without)
        self.logprob_clamp = tuple(float(v) for v in self.logprob_clamp)
        self.critic_hidden = tuple(int(v) for v in self.critic_hidden)
        self.unet_parts = tuple(self.unet_parts)
        unknown_parts = [p for p in self.unet_parts if p not in UNET_PARTS]
        if unknown_parts:
            raise ValueError(
                f"DPPOConfig.unet_parts names unknown U-Net parts {unknown_parts}; "
                f"parts: {list(UNET_PARTS)}"
            )
        if self.snapshot_every < 0:
            raise ValueError(f"DPPOConfig.snapshot_every must be >= 0, got {self.snapshot_every}")
        for name in (
            "iterations",
            "n_envs",
            "max_episode_steps",
            "ft_denoising_steps",
            "update_epochs",
            "batch_size",
            "checkpoint_every",
            "num_threads",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"DPPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.stages or any(s not in (1, 2, 3) for s in self.stages):
            raise ValueError(
                f"DPPOConfig.stages must be a non-empty subset of (1, 2, 3), got {self.stages}"
            )
        if self.starts not in ("feasible", "all"):
            raise ValueError(f"DPPOConfig.starts must be 'feasible' or 'all', got {self.starts!r}")
        unknown = [t for t in self.reward_without if t not in TERMS]
        if unknown:
            raise ValueError(
                f"DPPOConfig.reward_without names unknown reward terms {unknown}; "
                f"terms: {list(TERMS)}"
            )
        if self.critic_input not in ("encoding", "own"):
            raise ValueError(
                f"DPPOConfig.critic_input must be 'encoding' or 'own', got {self.critic_input!r}"
            )
        if not 0.0 <= self.ddim_eta <= 1.0:
            raise ValueError(f"DPPOConfig.ddim_eta must be in [0, 1], got {self.ddim_eta}")
        if self.min_logprob_std <= 0:
            raise ValueError(
                "DPPOConfig.min_logprob_std must be > 0: the last DDIM step has std 0, "
                "its log-density needs a floor"
            )
        for name in ("gamma", "gae_lambda", "gamma_denoising"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"DPPOConfig.{name} must be in (0, 1], got {getattr(self, name)}")


# cpu: 16 envs on the native vector env's threads, encoder frozen (the condition is computed
# once per decision and reused by the critic), all 10 DDIM steps fine-tuned, 280 iterations
# in ~75-80 min on 2 idle cores (speed: docs/modex_dppo.md). 8 envs per iteration (a first
# cpu profile) lost its successes within ~10 actor iterations: the advantages of 8
# episodes are mostly the start state's difficulty, hence also the critic's privileged input.
# DPPO's BC regulariser on (coefficient 1): with 16 episodes per iteration the gradient is
# mostly noise (shuffled advantages degrade the policy about as fast as real ones), and
# without the regulariser the rollout success fell from 48 % to 28 % (paired starts,
# iterations 10-29) at DPPO's LR 1e-5 and to 40 % at 2e-6; with it, 47 % (docs/modex_dppo.md).
# Sampling floor 0.02, below DPPO's 0.04-0.1: the floor adds independent noise to every
# action element of every step, and on this task it costs grasps. Stage-1 rollout success
# of the shipped MoDex-BC (32 episodes each, fine-tuning seeds): deterministic DDIM 72 %,
# eta 1 without floor 66 %, eta 1 + floor 0.02 69 %, floor 0.05 (eta 0 or 1) 44 %.
# The log-prob floor follows it (0.02), with DPPO's [-5, 2] clamp shifted by log(0.1/0.02)
# so it bounds the same normalised deviations: a log-prob floor 5x the sampling noise makes
# the ratio clip 25x looser in KL than the sampler, and a first run (floors 0.02 / 0.1,
# actor LR 3e-5) lost all its successes within 6 actor iterations (docs/modex_dppo.md).
_CPU = DPPOConfig(
    iterations=280,
    n_envs=16,
    finetune_encoder=False,
    batch_size=1024,
    update_epochs=5,
    checkpoint_every=5,
    actor_lr=1e-5,
    min_sampling_std=0.02,
    bc_loss_coeff=1.0,
    n_critic_warmup_itr=5,
    min_logprob_std=0.02,
    logprob_clamp=(-5.0 + math.log(5.0), 2.0 + math.log(5.0)),
)

#: ``paper``: DPPO's sizes; ``cpu``: a run of <= 2 h on this 2-core machine (measured in
#: docs/modex_dppo.md); ``cpu64``: the shipped MoDex's; ``test``: unit tests only.
DPPO_PROFILES: dict[str, DPPOConfig] = {
    "paper": DPPOConfig(),
    "cpu": _CPU,
    # cpu64: the shipped MoDex (checkpoints/modex_cpu.safetensors). 4x the episodes per
    # update (DPPO run 7), BC regulariser 0.3: the first configuration that did not lose
    # MoDex-BC's successes (paired +1.1 +- 0.6 points; coefficient 0.1 +0.3, and 0.3 at 16 envs
    # -2.2; docs/modex_dppo.md). Minibatch 2048 of the 6400 (decision, step) pairs an iteration
    # has at T_a 16: 3 minibatches, 15 actor Adam steps per iteration, as run 7 had at T_a 8.
    # It was 4096 until the T_a-16 MoDex (sized for T_a 8's 12 800 pairs): one minibatch, 5
    # steps, and the fine-tune barely moved (paired -0.97 +- 0.34 vs 2048; docs/modex_dppo.md,
    # "Fifteen Adam steps per iteration at T_a 16"). ~73 min for 60 iterations here.
    "cpu64": _CPU.replace(iterations=60, n_envs=64, batch_size=2048, bc_loss_coeff=0.3),
    "test": DPPOConfig(
        iterations=2,
        n_envs=2,
        max_episode_steps=12,
        finetune_encoder=False,
        ft_denoising_steps=2,
        batch_size=16,
        update_epochs=2,
        n_critic_warmup_itr=1,
        lr_warmup_iterations=1,
        critic_hidden=(32, 32),
        num_threads=1,
    ),
}


def get_dppo_profile(name: str) -> DPPOConfig:
    if name not in DPPO_PROFILES:
        raise ValueError(f"unknown DPPO profile {name!r}; valid: {sorted(DPPO_PROFILES)}")
    return copy.deepcopy(DPPO_PROFILES[name])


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
    from seqgrasp_env.objects import OBJECT_NAMES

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
    from seqgrasp_env.protocol import draw_training_start

    specs = []
    for env in range(cfg.n_envs):
        rng = np.random.default_rng([cfg.seed, iteration, env, 0xD990])
        opts = draw_training_start(rng, cfg.stages, cfg.starts)
        history = tuple(opts["history"]) if "history" in opts else None
        env_seed = FINETUNE_SEED_BASE + cfg.seed * 2**28 + iteration * 2**12 + env
        specs.append(EpisodeSpec(opts["stage"], opts["opposition"], history, env_seed, opts))
    return specs
