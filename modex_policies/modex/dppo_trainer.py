"""The DPPO trainer: fine-tunes a MoDex-BC checkpoint into MoDex, exactly resumable.

One iteration (DPPO, ``agent/finetune/train_ppo_diffusion_agent.py`` with
``reset_at_iteration``) is a rollout (:mod:`modex_policies.modex.dppo_rollout`) and an update
(:mod:`modex_policies.modex.dppo_update`); this module builds the actor, critic, optimisers
and LR schedules, saves and resumes them through the trainer base
(:class:`~modex_policies.core.workspace.Workspace`) and logs one row per iteration.

Output folder: ``finetune_state.safetensors`` (resumable: the actor's trainable tensors,
critic, optimisers, schedulers, reward scaler, iteration, RNG states; safetensors + JSON, never
unpickled; a ``finetune_state.pt`` of the earlier torch format still resumes),
``policy.safetensors`` (the fine-tuned actor, method ``modex``: what evaluation loads),
``log.csv`` and ``tb/`` (TensorBoard), one row per iteration, ``config.json`` and
``provenance.json``. A run killed at any point resumes from its last checkpoint and ends with
the same weights as an uninterrupted run (the rollouts' env seeds, the chain noise and the
minibatch order are pure functions of (seed, iteration)).
"""

from __future__ import annotations

import copy
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from modex_policies.core.checkpoint import (
    CheckpointError,
    cameras_metadata,
    load_policy,
    save_policy,
)
from modex_policies.core.csvlog import read_rows
from modex_policies.core.sensor import sensor_kwargs
from modex_policies.core.shipped import checkpoint_path
from modex_policies.core.workspace import LOG_FILE, ROLLOUT_FIELDS, Workspace
from modex_policies.modex.dppo import PRIVILEGED_DIM, UNET_PARTS, Critic, RunningRewardScaler
from modex_policies.modex.dppo_config import DPPOConfig
from modex_policies.modex.dppo_rollout import Rollout, RolloutMixin
from modex_policies.modex.dppo_update import UpdateMixin
from modex_policies.modex.networks import ContextEncoder, PointNetEncoder
from modex_policies.modex.policy import ModexPolicy
from modex_policies.modex.train import write_provenance
from seqgrasp_env.bank import default_eval_bank_path
from seqgrasp_env.data.manifest import sha256_file
from seqgrasp_env.rewards import RewardConfig
from seqgrasp_env.vector import SeqGraspVectorEnv

STATE_FILE = "finetune_state.safetensors"
#: The torch-format state this trainer wrote before (still resumed: read with weights_only).
LEGACY_STATE_FILE = "finetune_state.pt"
POLICY_FILE = "policy.safetensors"
#: Policy metadata key: the r_base terms a fine-tune switched off ("" = every term, the paper's
#: MoDex).
REWARD_WITHOUT_KEY = "reward_without"
#: Metadata key of a saved policy's DPPO config (JSON).
DPPO_CONFIG_KEY = "dppo_config"
LOG_FIELDS = (
    "iteration",
    "env_steps",
    "episodes",
    "return_mean",
    *ROLLOUT_FIELDS,
    "unstable",
    "policy_loss",
    "value_loss",
    "approx_kl",
    "clip_fraction",
    "ratio_mean",
    "explained_variance",
    "epochs_run",
    "actor_updated",
    "actor_lr",
    "critic_lr",
    "env_steps_per_s",
    "rollout_s",
    "update_s",
    "elapsed_s",
    "bc_loss",
    "minibatches",
    "actor_steps",
)


def warmup_cosine_floor(iteration: int, warmup: int, total: int, floor: float) -> float:
    """LR multiplier: linear warm-up, then cosine from 1 to ``floor`` at ``total`` (DPPO's
    ``CosineAnnealingWarmupRestarts`` with one cycle)."""
    if iteration < warmup:
        return (iteration + 1) / (warmup + 1)
    progress = min(1.0, (iteration - warmup) / max(1, total - warmup))
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))


def load_resume_state(out_dir: str | Path) -> dict[str, Any] | None:
    """The DPPO state a run in ``out_dir`` would resume from, or None where it has none yet."""
    return DPPOTrainer.read_state(out_dir)


