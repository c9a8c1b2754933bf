"""MoDex-BC: DP3-style point-cloud diffusion policy conditioned on the OS and the grasp history.

Policy layer (network -> policy -> trainer, as LeRobot's ``DiffusionModel`` /
``DiffusionPolicy``): holds the networks, the normalisers and the diffusion schedule,
implements the zoo interface (:mod:`modex_policies.core.interface`) and exposes the denoising chain
that DPPO fine-tuning (a later issue) consumes.

Conditioning (paper Sec. "MoDex"):

* f_i is concatenated to every action of the noisy chunk at every denoising step (the
  OS-augmented chunk, (B, Tp, Da + 4)); the U-Net predicts noise for the Da action channels only.
* point feature (DP3 encoder) and context feature (qpos, h_{i-1}) of each of the To observation
  steps are concatenated into the global condition, which FiLM-modulates every U-Net block
  together with the diffusion-step embedding.

All diffusion happens in the normalised action space ([-1, 1] per dimension).

Shape glossary:
    B   batch
    To  observation steps (n_obs_steps)
    Tp  predicted action steps (horizon)
    Ta  executed action steps (n_action_steps)
    Da  action dimension (22)
    Do  per-step observation feature (pointnet_out + context_out)
    M   points per cloud
    K   training diffusion steps
    S   DDIM inference steps
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from modex_policies.core.interface import BATCH_ACTION, BATCH_OBS, ChunkedPolicy, validate_obs_batch
from modex_policies.core.normalizer import ActionQposNormalized, MinMaxNormalizer
from modex_policies.modex.config import ModexConfig
from modex_policies.modex.networks import ConditionalUnet1D, ContextEncoder, PointNetEncoder
from modex_policies.modex.scheduler import DiffusionSchedule, StepGaussian, sample_from_step
from seqgrasp_env.data.episodes import Episode, StepWindows


@dataclass
class DenoisingChain:
    """A full DDIM chain, in normalised action space (what DPPO needs for log-probabilities).

    Attributes:
        chunks: (B, S + 1, Tp, Da); ``chunks[:, 0]`` is the initial noise, ``chunks[:, -1]``
            the clean chunk.
        means: (B, S, Tp, Da), mean of the Gaussian of step s (from ``chunks[:, s]``).
        stds: (S,), std of step s as sampled (after any ``min_std`` floor).
        timesteps: (S,) int64, diffusion timestep of each step.
    """

    chunks: torch.Tensor
    means: torch.Tensor
    stds: torch.Tensor
    timesteps: torch.Tensor


@dataclass
class Condition:
    """What the U-Net is conditioned on for one batch of observations.

    Attributes:
        global_cond: (B, To * Do).
        opposition: (B, 4) f_i, or None without OS conditioning.
    """

    global_cond: torch.Tensor
    opposition: torch.Tensor | None


class ModexPolicy(nn.Module, ActionQposNormalized, ChunkedPolicy):
    """MoDex-BC policy (and the actor that MoDex's DPPO fine-tunes).

    Args:
        config: network, schedule, chunking and ablation switches.
    """

    #: How :func:`modex_policies.core.checkpoint.load_policy` rebuilds the config.
    config_class = ModexConfig

    def __init__(self, config: ModexConfig):
        nn.Module.__init__(self)
        ChunkedPolicy.__init__(self, config.n_obs_steps, config.n_action_steps)
        self.config = config
        self.chunk_length = config.horizon
        self.point_encoder = PointNetEncoder(config.pointnet_hidden, config.pointnet_out)
        self.context_encoder = ContextEncoder(
            config.qpos_dim,
            config.history_dim if config.use_history else 0,
            config.context_hidden,
            config.context_out,
        )
        self.unet = ConditionalUnet1D(
            input_dim=config.unet_input_dim,
            output_dim=config.action_dim,
            global_cond_dim=config.global_cond_dim,
            step_embed_dim=config.step_embed_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
        )
        # DPPO with K' < S: the last K' steps run their own, fine-tuned copy of the U-Net.
        self.unet_ft = copy.deepcopy(self.unet) if config.finetuned_steps else None
        self.action_normalizer = MinMaxNormalizer(config.action_dim)
        self.qpos_normalizer = MinMaxNormalizer(config.qpos_dim)
        self.schedule = DiffusionSchedule(
            config.num_train_timesteps,
            config.num_inference_steps,
            config.clip_sample,
            config.clip_sample_range,
        )

    # ---- data ------------------------------------------------------------------------------

    @classmethod
    def config_for_episodes(cls, config: ModexConfig, episodes: list[Episode]) -> ModexConfig:
        """``config`` with ``n_points`` set to the clouds' M in the data (the trainer calls it)."""
        n_points = episodes[0].observations["point_cloud"].shape[1]
        return config if n_points == config.n_points else config.replace(n_points=n_points)

    def training_windows(self, episodes: list[Episode]) -> StepWindows:
        """The BC samples of this policy: To observations paired with a Tp-action chunk."""
        return StepWindows(episodes, self.config.n_obs_steps, self.config.horizon)

    def _obs_tensors(self, obs_batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Validate (B, To', ...) observations, keep the last To steps, as float32 tensors."""
        obs = validate_obs_batch(obs_batch, batch_dims=2)
        to = obs["qpos"].shape[1]
        if to < self.n_obs_steps:
            raise ValueError(
                f"observation history has {to} steps, the policy needs "
                f"n_obs_steps = {self.n_obs_steps}"
            )
        return {
            k: torch.from_numpy(np.ascontiguousarray(v[:, to - self.n_obs_steps :]))
            for k, v in obs.items()
        }

    # ---- conditioning -------------------------------------------------------------------------

    def encode_condition(self, obs: dict[str, torch.Tensor]) -> Condition:
        """Observation tensors (B, To, ...) -> U-Net condition."""
        global_cond = self.observation_encoding(
            obs, self.point_encoder, self.context_encoder, self.config.use_history
        )
        # f_i is constant within a stage; take the newest step.
        opposition = obs["opposition"][:, -1] if self.config.use_os_conditioning else None
        return Condition(global_cond, opposition)

    def observation_encoding(
        self,
        obs: dict[str, torch.Tensor],
        point_encoder: nn.Module,
        context_encoder: nn.Module,
        use_history: bool,
    ) -> torch.Tensor:
        """(B, To, ...) -> (B, To * Do): per step the point feature and the (qpos, history)
        context feature, with the policy's qpos normaliser (DPPO's own-encoder critic passes
        its own encoders)."""
        b, to = obs["qpos"].shape[:2]
        points = obs["point_cloud"].flatten(0, 1)  # (B*To, M, 3), metres, world frame
        point_feat = point_encoder(points)
        qpos = self.qpos_normalizer.normalize(obs["qpos"]).flatten(0, 1)
        history = obs["history"].flatten(0, 1) if use_history else None
        context = context_encoder(qpos, history)
        return torch.cat([point_feat, context], dim=-1).reshape(
            b, to * (point_feat.shape[-1] + context.shape[-1])
        )

    def augment_chunk(self, chunk: torch.Tensor, opposition: torch.Tensor | None) -> torch.Tensor:
        """OS-augmented chunk: (B, Tp, Da) -> (B, Tp, Da + 4), f_i appended to every action."""
        if opposition is None:
            return chunk
        return torch.cat([chunk, opposition[:, None].expand(-1, chunk.shape[1], -1)], dim=-1)

    # ---- training --------------------------------------------------------------------------------

    def compute_loss(
        self, batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """DDPM loss, paper Eq. (behavior_cloning_objective): MSE to the injected noise
        (``prediction_type="epsilon"``, the default) or to the clean chunk (``"sample"``, DP3).

        Args:
            batch: ``{"obs": {key: (B, To, ...)}, "action": (B, Tp, Da)}`` in physical units.
            generator: source of the diffusion timesteps and noise (the trainer passes one
                seeded by (seed, step) so a resumed run draws the same noise).
        """
        self._check_fitted()
        obs = self._obs_tensors(batch[BATCH_OBS])
        action = torch.as_tensor(np.asarray(batch[BATCH_ACTION], dtype=np.float32))
        if action.ndim != 3 or action.shape[1:] != (self.config.horizon, self.config.action_dim):
            raise ValueError(
                f"batch action must be (B, {self.config.horizon}, "
                f"{self.config.action_dim}), got {tuple(action.shape)}"
            )
        x0 = self.action_normalizer.normalize(action)
        cond = self.encode_condition(obs)
        b = x0.shape[0]
        t = torch.randint(0, self.config.num_train_timesteps, (b,), generator=generator)
        noise = torch.randn(x0.shape, generator=generator)
        x_t = self.schedule.add_noise(x0, noise, t)
        pred = self.unet(self.augment_chunk(x_t, cond.opposition), t, cond.global_cond)
        target = noise if self.config.prediction_type == "epsilon" else x0
        loss = F.mse_loss(pred, target)
        return loss, {"loss": float(loss.detach())}

    # ---- sampling --------------------------------------------------------------------------------

    def denoiser(self, step_index: int) -> ConditionalUnet1D:
        """The U-Net of DDIM step ``step_index`` (0 = the noisiest): ``unet_ft`` for the last
        ``config.finetuned_steps`` steps of a partial DPPO fine-tune, else ``unet``."""
        k_ft = self.config.finetuned_steps
        if k_ft and step_index >= self.config.num_inference_steps - k_ft:
            return self.unet_ft
        return self.unet

    def step_index(self, t: int) -> int:
        """Position of diffusion timestep ``t`` in the DDIM chain (0 = the noisiest)."""
        hits = (self.schedule.timesteps == int(t)).nonzero()
        if not hits.numel():
            raise ValueError(
                f"timestep {t} is not a DDIM step of this policy "
                f"({self.schedule.timesteps.tolist()})"
            )
        return int(hits[0, 0])

    def step_gaussian(
        self,
        cond: Condition,
        x_t: torch.Tensor,
        t: int,
        eta: float | None = None,
        films=None,
        step_index: int | None = None,
    ) -> StepGaussian:
        """The Gaussian of one DDIM step from timestep ``t`` (differentiable; DPPO re-evaluates it).

        Args:
            cond: from :meth:`encode_condition`.
            x_t: (B, Tp, Da) noisy chunk, normalised.
            t: diffusion timestep (an element of ``self.schedule.timesteps``).
            eta: DDIM eta (default ``config.ddim_eta``).
            films: pre-computed FiLM parameters for ``t`` (a speed-up used by the sampler).
            step_index: ``t``'s position in the chain, if the caller knows it (the sampler);
                otherwise looked up.
        """
        eta = self.config.ddim_eta if eta is None else eta
        x_in = self.augment_chunk(x_t, cond.opposition)
        net = self.denoiser(self.step_index(t) if step_index is None else step_index)
        if films is None:
            out = net(x_in, torch.full((x_t.shape[0],), t, dtype=torch.int64), cond.global_cond)
        else:
            out = net.denoise(x_in, films)
        return self.schedule.ddim_step_gaussian(x_t, out, t, eta, self.config.prediction_type)

    def sample_chain(
        self,
        cond: Condition,
        generator: torch.Generator | None = None,
        eta: float | None = None,
        min_std: float = 0.0,
        noise_clip: float | None = None,
        record: bool = True,
    ) -> DenoisingChain | torch.Tensor:
        """Run the DDIM chain from Gaussian noise.

        Args:
            cond: from :meth:`encode_condition`, batch B.
            generator: noise source (initial chunk and per-step noise).
            eta: DDIM eta (default ``config.ddim_eta``; 0 = deterministic after the first draw).
            min_std: floor on each step's std while sampling (DPPO ``min_sampling_denoising_std``).
            noise_clip: clamp of the per-step standard-normal noise (DPPO: 3).
            record: return the whole :class:`DenoisingChain`; False returns only the clean
                normalised chunk (B, Tp, Da) and saves the bookkeeping.
        """
        b = cond.global_cond.shape[0]
        shape = (b, self.config.horizon, self.config.action_dim)
        x = torch.randn(shape, generator=generator, dtype=cond.global_cond.dtype)
        timesteps = self.schedule.timesteps
        # The condition does not change along the chain: compute every step's FiLM at once
        # (per U-Net: a partial DPPO fine-tune runs two).
        films = self._chain_films(timesteps, cond.global_cond)
        chunks, means, stds = [x], [], []
        for s, t in enumerate(timesteps.tolist()):
            step = self.step_gaussian(cond, x, t, eta, films=films[s], step_index=s)
            x = sample_from_step(step, generator, min_std=min_std, noise_clip=noise_clip)
            if record:
                chunks.append(x)
                means.append(step.mean)
                stds.append(torch.clamp(step.std, min=min_std))
        if not record:
            return x
        return DenoisingChain(
            torch.stack(chunks, 1), torch.stack(means, 1), torch.stack(stds), timesteps.clone()
        )

    def _chain_films(self, timesteps: torch.Tensor, global_cond: torch.Tensor) -> list:
        """Every step's FiLM parameters, each from the U-Net that runs that step."""
        s0 = len(timesteps) - self.config.finetuned_steps  # = S without a partial fine-tune
        films = self.unet.film_parameters(timesteps[:s0], global_cond)
        if s0 < len(timesteps):
            films += self.unet_ft.film_parameters(timesteps[s0:], global_cond)
        return films

    def predict_chunk(
        self,
        obs_batch: Mapping[str, Any],
        generator: torch.Generator | None = None,
        *,
        record: bool = False,
    ):
        """(B, To, ...) raw observations -> (B, Tp, Da) float32 actions in physical units.

        ``record=True`` also returns the :class:`DenoisingChain` that produced them (normalised
        space, the tensors DPPO re-evaluates log-probabilities on); the random draws are the same
        either way, so recording does not change the actions.
        """
        self._check_fitted()
        # inference_mode is the fast path; a recorded chain must stay usable in autograd later.
        with torch.no_grad() if record else torch.inference_mode():
            cond = self.encode_condition(self._obs_tensors(obs_batch))
            out = self.sample_chain(cond, generator=generator, record=record)
            x0 = out.chunks[:, -1] if record else out
            chunk = self.action_normalizer.unnormalize(x0).numpy().astype(np.float32, copy=False)
        return (chunk, out) if record else chunk
