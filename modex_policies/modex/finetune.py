"""MoDex: DPPO fine-tuning of a MoDex-BC checkpoint on the paper's reward (the command line).

Usage::

    python -m modex_policies.finetune --init checkpoints/modex_bc_cpu.safetensors --profile cpu \\
        --out runs/modex_cpu
    python -m modex_policies.finetune --init ... --out runs/modex_cpu --resume        # after a kill
    python -m modex_policies.finetune --init ... --reward-without grasp --out runs/dppo_wo_grasp
    python -m modex_policies.finetune --init ... --out runs/modex_cpu --export DST.safetensors

One iteration (DPPO, ``agent/finetune/train_ppo_diffusion_agent.py`` with
``reset_at_iteration``): every env of the native vector env starts a stage episode at a stage,
OS and (stages 2/3) training-bank history drawn by :func:`~modex_policies.modex.dppo.episode_specs`;
the actor samples a stochastic DDIM chain per decision (eta, std floor, noise clamp of
:class:`~modex_policies.modex.dppo.DPPOConfig`) and executes the first Ta actions, the decision's
reward being the sum over them; then GAE on the env MDP, and ``update_epochs`` passes of the PPO
clipped objective over minibatches of (decision, fine-tuned denoising step) pairs, with the
denoising-discounted advantage, the clip schedule over denoising steps, value loss and the
target-KL stop.

Output folder: ``finetune_state.pt`` (resumable: actor, critic, optimisers, schedulers, reward
scaler, iteration; ``torch.load(weights_only=True)``), ``policy.safetensors`` (the fine-tuned
actor, method ``modex``: what evaluation loads), ``log.csv`` and ``tb/`` (TensorBoard), one row
per iteration, ``config.json`` and ``provenance.json``. A run killed at any point resumes from
its last checkpoint and ends with the same weights as an uninterrupted run (the rollouts'
env seeds, the chain noise and the minibatch order are pure functions of (seed, iteration)).

Shape glossary: as :mod:`modex_policies.modex.dppo` (N envs, T decisions, K' fine-tuned steps,
S DDIM steps, To observation steps, Tp / Ta predicted / executed actions, Da = 22, G condition).
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from modex_policies.core.checkpoint import (
    CheckpointError,
    cameras_metadata,
    load_policy,
    load_train_state,
    save_policy,
    save_train_state,
)
from modex_policies.core.csvlog import append_row, rewind
from modex_policies.core.training import capture_rng_state, restore_rng_state
from modex_policies.modex.dppo import (
    DPPO_PROFILES,
    PRIVILEGED_DIM,
    UNET_PARTS,
    Critic,
    DPPOConfig,
    RunningRewardScaler,
    clip_coefficient,
    denoising_discount,
    episode_specs,
    explained_variance,
    gae_advantages,
    get_dppo_profile,
    ppo_policy_loss,
    privileged_features,
    step_log_prob,
    value_loss,
)
from modex_policies.modex.networks import ContextEncoder, PointNetEncoder
from modex_policies.modex.policy import Condition, ModexPolicy
from modex_policies.modex.scheduler import ddim_step_gaussian_batched
from seqgrasp_env.data.manifest import sha256_file

STATE_FILE = "finetune_state.pt"
POLICY_FILE = "policy.safetensors"
LOG_FILE = "log.csv"
#: Policy metadata key: the r_base terms a fine-tune switched off ("" = every term, the paper's MoDex).
REWARD_WITHOUT_KEY = "reward_without"
#: Metadata key of a saved policy's DPPO config (JSON).
DPPO_CONFIG_KEY = "dppo_config"
LOG_FIELDS = (
    "iteration",
    "env_steps",
    "episodes",
    "return_mean",
    "success",
    "success_stage1",
    "success_stage2",
    "success_stage3",
    "episodes_stage1",
    "episodes_stage2",
    "episodes_stage3",
    "os_respected",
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


def iteration_generator(seed: int, iteration: int, stream: int) -> torch.Generator:
    """Generator of one iteration's chain noise (stream 0) or minibatch order (stream 1)."""
    state = np.random.SeedSequence([seed, iteration, stream, 0xD990]).generate_state(
        2, dtype=np.uint32
    )
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def warmup_cosine_floor(iteration: int, warmup: int, total: int, floor: float) -> float:
    """LR multiplier: linear warm-up, then cosine from 1 to ``floor`` at ``total`` (DPPO's
    ``CosineAnnealingWarmupRestarts`` with one cycle)."""
    if iteration < warmup:
        return (iteration + 1) / (warmup + 1)
    progress = min(1.0, (iteration - warmup) / max(1, total - warmup))
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))