def finetune_actor(base: torch.nn.Module, init: Path, ft_denoising_steps: int) -> ModexPolicy:
    """The actor DPPO fine-tunes from the policy loaded from ``init``: ``base`` itself where its
    config already fine-tunes ``ft_denoising_steps`` (a MoDex resumed as init), else a copy with
    a separate fine-tuned U-Net for the last ``ft_denoising_steps`` DDIM steps (none when all
    steps are fine-tuned), initialised from the pre-trained one."""
    if not isinstance(base, ModexPolicy):
        raise CheckpointError(
            f"--init {init} holds a {type(base).__name__}; DPPO "
            "fine-tunes MoDex-BC / MoDex checkpoints (ModexPolicy)"
        )
    s, k_ft = base.config.num_inference_steps, ft_denoising_steps
    if k_ft > s:
        raise ValueError(f"ft_denoising_steps = {k_ft} > the policy's {s} DDIM steps ({init})")
    want = 0 if k_ft == s else k_ft
    have = base.config.finetuned_steps
    if have == want:
        return base.eval()
    if have:
        raise ValueError(
            f"{init} was fine-tuned on its last {have} DDIM steps; "
            f"ft_denoising_steps = {k_ft} would mix two fine-tunes"
        )
    actor = ModexPolicy(base.config.replace(finetuned_steps=want))
    missing, unexpected = actor.load_state_dict(base.state_dict(), strict=False)
    if unexpected or any(not m.startswith("unet_ft.") for m in missing):
        raise CheckpointError(f"{init} does not match its config: {missing} {unexpected}")
    actor.unet_ft.load_state_dict(actor.unet.state_dict())
    return actor.eval()


def select_trainable(actor: ModexPolicy, cfg: DPPOConfig) -> list[torch.nn.Parameter]:
    """Freeze all but the fine-tuned U-Net's ``unet_parts`` (all of it by default) and, with
    ``finetune_encoder``, the encoders; the trainable parameters."""
    net = actor.unet_ft if actor.config.finetuned_steps else actor.unet
    modules = [getattr(net, name) for name in cfg.unet_parts or UNET_PARTS]
    modules += [actor.point_encoder, actor.context_encoder] if cfg.finetune_encoder else []
    for p in actor.parameters():
        p.requires_grad_(False)
    params = [p for m in modules for p in m.parameters()]
    for p in params:
        p.requires_grad_(True)
    return params


def load_trainable(actor: ModexPolicy, trainable: dict[str, torch.Tensor], where: str) -> None:
    """Copy a fine-tuning state's ``actor_trainable`` tensors into ``actor`` (the rest of the
    actor is the --init file's). Every trainable tensor must come from the state: one left
    out would keep its --init weights without a word (``where`` names the state's folder)."""
    expected = {n for n, p in actor.named_parameters() if p.requires_grad}
    got = set(trainable)
    if got != expected:
        raise CheckpointError(
            f"the fine-tuning state in {where} does not hold this run's trainable tensors: "
            f"missing {sorted(expected - got)[:3]}, extra {sorted(got - expected)[:3]}"
        )
    params = dict(actor.named_parameters())
    with torch.no_grad():
        for name, value in trainable.items():
            if name not in params or params[name].shape != value.shape:
                raise CheckpointError(f"fine-tuning state does not match the actor ({name})")
            params[name].copy_(value)


def dppo_policy_metadata(
    cfg: DPPOConfig, iteration: int, init_sha256: str, cameras
) -> dict[str, str]:
    """What a saved MoDex policy records about its fine-tune, so a file tells which run it is
    (Table 2's reward ablations differ only here): the iteration, the init by hash, the reward
    terms switched off (comma-separated, empty for the paper's full r_base), the cloud sensor,
    and the whole fine-tuning config (two cpu64 runs differed only in their minibatch, which
    nothing else in the file showed)."""
    return {
        "dppo_iteration": str(iteration),
        "init_sha256": init_sha256,
        REWARD_WITHOUT_KEY: ",".join(cfg.reward_without),
        DPPO_CONFIG_KEY: cfg.to_json(),
        **cameras_metadata(cameras),
    }


def check_state_init(state: dict[str, Any], init: Path, init_sha256: str) -> None:
    """A fine-tuning state continues (or is exported) only from the init it started from."""
    saved = state["extra"]["init_sha256"]
    if saved != init_sha256:
        raise CheckpointError(
            f"--init {init} is not the checkpoint this run started from (sha256 "
            f"{saved[:12]}...); use the run's own --init"
        )


