"""Configuration of the MoDex diffusion policy and its behaviour-cloning trainer.

One dataclass per component (as LeRobot's ``configuration_diffusion.py``): :class:`ModexConfig`
(network, diffusion schedule, chunking, ablations); :class:`TrainConfig` (optimiser, EMA,
schedule, logging) is the method-neutral one of :mod:`modex_policies.core.train_config`,
re-exported here. Defaults are the paper-size values; :data:`PROFILES` holds named instances
(``paper``, ``cpu``, ``test``).

Where each default comes from (table in docs/design.md "Policies"):

* DP3 (YanjieZe/3D-Diffusion-Policy, ``config/dp3.yaml``, ``pointnet_extractor.py``): T_o = 2,
  T_p = 16, T_a = 8, 512 points, point MLP 3-64-128-256 + LayerNorm, projection 64, state MLP
  (64, 64), U-Net down_dims (512, 1024, 2048), kernel 5, 8 groups, step embedding 128, 100 training
  steps, 10 DDIM steps, squaredcos_cap_v2, clip_sample, AdamW 1e-4 / (0.95, 0.999) / 1e-6,
  cosine schedule with 500 warm-up steps, batch 128, EMA power 0.75.
* Paper Eq. (behavior_cloning_objective): the network predicts the noise (epsilon), not the
  sample as DP3 does.
* Diffusion Policy (``ema_model.py``): EMA inv_gamma 1, max decay 0.9999.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

from modex_policies.core.config_io import ConfigIO
from modex_policies.core.train_config import TrainConfig
from seqgrasp_env.spaces import ACTION_DIM, HISTORY_DIM, OS_DIM, QPOS_DIM

#: Upper bound on K: the schedule is built step by step, so a hostile file asking for 1e8 steps
#: would cost minutes and gigabytes before any check of its tensors (DP3: 100, DDPM: 1000).
MAX_TRAIN_TIMESTEPS = 10_000


@dataclass
class ModexConfig(ConfigIO):
    """MoDex / MoDex-BC policy: DP3 encoder + OS-augmented conditional 1D U-Net.

    Attributes:
        n_obs_steps: T_o, observation steps fed to the policy (DP3: 2).
        horizon: T_p, predicted action steps per chunk (DP3: 16).
        n_action_steps: T_a, actions executed before re-planning (DP3: 8).
        n_points: M, points per cloud the policy is trained on (DP3: 512). The encoder max-pools,
            so other M still run; this is recorded for reference.
        action_dim: D_a, 22 = hand position (3) + axis-angle (3) + 16 hand joints.
        qpos_dim: 23 = 7 arm + 16 hand joint angles.
        os_dim: 4, the opposition-space vector f_i.
        history_dim: 8, the grasp history h_{i-1} (sentinel -1 for empty slots).
        pointnet_hidden: per-point MLP widths (DP3: 64, 128, 256).
        pointnet_out: point feature size after max-pool + projection (DP3: 64).
        context_hidden: hidden widths of the qpos/history MLP (DP3 state MLP: 64).
        context_out: context feature size (DP3 state MLP: 64).
        down_dims: U-Net channel widths per level (DP3: 512, 1024, 2048).
        kernel_size: U-Net temporal kernel (DP3: 5).
        n_groups: GroupNorm groups (DP3: 8).
        step_embed_dim: sinusoidal diffusion-step embedding size (DP3: 128).
        num_train_timesteps: K, DDPM training steps (DP3: 100).
        num_inference_steps: DDIM steps at inference (DP3: 10).
        beta_schedule: only ``squaredcos_cap_v2`` (DP3, Diffusion Policy).
        prediction_type: what the network predicts: ``epsilon`` (the paper's Eq.
            behavior_cloning_objective, Diffusion Policy, DPPO) or ``sample`` (the clean chunk,
            DP3's default; converges faster on tiny data).
        clip_sample: clip the predicted clean chunk to [-clip_sample_range, +clip_sample_range]
            at every DDIM step (DP3, Diffusion Policy: True; actions are normalised to [-1, 1]).
        clip_sample_range: see ``clip_sample`` (1.0).
        ddim_eta: DDIM stochasticity; 0 is the deterministic DDIM of DP3 inference. DPPO
            fine-tuning samples with eta > 0 or a floored std (see ``scheduler.py``).
        use_os_conditioning: False is the paper's "w/o OS" ablation (Table 2): no f_i in the
            noisy chunk.
        use_history: False is the "w/o grasp history" ablation (Table 2): no h_{i-1} in the
            context encoder.
        finetuned_steps: K' of a DPPO fine-tune that tuned only the last K' < S DDIM steps:
            those steps run a second U-Net (``unet_ft``), the first S - K' the pre-trained one
            (DPPO's ``actor`` / ``actor_ft``). 0 (the default, and a fine-tune of all S steps):
            one U-Net for every step.
    """

    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    n_points: int = 512
    action_dim: int = ACTION_DIM
    qpos_dim: int = QPOS_DIM
    os_dim: int = OS_DIM
    history_dim: int = HISTORY_DIM
    pointnet_hidden: tuple[int, ...] = (64, 128, 256)
    pointnet_out: int = 64
    context_hidden: tuple[int, ...] = (64,)
    context_out: int = 64
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    ddim_eta: float = 0.0
    use_os_conditioning: bool = True
    use_history: bool = True
    finetuned_steps: int = 0

    def __post_init__(self) -> None:
        # JSON round trips turn tuples into lists; keep the declared tuple types.
        for name in ("pointnet_hidden", "context_hidden", "down_dims"):
            setattr(self, name, tuple(int(v) for v in getattr(self, name)))
        self._validate()

    def _validate(self) -> None:
        self._validate_network()
        self._validate_diffusion()

    def _validate_network(self) -> None:
        """Sizes of the encoders and the U-Net (the chunk must fit its down-sampling)."""
        positive = (
            "n_obs_steps",
            "horizon",
            "n_action_steps",
            "n_points",
            "action_dim",
            "qpos_dim",
            "os_dim",
            "history_dim",
            "pointnet_out",
            "context_out",
            "kernel_size",
            "n_groups",
            "step_embed_dim",
            "num_train_timesteps",
            "num_inference_steps",
        )
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ModexConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.n_action_steps > self.horizon:
            raise ValueError(
                f"ModexConfig.n_action_steps (T_a = {self.n_action_steps}) must be <= horizon "
                f"(T_p = {self.horizon}): only actions of the predicted chunk can be executed"
            )
        if not self.down_dims:
            raise ValueError("ModexConfig.down_dims must name at least one U-Net level")
        factor = 2 ** (len(self.down_dims) - 1)
        if self.horizon % factor:
            raise ValueError(
                f"ModexConfig.horizon = {self.horizon} cannot be down-sampled by the U-Net: "
                f"{len(self.down_dims)} levels halve it {len(self.down_dims) - 1} times, so it "
                f"must be a multiple of {factor} "
                f"(e.g. {factor * max(1, round(self.horizon / factor))})"
            )
        bad_groups = [d for d in self.down_dims if d % self.n_groups]
        if bad_groups:
            raise ValueError(
                f"ModexConfig.down_dims {self.down_dims}: every width must be divisible by "
                f"n_groups = {self.n_groups} (GroupNorm); offending {bad_groups}"
            )
        if self.kernel_size % 2 == 0:
            raise ValueError(
                f"ModexConfig.kernel_size must be odd (same padding), got {self.kernel_size}"
            )
        if self.step_embed_dim % 2 or self.step_embed_dim < 4:
            raise ValueError(
                f"ModexConfig.step_embed_dim must be even and >= 4 (sin/cos halves), "
                f"got {self.step_embed_dim}"
            )

    def _validate_diffusion(self) -> None:
        """The noise schedule, the DDIM sampler and the fine-tuned steps."""
        if self.num_train_timesteps > MAX_TRAIN_TIMESTEPS:
            raise ValueError(
                f"ModexConfig.num_train_timesteps must be <= {MAX_TRAIN_TIMESTEPS} (DP3 uses 100, "
                f"DDPM 1000), got {self.num_train_timesteps}"
            )
        if self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(
                f"ModexConfig.num_inference_steps ({self.num_inference_steps}) must be <= "
                f"num_train_timesteps ({self.num_train_timesteps})"
            )
        if self.num_train_timesteps % self.num_inference_steps:
            raise ValueError(
                f"ModexConfig.num_train_timesteps ({self.num_train_timesteps}) must be a multiple "
                f"of num_inference_steps ({self.num_inference_steps}) for evenly spaced DDIM steps"
            )
        if self.beta_schedule != "squaredcos_cap_v2":
            raise ValueError(
                f"ModexConfig.beta_schedule {self.beta_schedule!r} is not supported; "
                "only 'squaredcos_cap_v2' (DP3 / Diffusion Policy)"
            )
        if self.prediction_type not in ("epsilon", "sample"):
            raise ValueError(
                f"ModexConfig.prediction_type must be 'epsilon' or 'sample', "
                f"got {self.prediction_type!r}"
            )
        if not 0.0 <= self.ddim_eta <= 1.0:
            raise ValueError(f"ModexConfig.ddim_eta must be in [0, 1], got {self.ddim_eta}")
        if not 0 <= self.finetuned_steps < self.num_inference_steps:
            raise ValueError(
                f"ModexConfig.finetuned_steps must be in [0, num_inference_steps = "
                f"{self.num_inference_steps}) (0: one U-Net for all steps), "
                f"got {self.finetuned_steps}"
            )
        if self.clip_sample_range <= 0:
            raise ValueError(
                f"ModexConfig.clip_sample_range must be > 0, got {self.clip_sample_range}"
            )

    @property
    def unet_input_dim(self) -> int:
        """Channels of the (OS-augmented) noisy chunk: D_a (+ 4 with OS conditioning)."""
        return self.action_dim + (self.os_dim if self.use_os_conditioning else 0)

    @property
    def obs_feature_dim(self) -> int:
        """Per-observation-step feature: point feature + context feature (DP3: 64 + 64)."""
        return self.pointnet_out + self.context_out

    @property
    def global_cond_dim(self) -> int:
        """Global condition of the U-Net without the step embedding: T_o * feature."""
        return self.n_obs_steps * self.obs_feature_dim


@dataclass(frozen=True)
class Profile:
    """A named pair of configs, selected with ``--profile``."""

    policy: ModexConfig
    train: TrainConfig = field(default_factory=TrainConfig)


#: Named profiles. ``paper`` keeps DP3's values; ``cpu`` trains thousands of steps in well under
#: an hour on 2 cores and samples a chunk in <= 15 ms at batch 1 (numbers in
#: docs/methods/modex_bc.md); ``test`` is for unit tests only.
PROFILES: dict[str, Profile] = {
    "paper": Profile(ModexConfig(), TrainConfig()),
    "cpu": Profile(
        # Two U-Net levels of (64, 128): learns like (64, 128, 256) on this data but samples a
        # chunk in ~13 ms at batch 1 on 2 cores (three levels: ~28 ms). Measured numbers in
        # docs/methods/modex_bc.md.
        # The per-point MLP drops DP3's 256 layer (64-128 then projection to 64): with 512
        # points x T_o = 2 x batch 64 the 128-256 layer alone made a training step ~3x slower.
        # T_a = T_p = 16 (the whole chunk executed before re-planning; DP3's default is 8, DPPO's
        # configs execute the whole chunk, act_steps = horizon_steps): selected on development
        # trials only (training-bank starts, seeds from 300000; T_a 4 / 8 / 12 / 16 gave
        # 32.5 / 52.5 / 62.8 / 63.4 % at stages 2-3, docs/methods/modex_bc.md "T_a").
        # Behaviour cloning does not use T_a; it sets how the policy acts and what DPPO tunes.
        ModexConfig(
            down_dims=(64, 128), step_embed_dim=64, pointnet_hidden=(64, 128), n_action_steps=16
        ),
        TrainConfig(batch_size=64, steps=3000, warmup_steps=200, checkpoint_every=250),
    ),
    "test": Profile(
        ModexConfig(
            n_points=64,
            pointnet_hidden=(16, 32),
            pointnet_out=16,
            context_hidden=(16,),
            context_out=16,
            down_dims=(32, 64),
            step_embed_dim=32,
        ),
        TrainConfig(
            batch_size=16, steps=50, warmup_steps=5, checkpoint_every=25, log_every=5, num_threads=1
        ),
    ),
}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ValueError(f"unknown profile {name!r}; valid: {sorted(PROFILES)}")
    # Copies, so a caller that edits its configs cannot change the registered profile.
    return copy.deepcopy(PROFILES[name])