@dataclass
class Rollout:
    """One iteration's episodes, decision-major.

    Attributes:
        obs: key -> (T, N, To, ...) the observation history of each decision.
        cond: (T, N, G) the actor's condition at the decision (frozen-encoder runs reuse it).
        opposition: (T, N, 4).
        chains: (T, N, K' + 1, Tp, Da) the fine-tuned part of each DDIM chain (normalised).
        rewards: (T, N) sum of the executed steps' env rewards.
        valid: (T, N) the decision happened inside its env's episode.
        dones: (T, N) the decision is its episode's last.
        success, os_respected, unstable: (N,) at the episode's end; stages: (N,).
        privileged: (N, P) the critic's privileged input (stage, target object).
        env_steps: env steps taken; seconds: wall time of the rollout.
    """

    obs: dict[str, np.ndarray]
    cond: torch.Tensor
    opposition: torch.Tensor
    chains: torch.Tensor
    rewards: np.ndarray
    valid: np.ndarray
    dones: np.ndarray
    success: np.ndarray
    os_respected: np.ndarray
    unstable: np.ndarray
    stages: np.ndarray
    returns: np.ndarray
    privileged: torch.Tensor
    env_steps: int
    seconds: float


def load_resume_state(out_dir: str | Path) -> dict[str, Any] | None:
    """The DPPO state a run in ``out_dir`` would resume from, or None where it has none yet."""
    path = Path(out_dir) / STATE_FILE
    if not path.exists():
        return None
    state = load_train_state(path)
    if state.get("kind") != "dppo":
        raise CheckpointError(f"{path} is not a DPPO fine-tuning state")
    return state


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


def load_trainable(actor: ModexPolicy, trainable: dict[str, torch.Tensor]) -> None:
    """Copy a fine-tuning state's ``actor_trainable`` tensors into ``actor`` (the rest of the
    actor is the --init file's)."""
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
    if state["init_sha256"] != init_sha256:
        raise CheckpointError(
            f"--init {init} is not the checkpoint this run started from (sha256 "
            f"{state['init_sha256'][:12]}...); use the run's own --init"
        )


def saved_config(state: dict[str, Any], iterations: int | None = None) -> DPPOConfig:
    """The config a fine-tuning state was saved with; ``iterations`` (a resumed run's new
    target) replaces the saved one when given."""
    saved = json.loads(state["dppo_config"])
    if iterations is not None:
        saved["iterations"] = iterations
    return DPPOConfig.from_dict(saved)


def export_policy(run_dir: str | Path, init: str | Path, dst: str | Path) -> Path:
    """Write the policy of the DPPO run in ``run_dir`` (its ``finetune_state.pt``, fine-tuned
    from ``init``) to ``dst`` with this code's metadata, training nothing: for a run whose
    ``policy.safetensors`` was saved before a metadata field existed. The weights are the
    state's, so they equal the run's own policy file's."""
    state = load_resume_state(run_dir)
    if state is None:
        raise FileNotFoundError(f"{Path(run_dir) / STATE_FILE} missing: nothing to export")
    init = Path(init)
    init_sha256 = sha256_file(init)
    check_state_init(state, init, init_sha256)
    cfg = saved_config(state)
    base = load_policy(init)
    actor = finetune_actor(base, init, cfg.ft_denoising_steps)
    load_trainable(actor, state["actor_trainable"])
    meta = dppo_policy_metadata(cfg, int(state["iteration"]), init_sha256, base.point_cloud_cameras)
    save_policy(actor, dst, method="modex", extra_metadata=meta)
    return Path(dst)