def saved_config(state: dict[str, Any], iterations: int | None = None) -> DPPOConfig:
    """The config a fine-tuning state was saved with; ``iterations`` (a resumed run's new
    target) replaces the saved one when given."""
    saved = json.loads(state["extra"]["dppo_config"])
    if iterations is not None:
        saved["iterations"] = iterations
    return DPPOConfig.from_dict(saved)


def export_policy(run_dir: str | Path, init: str | Path, dst: str | Path) -> Path:
    """Write the policy of the DPPO run in ``run_dir`` (its fine-tuning state, fine-tuned from
    ``init``) to ``dst`` with this code's metadata, training nothing: for a run whose
    ``policy.safetensors`` was saved before a metadata field existed. The weights are the
    state's, so they equal the run's own policy file's."""
    state = load_resume_state(run_dir)
    if state is None:
        raise FileNotFoundError(f"{Path(run_dir) / STATE_FILE} missing: nothing to export")
    init = checkpoint_path(init)  # a file, or a shipped name ("modex-bc")
    init_sha256 = sha256_file(init)
    check_state_init(state, init, init_sha256)
    cfg = saved_config(state)
    base = load_policy(init)
    actor = finetune_actor(base, init, cfg.ft_denoising_steps)
    select_trainable(actor, cfg)  # the run's trainable set, which the state must hold
    load_trainable(actor, state["extra"]["actor_trainable"], str(run_dir))
    iteration = int(state["extra"]["iteration"])
    meta = dppo_policy_metadata(cfg, iteration, init_sha256, base.point_cloud_cameras)
    save_policy(actor, dst, method="modex", extra_metadata=meta)
    return Path(dst)


