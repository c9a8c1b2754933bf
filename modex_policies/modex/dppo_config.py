"""DPPO fine-tuning's configuration: :class:`DPPOConfig` and its named profiles.

Kept apart from the objective (:mod:`modex_policies.modex.dppo`) and free of torch, so the
command line and a config read import cheaply.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

from modex_policies.core.config_io import ConfigIO
from seqgrasp_env.rewards import TERMS

#: Env seeds of fine-tuning start here: above the collection (2**20 .. 2**31 - 1), the
#: evaluation bank (2**31 ..) and the evaluation trials (100000 ..), so no fine-tuning episode
#: can meet an evaluation start (every training seed lies outside the evaluation range).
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
            stage-1 points (the runs: ``git show d35be8c:docs/modex_dppo.md``).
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
# in ~75-80 min on 2 idle cores (speed: git show d35be8c:docs/modex_dppo.md). 8 envs per
# iteration (a first cpu profile) lost its successes within ~10 actor iterations: the
# advantages of 8 episodes are mostly the start state's difficulty, hence also the critic's
# privileged input.
# DPPO's BC regulariser on (coefficient 1): with 16 episodes per iteration the gradient is
# mostly noise (shuffled advantages degrade the policy about as fast as real ones), and
# without the regulariser the rollout success fell from 48 % to 28 % (paired starts,
# iterations 10-29) at DPPO's LR 1e-5 and to 40 % at 2e-6; with it, 47 % (the runs:
# git show d35be8c:docs/modex_dppo.md).
# Sampling floor 0.02, below DPPO's 0.04-0.1: the floor adds independent noise to every
# action element of every step, and on this task it costs grasps. Stage-1 rollout success
# of the shipped MoDex-BC (32 episodes each, fine-tuning seeds): deterministic DDIM 72 %,
# eta 1 without floor 66 %, eta 1 + floor 0.02 69 %, floor 0.05 (eta 0 or 1) 44 %.
# The log-prob floor follows it (0.02), with DPPO's [-5, 2] clamp shifted by log(0.1/0.02)
# so it bounds the same normalised deviations: a log-prob floor 5x the sampling noise makes
# the ratio clip 25x looser in KL than the sampler, and a first run (floors 0.02 / 0.1,
# actor LR 3e-5) lost all its successes within 6 actor iterations (docs/methods/modex.md).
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
#: git show d35be8c:docs/modex_dppo.md); ``cpu64``: the shipped MoDex's; ``test``: unit tests only.
DPPO_PROFILES: dict[str, DPPOConfig] = {
    "paper": DPPOConfig(),
    "cpu": _CPU,
    # cpu64: the shipped MoDex (checkpoints/modex_cpu.safetensors). 4x the episodes per
    # update (DPPO run 7), BC regulariser 0.3: the first configuration that did not lose
    # MoDex-BC's successes (paired +1.1 +- 0.6 points; coefficient 0.1 +0.3, and 0.3 at 16 envs
    # -2.2; docs/methods/modex.md). Minibatch 2048 of the 6400 (decision, step) pairs an iteration
    # has at T_a 16: 3 minibatches, 15 actor Adam steps per iteration, as run 7 had at T_a 8.
    # It was 4096 until the T_a-16 MoDex (sized for T_a 8's 12 800 pairs): one minibatch, 5
    # steps, and the fine-tune barely moved (paired -0.97 +- 0.34 vs 2048; docs/methods/modex.md;
    # the runs: git show d35be8c:docs/modex_dppo.md, "Fifteen Adam steps per iteration at T_a
    # 16"). ~73 min for 60 iterations here.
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