class DPPOTrainer:
    """DPPO fine-tuning of a MoDex-BC (or MoDex) checkpoint, exactly resumable.

    Args:
        cfg: the fine-tuning config; on resume the saved one is used except ``iterations``.
        init: the policy checkpoint to fine-tune (a MoDex-BC or MoDex ``.safetensors``).
        out_dir: output folder.
        resume: continue from ``out_dir/finetune_state.pt`` if it exists.
        show_progress: tqdm bar.
        env_kwargs: extra :class:`~seqgrasp_env.env.SeqGraspEnv` arguments (tests; never the
            evaluation bank).
        state: a state already read with :func:`load_resume_state` to continue from (the CLI
            reads it once to check its overrides); implies ``resume``.
    """

    def __init__(
        self,
        cfg: DPPOConfig,
        init: str | Path,
        out_dir: str | Path,
        resume: bool = False,
        show_progress: bool = True,
        env_kwargs: dict[str, Any] | None = None,
        state: dict[str, Any] | None = None,
    ):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.init = Path(init)
        if state is None and resume:
            state = load_resume_state(self.out_dir)
        if state is not None:
            cfg = saved_config(state, iterations=cfg.iterations)
        self.cfg = cfg
        self.show_progress = show_progress
        torch.set_num_threads(cfg.num_threads)
        init_policy = load_policy(self.init)
        # rollouts see the clouds MoDex-BC was trained on, and MoDex keeps that sensor
        self.cameras = init_policy.point_cloud_cameras
        self.actor = self._build_actor(init_policy)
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
        torch.manual_seed(cfg.seed)  # critic initialisation
        pc = self.actor.config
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
        sched = lambda i: warmup_cosine_floor(
            i,
            cfg.lr_warmup_iterations,
            cfg.iterations,  # noqa: E731
            cfg.min_lr_fraction,
        )
        self.actor_sched = torch.optim.lr_scheduler.LambdaLR(self.actor_opt, sched)
        self.critic_sched = torch.optim.lr_scheduler.LambdaLR(self.critic_opt, sched)
        self.scaler = RunningRewardScaler(cfg.n_envs, cfg.gamma)
        self.iteration = 0
        if state is not None:
            self._restore(state)
        self.env = self._make_env(env_kwargs or {})
        self._write_config()

    # ---- construction ---------------------------------------------------------------------

    def _build_actor(self, base: torch.nn.Module) -> ModexPolicy:
        return finetune_actor(base, self.init, self.cfg.ft_denoising_steps)

    def _select_trainable(self) -> list[torch.nn.Parameter]:
        """Freeze all but the fine-tuned U-Net's ``unet_parts`` (all of it by default) and,
        with ``finetune_encoder``, the encoders."""
        a = self.actor
        net = a.unet_ft if a.config.finetuned_steps else a.unet
        modules = [getattr(net, name) for name in self.cfg.unet_parts or UNET_PARTS]
        modules += [a.point_encoder, a.context_encoder] if self.cfg.finetune_encoder else []
        for p in a.parameters():
            p.requires_grad_(False)
        params = [p for m in modules for p in m.parameters()]
        for p in params:
            p.requires_grad_(True)
        return params

    def _make_env(self, env_kwargs: dict[str, Any]):
        from seqgrasp_env.bank import default_eval_bank_path
        from seqgrasp_env.rewards import RewardConfig
        from seqgrasp_env.vector import SeqGraspVectorEnv

        bank = env_kwargs.get("init_state_bank")
        if bank is not None and Path(bank).resolve() == Path(default_eval_bank_path()).resolve():
            raise ValueError(
                "fine-tuning must never start from the evaluation bank "
                f"({default_eval_bank_path()}); it uses the training bank"
            )
        from modex_policies.core.evaluate import sensor_kwargs

        kwargs = {**sensor_kwargs(self.cameras), **env_kwargs}
        if self.cfg.reward_without:
            kwargs["reward_config"] = RewardConfig.without(*self.cfg.reward_without)
        return SeqGraspVectorEnv(
            num_envs=self.cfg.n_envs,
            max_episode_steps=self.cfg.max_episode_steps,
            num_threads=self.cfg.num_threads,
            **kwargs,
        )

    def _write_config(self) -> None:
        text = json.dumps(
            {
                "dppo": self.cfg.to_dict(),
                "policy": self.actor.config.to_dict(),
                "init": str(self.init),
            },
            indent=2,
        )
        (self.out_dir / "config.json").write_text(text + "\n")
        from modex_policies.modex.train import write_provenance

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

    def state_dict(self) -> dict[str, Any]:
        # Only the tensors that change are stored (the frozen part is the --init file, checked
        # by hash on resume): the state of a cpu-profile run stays well under 25 MB.
        trainable = {
            n: p.detach().clone() for n, p in self.actor.named_parameters() if p.requires_grad
        }
        return {
            "kind": "dppo",
            "iteration": self.iteration,
            "dppo_config": self.cfg.to_json(),
            "init_sha256": self.init_sha256,
            "actor_trainable": trainable,
            "critic": self.critic.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "actor_sched": self.actor_sched.state_dict(),
            "critic_sched": self.critic_sched.state_dict(),
            "scaler": self.scaler.state_dict(),
            "rng": capture_rng_state(),
        }

    def _restore(self, state: dict[str, Any]) -> None:
        load_trainable(self.actor, state["actor_trainable"])
        self.critic.load_state_dict(state["critic"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.actor_sched.load_state_dict(state["actor_sched"])
        self.critic_sched.load_state_dict(state["critic_sched"])
        self.scaler.load_state_dict(state["scaler"])
        restore_rng_state(state["rng"])
        self.iteration = int(state["iteration"])
        self._truncate_log(self.iteration)

    def save_checkpoint(self) -> None:
        save_train_state(self.state_dict(), self.out_dir / STATE_FILE)
        save_policy(
            self.actor,
            self.out_dir / POLICY_FILE,
            method="modex",
            extra_metadata=self.policy_metadata(),
        )

    def policy_metadata(self) -> dict[str, str]:
        return dppo_policy_metadata(self.cfg, self.iteration, self.init_sha256, self.cameras)

    # ---- rollout ----------------------------------------------------------------------------

    def _condition(self, obs: dict[str, np.ndarray]) -> Condition:
        return self.actor.encode_condition(self.actor._obs_tensors(obs))

    def rollout(self) -> Rollout:
        """One whole stage episode in each env, sampled with the stochastic fine-tuning chain."""
        cfg, a = self.cfg, self.actor
        to, ta, horizon = a.config.n_obs_steps, a.config.n_action_steps, cfg.max_episode_steps
        n, n_dec = cfg.n_envs, math.ceil(cfg.max_episode_steps / a.config.n_action_steps)
        s0 = a.config.num_inference_steps - cfg.ft_denoising_steps
        specs = episode_specs(cfg, self.iteration)
        t0 = time.perf_counter()
        obs, reset_info = self.env.reset(
            seed=[s.env_seed for s in specs], options={"env_options": [s.options for s in specs]}
        )
        privileged = torch.from_numpy(
            privileged_features(np.array([s.stage for s in specs]), list(reset_info["object"]))
        )
        hist = {k: np.repeat(v[:, None], to, axis=1) for k, v in obs.items()}
        gen = iteration_generator(cfg.seed, self.iteration, 0)
        alive = np.ones(n, bool)
        rewards = np.zeros((n_dec, n))
        valid = np.zeros((n_dec, n), bool)
        dones = np.zeros((n_dec, n), bool)
        success = np.zeros(n, bool)
        os_ok = np.zeros(n, bool)
        unstable = np.zeros(n, bool)
        ep_return = np.zeros(n)
        obs_rec: dict[str, list] = {k: [] for k in hist}
        conds, chains, opps = [], [], []
        steps = 0
        for d in range(n_dec):
            with torch.no_grad():
                cond = self._condition(hist)
                chain = a.sample_chain(
                    cond,
                    gen,
                    eta=cfg.ddim_eta,
                    min_std=cfg.min_sampling_std,
                    noise_clip=cfg.noise_clip,
                    record=True,
                )
            for k, v in hist.items():
                obs_rec[k].append(v.copy())
            conds.append(cond.global_cond)
            opps.append(torch.from_numpy(hist["opposition"][:, -1].copy()))
            chains.append(chain.chunks[:, s0:])
            valid[d] = alive
            # The executed chunk is clipped to the normalised data range; the chain keeps the
            # sampled values, whose log-probability the update scores.
            actions = a.action_normalizer.unnormalize(chain.chunks[:, -1].clamp(-1, 1)).numpy()
            for j in range(ta):
                if steps >= horizon or not alive.any():
                    break
                obs, rew, term, trunc, info = self.env.step(actions[:, j].astype(np.float32))
                steps += 1
                rewards[d] += np.where(alive, rew, 0.0)
                ep_return += np.where(alive, rew, 0.0)
                ended = alive & (term | trunc)
                if ended.any():
                    success[ended] = info["is_success"][ended]
                    os_ok[ended] = info["os_respected"][ended]
                    unstable[ended] = info["sim_unstable"][ended]
                    dones[d, ended] = True
                    alive &= ~ended
                for k, v in obs.items():
                    hist[k] = np.concatenate([hist[k][:, 1:], v[:, None]], axis=1)
            if not alive.any():
                break
        if alive.any():  # cannot happen with the registered horizon; guard the bookkeeping
            raise RuntimeError(
                f"envs {np.flatnonzero(alive).tolist()} did not end within {n_dec} decisions"
            )
        t_used = len(conds)
        return Rollout(
            obs={k: np.stack(v) for k, v in obs_rec.items()},
            cond=torch.stack(conds),
            opposition=torch.stack(opps),
            chains=torch.stack(chains),
            rewards=rewards[:t_used],
            valid=valid[:t_used],
            dones=dones[:t_used],
            success=success,
            os_respected=os_ok,
            unstable=unstable,
            stages=np.array([s.stage for s in specs]),
            returns=ep_return,
            privileged=privileged,
            env_steps=steps * n,
            seconds=time.perf_counter() - t0,
        )

    # ---- update -------------------------------------------------------------------------------

    def _critic_cond(self, ro: Rollout, idx: torch.Tensor) -> torch.Tensor:
        """The critic's observation encoding of flat decisions ``idx`` (T*N order)."""
        if self.cfg.critic_input == "encoding":
            return ro.cond.flatten(0, 1)[idx].detach()
        obs = {
            k: torch.from_numpy(v.reshape(-1, *v.shape[2:])[idx.numpy()]) for k, v in ro.obs.items()
        }
        return self.actor.observation_encoding(
            obs, self.critic.point_encoder, self.critic.context_encoder, use_history=True
        )

    def _values(self, ro: Rollout, idx: torch.Tensor, time_frac: torch.Tensor) -> torch.Tensor:
        n = ro.privileged.shape[0]
        return self.critic(
            self._critic_cond(ro, idx),
            ro.opposition.flatten(0, 1)[idx],
            time_frac[idx],
            ro.privileged[idx % n],
        )

    def _actor_cond(self, ro: Rollout, idx: torch.Tensor) -> torch.Tensor:
        if not self.cfg.finetune_encoder:
            return ro.cond.flatten(0, 1)[idx]
        obs = {k: v.reshape(-1, *v.shape[2:])[idx.numpy()] for k, v in ro.obs.items()}
        return self._condition(obs).global_cond

    def _base_chains(self, ro: Rollout) -> torch.Tensor:
        """Chains the frozen pre-trained policy samples at the rollout's observations:
        (T*N, K' + 1, Tp, Da), the fine-tuned part (the BC regulariser's targets)."""
        cfg, b = self.cfg, self.base_actor
        flat = ro.cond.flatten(0, 1)
        opp = ro.opposition.flatten(0, 1) if b.config.use_os_conditioning else None
        gen = iteration_generator(cfg.seed, self.iteration, 2)
        with torch.no_grad():
            chain = b.sample_chain(
                Condition(flat, opp),
                gen,
                eta=cfg.ddim_eta,
                min_std=cfg.min_sampling_std,
                noise_clip=cfg.noise_clip,
            )
        s0 = b.config.num_inference_steps - cfg.ft_denoising_steps
        return chain.chunks[:, s0:]

    def _new_logprob(
        self, ro: Rollout, dec: torch.Tensor, k: torch.Tensor, chains: torch.Tensor | None = None
    ) -> torch.Tensor:
        """log pi_theta of fine-tuned step k of decision ``dec`` (flat), differentiable; of the
        rollout's chains, or of ``chains`` (T*N, K' + 1, Tp, Da) given."""
        a, cfg = self.actor, self.cfg
        chains = ro.chains.flatten(0, 1) if chains is None else chains
        x_prev, x_next = chains[dec, k], chains[dec, k + 1]
        s0 = a.config.num_inference_steps - cfg.ft_denoising_steps
        t = a.schedule.timesteps[s0 + k]
        opposition = ro.opposition.flatten(0, 1)[dec] if a.config.use_os_conditioning else None
        net = a.denoiser(s0)  # every fine-tuned step runs the same (fine-tuned) U-Net
        out = net(a.augment_chunk(x_prev, opposition), t, self._actor_cond(ro, dec))
        mean, std = ddim_step_gaussian_batched(
            a.schedule, x_prev, out, t, cfg.ddim_eta, a.config.prediction_type
        )
        return step_log_prob(
            x_next, mean, std, cfg.min_logprob_std, a.config.n_action_steps, cfg.logprob_clamp
        )

    def update(self, ro: Rollout) -> dict[str, float]:
        cfg = self.cfg
        t_len, n = ro.rewards.shape
        n_ft = cfg.ft_denoising_steps
        flat_valid = torch.from_numpy(ro.valid.reshape(-1))
        dec_ids = torch.nonzero(flat_valid).squeeze(1)  # valid flat decisions
        time_frac = (
            torch.arange(t_len, dtype=torch.float32)[:, None].expand(t_len, n).reshape(-1)
            * self.actor.config.n_action_steps
            / cfg.max_episode_steps
        )
        all_ids = torch.arange(t_len * n)
        with torch.no_grad():
            values = self._values(ro, all_ids, time_frac).numpy().reshape(t_len, n)
            old_lp = torch.stack(
                [self._new_logprob(ro, all_ids, torch.full_like(all_ids, k)) for k in range(n_ft)],
                dim=1,
            )  # (T*N, K')
        rewards = ro.rewards
        if cfg.reward_scale_running:
            firsts = np.zeros((n, t_len), bool)
            firsts[:, 0] = True
            rewards = self.scaler(np.where(ro.valid, rewards, 0.0).T, firsts).T
        rewards = np.where(ro.valid, rewards, 0.0)
        # Every episode ends inside the iteration (a stage is scored at its last step): nothing
        # is bootstrapped past it; invalid decisions after an early end are masked as done.
        dones = ro.dones | ~ro.valid
        adv, ret = gae_advantages(rewards, values, dones, np.zeros(n), cfg.gamma, cfg.gae_lambda)
        adv_t = torch.from_numpy(adv.reshape(-1)).float()
        ret_t = torch.from_numpy(ret.reshape(-1)).float()
        val_t = torch.from_numpy(values.reshape(-1)).float()
        pairs_dec = dec_ids.repeat_interleave(n_ft)
        pairs_k = torch.arange(n_ft).repeat(dec_ids.numel())
        total = pairs_dec.numel()
        n_batches = max(1, total // cfg.batch_size)
        gen = iteration_generator(cfg.seed, self.iteration, 1)
        update_actor = self.iteration >= cfg.n_critic_warmup_itr
        base_chains = (
            self._base_chains(ro) if (self.base_actor is not None and update_actor) else None
        )
        stats: dict[str, list[float]] = {
            k: []
            for k in (
                "policy_loss",
                "value_loss",
                "approx_kl",
                "clip_fraction",
                "ratio_mean",
                "bc_loss",
            )
        }
        epochs_run = actor_steps = 0
        stop = False
        for _ in range(cfg.update_epochs):
            epochs_run += 1
            perm = torch.randperm(total, generator=gen)
            for b in range(n_batches):
                sel = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
                dec, k = pairs_dec[sel], pairs_k[sel]
                adv_b = adv_t[dec]
                adv_b = (
                    (adv_b - adv_b.mean()) / (adv_b.std() + 1e-8) if adv_b.numel() > 1 else adv_b
                )
                adv_b = adv_b * denoising_discount(k, n_ft, cfg.gamma_denoising)
                clip = clip_coefficient(
                    k, n_ft, cfg.clip_ploss_coef_base, cfg.clip_ploss_coef, cfg.clip_ploss_coef_rate
                )
                pl = ppo_policy_loss(self._new_logprob(ro, dec, k), old_lp[dec, k], adv_b, clip)
                vl = value_loss(
                    self._values(ro, dec, time_frac), ret_t[dec], val_t[dec], cfg.clip_vloss_coef
                )
                loss = pl.loss + cfg.vf_coef * vl
                if base_chains is not None:
                    bc = -self._new_logprob(ro, dec, k, base_chains).mean()
                    loss = loss + cfg.bc_loss_coeff * bc
                    stats["bc_loss"].append(float(bc.detach()))
                if not torch.isfinite(loss):
                    raise FloatingPointError(
                        f"non-finite DPPO loss at iteration {self.iteration} (policy "
                        f"{float(pl.loss)}, value {float(vl)}); the last checkpoint in "
                        f"{self.out_dir} is intact"
                    )
                self.actor_opt.zero_grad(set_to_none=True)
                self.critic_opt.zero_grad(set_to_none=True)
                loss.backward()
                if update_actor:
                    if cfg.max_grad_norm is not None:
                        torch.nn.utils.clip_grad_norm_(self.trainable, cfg.max_grad_norm)
                    self.actor_opt.step()
                    actor_steps += 1
                self.critic_opt.step()
                for key, v in (
                    ("policy_loss", float(pl.loss.detach())),
                    ("value_loss", float(vl.detach())),
                    ("approx_kl", pl.approx_kl),
                    ("clip_fraction", pl.clip_fraction),
                    ("ratio_mean", pl.ratio_mean),
                ):
                    stats[key].append(v)
                if cfg.target_kl is not None and pl.approx_kl > cfg.target_kl:
                    stop = True
                    break
            if stop:
                break
        if update_actor:
            self.actor_sched.step()
        self.critic_sched.step()
        valid = ro.valid.reshape(-1)
        out = {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}
        out["explained_variance"] = explained_variance(
            values.reshape(-1)[valid], ret.reshape(-1)[valid]
        )
        out["epochs_run"] = epochs_run
        # Logged because the count hides in `pairs // batch_size`: at T_a 16 the cpu64 profile's
        # 4096 of 6400 pairs gave one minibatch, 5 actor steps per iteration (docs/modex_dppo.md).
        out["minibatches"] = n_batches
        out["actor_steps"] = actor_steps
        out["actor_updated"] = int(update_actor)
        return out

    # ---- log ------------------------------------------------------------------------------------

    def _truncate_log(self, iteration: int) -> None:
        rewind(self.out_dir / LOG_FILE, LOG_FIELDS, "iteration", iteration)

    def _log(self, row: dict[str, Any], writer) -> None:
        append_row(self.out_dir / LOG_FILE, LOG_FIELDS, row)
        if writer is not None:
            for k, v in row.items():
                if k != "iteration" and isinstance(v, (int, float)) and math.isfinite(v):
                    writer.add_scalar(f"dppo/{k}", v, row["iteration"])
            writer.flush()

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

    # ---- loop -------------------------------------------------------------------------------------

    def run(self, stop_at: int | None = None) -> dict[str, Any]:
        """Iterate until ``cfg.iterations`` (or ``stop_at``, for tests that simulate a kill)."""
        from torch.utils.tensorboard import SummaryWriter

        end = self.cfg.iterations if stop_at is None else min(stop_at, self.cfg.iterations)
        writer = SummaryWriter(str(self.out_dir / "tb"), purge_step=self.iteration)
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
                ro = self.rollout()
                if not np.isfinite(ro.rewards).all():
                    raise FloatingPointError(f"non-finite env reward at iteration {self.iteration}")
                t0 = time.perf_counter()
                upd = self.update(ro)
                env_steps += ro.env_steps
                last = self._row(ro, upd, env_steps, time.perf_counter() - t0, t_start)
                self.iteration += 1
                self._log(last, writer)
                bar.update(1)
                bar.set_postfix(success=f"{last['success']:.2f}", kl=f"{last['approx_kl']:.1e}")
                if (
                    self.iteration % self.cfg.checkpoint_every == 0
                    or self.iteration == self.cfg.iterations
                ):
                    self.save_checkpoint()
                if self.cfg.snapshot_every and self.iteration % self.cfg.snapshot_every == 0:
                    save_policy(
                        self.actor,
                        self.out_dir / f"policy_itr{self.iteration}.safetensors",
                        method="modex",
                        extra_metadata=self.policy_metadata(),
                    )
        finally:
            bar.close()
            writer.close()
        return last

    def _logged_env_steps(self) -> int:
        path = self.out_dir / LOG_FILE
        if not path.exists():
            return 0
        with path.open() as f:
            rows = list(csv.DictReader(f))
        return int(rows[-1]["env_steps"]) if rows else 0

    def close(self) -> None:
        self.env.close()


# ---- command line -------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m modex_policies.finetune",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--init",
        required=True,
        type=Path,
        help="MoDex-BC (or MoDex) policy checkpoint to fine-tune (.safetensors)",
    )
    p.add_argument(
        "--profile",
        default="cpu64",
        choices=sorted(DPPO_PROFILES),
        help="DPPO config profile (default cpu64: the shipped MoDex)",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--iterations", type=int, help="override the profile's iterations")
    p.add_argument("--n-envs", type=int, help="override the profile's n_envs")
    p.add_argument("--seed", type=int, default=0, help="fine-tuning seed (default 0)")
    p.add_argument(
        "--reward-without",
        nargs="*",
        default=[],
        metavar="TERM",
        help="r_base terms to switch off (Table 2: grasp, maintain)",
    )
    p.add_argument(
        "--bc-loss-coeff",
        type=float,
        help="weight of DPPO's BC regulariser (profile default if omitted; 0: off)",
    )
    p.add_argument("--num-threads", type=int, help="torch and physics threads")
    p.add_argument(
        "--batch-size",
        type=int,
        help="override the profile's (decision, denoising step) pairs per minibatch",
    )
    p.add_argument("--update-epochs", type=int, help="override the profile's update epochs")
    p.add_argument("--actor-lr", type=float, help="override the profile's actor learning rate")
    p.add_argument(
        "--unet-parts",
        nargs="+",
        choices=UNET_PARTS,
        metavar="PART",
        help=f"fine-tune only these U-Net parts ({', '.join(UNET_PARTS)}; default all)",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/finetune_state.pt")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--export",
        type=Path,
        metavar="DST",
        help="train nothing: write OUT's fine-tuned policy (from its finetune_state.pt) "
        "to DST with this code's metadata",
    )
    return p


#: Command-line overrides of the profile (flag attribute -> DPPOConfig field).
OVERRIDES = {
    "iterations": "iterations",
    "n_envs": "n_envs",
    "num_threads": "num_threads",
    "bc_loss_coeff": "bc_loss_coeff",
    "batch_size": "batch_size",
    "update_epochs": "update_epochs",
    "actor_lr": "actor_lr",
    "unet_parts": "unet_parts",
}


def config_from_args(args: argparse.Namespace) -> DPPOConfig:
    cfg = get_dppo_profile(args.profile)
    changes: dict[str, Any] = {"seed": args.seed, "reward_without": tuple(args.reward_without)}
    for flag, name in OVERRIDES.items():
        if getattr(args, flag) is not None:
            changes[name] = getattr(args, flag)
    return cfg.replace(**changes)


def check_resume_overrides(args: argparse.Namespace, saved: dict[str, Any]) -> None:
    """A resume continues the saved config (only ``iterations`` may grow): an override given on
    the command line that differs from it is refused rather than silently ignored."""
    diff = {
        name: (saved.get(name), getattr(args, flag))
        for flag, name in OVERRIDES.items()
        if name != "iterations"
        and getattr(args, flag) is not None
        and getattr(args, flag) != saved.get(name)
    }
    if diff:
        raise ValueError(
            "--resume continues the run's saved config; these overrides differ from "
            "it: " + ", ".join(f"{k}: run {a!r}, now {b!r}" for k, (a, b) in diff.items())
        )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.export is not None:
        try:
            print(
                f"policy of {args.out} written to {export_policy(args.out, args.init, args.export)}"
            )
        except (ValueError, FileNotFoundError, CheckpointError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        return 0
    try:
        cfg = config_from_args(args)
        # Read once (~20 MB for the cpu profile): the overrides are checked against it and the
        # trainer restores from the same dict.
        state = load_resume_state(args.out) if args.resume else None
        if state is not None:
            saved = json.loads(state["dppo_config"])
            check_resume_overrides(args, saved)
            if args.iterations is None:
                cfg = cfg.replace(iterations=int(saved["iterations"]))
        trainer = DPPOTrainer(
            cfg, args.init, args.out, show_progress=not args.no_progress, state=state
        )
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        if trainer.iteration >= trainer.cfg.iterations:
            print(
                f"already fine-tuned to iteration {trainer.iteration} (>= {trainer.cfg.iterations})"
            )
            return 0
        last = trainer.run()
    finally:
        trainer.close()
    print(
        f"fine-tuned to iteration {trainer.iteration}: rollout success {last.get('success', float('nan')):.3f}; "
        f"policy in {args.out / POLICY_FILE}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