class DPPOTrainer(Workspace, RolloutMixin, UpdateMixin):
    """DPPO fine-tuning of a MoDex-BC (or MoDex) checkpoint, exactly resumable.

    Args:
        cfg: the fine-tuning config; on resume the saved one is used except ``iterations``.
        init: the policy checkpoint to fine-tune (a MoDex-BC or MoDex ``.safetensors``).
        out_dir: output folder (a fresh run into a folder holding a run is refused).
        resume: continue from the state in ``out_dir`` if it has one.
        show_progress: tqdm bar.
        env_kwargs: extra :class:`~seqgrasp_env.env.SeqGraspEnv` arguments (tests; never the
            evaluation bank).
        state: a state already read with :func:`load_resume_state` to continue from (the CLI
            reads it once to check its overrides); implies ``resume``.
        overwrite: delete the run already in ``out_dir`` (its state, log, policy) first.
    """

    STATE_FILE = STATE_FILE
    LEGACY_STATE_FILE = LEGACY_STATE_FILE
    LOG_FIELDS = LOG_FIELDS
    LOG_KEY = "iteration"
    TB_PREFIX = "dppo"
    RUN_FILES = (LOG_FILE, POLICY_FILE, "policy_itr*.safetensors")
    # The actor's frozen part is the --init file (checked by hash on resume): only its trainable
    # tensors are saved (extra_state), which keeps a cpu-profile state well under 25 MB.
    exclude_state_keys = ("actor", "base_actor")

    def __init__(
        self,
        cfg: DPPOConfig,
        init: str | Path,
        out_dir: str | Path,
        resume: bool = False,
        show_progress: bool = True,
        env_kwargs: dict[str, Any] | None = None,
        state: dict[str, Any] | None = None,
        overwrite: bool = False,
    ):
        self.out_dir = Path(out_dir)
        self.init = checkpoint_path(init)  # a file, or a shipped name ("modex-bc")
        if self.claim(self.out_dir, resume or state is not None, overwrite) and state is None:
            state = self.read_state(self.out_dir)
        if state is not None:
            cfg = saved_config(state, iterations=cfg.iterations)
        self.cfg = cfg
        self.show_progress = show_progress
        torch.set_num_threads(cfg.num_threads)
        init_policy = load_policy(self.init)
        # rollouts see the clouds MoDex-BC was trained on, and MoDex keeps that sensor
        self.cameras = init_policy.point_cloud_cameras
        self.actor = finetune_actor(init_policy, self.init, cfg.ft_denoising_steps)
        self.init_sha256 = sha256_file(self.init)  # once: every checkpoint records it
        if state is not None:
            check_state_init(state, self.init, self.init_sha256)
        # The frozen pre-trained policy, for DPPO's optional BC regulariser: a copy of the actor
        # before any update or restore (the checkpoint is read once).
        self.base_actor = copy.deepcopy(self.actor) if cfg.bc_loss_coeff > 0 else None
        if self.base_actor is not None:
            for p in self.base_actor.parameters():
                p.requires_grad_(False)
        self.trainable = self._select_trainable()
        self._build_learners()
        self.iteration = 0
        if state is not None:
            self.load_state_dict(state)
        self.env = self._make_env(env_kwargs or {})
        self._write_run_files()

    # ---- construction ---------------------------------------------------------------------

    def _select_trainable(self) -> list[torch.nn.Parameter]:
        return select_trainable(self.actor, self.cfg)

    def _build_learners(self) -> None:
        """Critic (seeded), the two AdamW optimisers, their LR schedules, the reward scaler."""
        cfg, pc = self.cfg, self.actor.config
        torch.manual_seed(cfg.seed)  # critic initialisation
        own = None
        if cfg.critic_input == "own":
            own = (
                PointNetEncoder(pc.pointnet_hidden, pc.pointnet_out),
                ContextEncoder(pc.qpos_dim, pc.history_dim, pc.context_hidden, pc.context_out),
            )
        self.critic = Critic(
            pc.global_cond_dim,
            cfg.critic_hidden,
            own,
            PRIVILEGED_DIM if cfg.critic_privileged else 0,
        )
        self.actor_opt = torch.optim.AdamW(
            self.trainable, lr=cfg.actor_lr, weight_decay=cfg.actor_weight_decay
        )
        self.critic_opt = torch.optim.AdamW(
            self.critic.parameters(), lr=cfg.critic_lr, weight_decay=cfg.critic_weight_decay
        )

        def sched(i: int) -> float:
            return warmup_cosine_floor(
                i, cfg.lr_warmup_iterations, cfg.iterations, cfg.min_lr_fraction
            )

        self.actor_sched = torch.optim.lr_scheduler.LambdaLR(self.actor_opt, sched)
        self.critic_sched = torch.optim.lr_scheduler.LambdaLR(self.critic_opt, sched)
        self.scaler = RunningRewardScaler(cfg.n_envs, cfg.gamma)

    def _make_env(self, env_kwargs: dict[str, Any]):

        bank = env_kwargs.get("init_state_bank")
        if bank is not None and Path(bank).resolve() == Path(default_eval_bank_path()).resolve():
            raise ValueError(
                "fine-tuning must never start from the evaluation bank "
                f"({default_eval_bank_path()}); it uses the training bank"
            )
        kwargs = {**sensor_kwargs(self.cameras), **env_kwargs}
        if self.cfg.reward_without:
            kwargs["reward_config"] = RewardConfig.without(*self.cfg.reward_without)
        return SeqGraspVectorEnv(
            num_envs=self.cfg.n_envs,
            max_episode_steps=self.cfg.max_episode_steps,
            num_threads=self.cfg.num_threads,
            **kwargs,
        )

    def _write_run_files(self) -> None:
        self.write_config(
            {
                "dppo": self.cfg.to_dict(),
                "policy": self.actor.config.to_dict(),
                "init": str(self.init),
            }
        )

        write_provenance(
            self.out_dir,
            None,
            self.cfg.seed,
            method="modex",
            extra={
                "init": str(self.init),
                "init_sha256": self.init_sha256,
                "reward_without": list(self.cfg.reward_without),
            },
        )

    # ---- state ----------------------------------------------------------------------------

    def extra_state(self) -> dict[str, Any]:
        trainable = {
            n: p.detach().clone() for n, p in self.actor.named_parameters() if p.requires_grad
        }
        return {
            "iteration": self.iteration,
            "dppo_config": self.cfg.to_json(),
            "init_sha256": self.init_sha256,
            "actor_trainable": trainable,
        }

    def load_extra_state(self, extra: dict[str, Any]) -> None:
        load_trainable(self.actor, extra["actor_trainable"], str(self.out_dir))
        self.iteration = int(extra["iteration"])
        self.rewind_log(self.iteration)

    @classmethod
    def convert_legacy(cls, old: dict[str, Any]) -> dict[str, Any]:
        """A ``finetune_state.pt`` of the torch format in this format's layout (tensors and
        values unchanged)."""
        if old.get("kind") != "dppo":
            raise CheckpointError("the torch-format state is not a DPPO fine-tuning state")
        learners = ("critic", "actor_opt", "critic_opt", "actor_sched", "critic_sched", "scaler")
        extra = ("iteration", "dppo_config", "init_sha256", "actor_trainable")
        return {
            "trainer": cls.__name__,
            "attributes": {k: old[k] for k in learners},
            "extra": {k: old[k] for k in extra},
            "rng": old["rng"],
        }

    def save_checkpoint(self) -> None:
        # The policy first, the state (the resume point) last: see BCTrainer.save_checkpoint.
        self._save_policy(self.out_dir / POLICY_FILE)
        self.save_state()

    def _save_policy(self, path: Path) -> None:
        save_policy(self.actor, path, method="modex", extra_metadata=self.policy_metadata())

    def policy_metadata(self) -> dict[str, str]:
        return dppo_policy_metadata(self.cfg, self.iteration, self.init_sha256, self.cameras)

    # ---- log ------------------------------------------------------------------------------

    def _row(
        self,
        ro: Rollout,
        upd: dict[str, float],
        env_steps_total: int,
        t_update: float,
        t_start: float,
    ) -> dict[str, Any]:
        row: dict[str, Any] = {
            "iteration": self.iteration,
            "env_steps": env_steps_total,
            "episodes": len(ro.success),
            "return_mean": float(ro.returns.mean()),
            "success": float(ro.success.mean()),
            "os_respected": float(ro.os_respected.mean()),
            "unstable": int(ro.unstable.sum()),
        }
        for stage in (1, 2, 3):
            m = ro.stages == stage
            row[f"episodes_stage{stage}"] = int(m.sum())
            row[f"success_stage{stage}"] = float(ro.success[m].mean()) if m.any() else float("nan")
        row.update(upd)
        row.update(
            {
                "actor_lr": self.actor_opt.param_groups[0]["lr"],
                "critic_lr": self.critic_opt.param_groups[0]["lr"],
                "env_steps_per_s": ro.env_steps / max(ro.seconds, 1e-9),
                "rollout_s": ro.seconds,
                "update_s": t_update,
                "elapsed_s": time.perf_counter() - t_start,
            }
        )
        return row

    def _logged_env_steps(self) -> int:
        rows = read_rows(self.out_dir / LOG_FILE)
        return int(rows[-1]["env_steps"]) if rows else 0

    # ---- loop -----------------------------------------------------------------------------

    def _iterate(self, env_steps: int, t_start: float) -> tuple[dict[str, Any], int]:
        """One rollout and update, logged; a checkpoint or snapshot where one is due."""
        ro = self.rollout()
        if not np.isfinite(ro.rewards).all():
            raise FloatingPointError(f"non-finite env reward at iteration {self.iteration}")
        t0 = time.perf_counter()
        upd = self.update(ro)
        env_steps += ro.env_steps
        row = self._row(ro, upd, env_steps, time.perf_counter() - t0, t_start)
        self.iteration += 1
        self.log(row)
        if self.iteration % self.cfg.checkpoint_every == 0 or self.iteration == self.cfg.iterations:
            self.save_checkpoint()
        if self.cfg.snapshot_every and self.iteration % self.cfg.snapshot_every == 0:
            self._save_policy(self.out_dir / f"policy_itr{self.iteration}.safetensors")
        return row, env_steps

    def run(self, stop_at: int | None = None) -> dict[str, Any]:
        """Iterate until ``cfg.iterations`` (or ``stop_at``, for tests that simulate a kill)."""
        end = self.cfg.iterations if stop_at is None else min(stop_at, self.cfg.iterations)
        self.open_log(self.iteration)
        env_steps = self._logged_env_steps()
        t_start = time.perf_counter()
        bar = tqdm(
            total=self.cfg.iterations,
            initial=self.iteration,
            desc="dppo",
            unit="itr",
            disable=not self.show_progress,
            dynamic_ncols=True,
        )
        last: dict[str, Any] = {}
        try:
            while self.iteration < end:
                last, env_steps = self._iterate(env_steps, t_start)
                bar.update(1)
                bar.set_postfix(success=f"{last['success']:.2f}", kl=f"{last['approx_kl']:.1e}")
        finally:
            bar.close()
            self.close_log()
        return last

    def close(self) -> None:
        self.env.close()
