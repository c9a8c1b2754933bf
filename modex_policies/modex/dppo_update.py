"""DPPO's update: GAE on the env MDP, then ``update_epochs`` passes of the PPO clipped objective
over minibatches of (decision, fine-tuned denoising step) pairs, with the denoising-discounted
advantage, the clip schedule over denoising steps, value loss, DPPO's optional BC regulariser
and the target-KL stop (a mixin of :class:`~modex_policies.modex.dppo_trainer.DPPOTrainer`).

The minibatch order is a pure function of (seed, iteration)
(:func:`~modex_policies.modex.dppo_rollout.iteration_generator`, stream 1).

Shape glossary: as :mod:`modex_policies.modex.dppo` (N envs, T decisions, K' fine-tuned steps,
Tp predicted actions, Da = 22, B minibatch pairs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from modex_policies.modex.dppo import (
    clip_coefficient,
    denoising_discount,
    explained_variance,
    gae_advantages,
    ppo_policy_loss,
    step_log_prob,
    value_loss,
)
from modex_policies.modex.dppo_rollout import Rollout, iteration_generator
from modex_policies.modex.policy import Condition
from modex_policies.modex.scheduler import ddim_step_gaussian_batched

#: The per-minibatch statistics an update averages into its log row.
UPDATE_STATS = ("policy_loss", "value_loss", "approx_kl", "clip_fraction", "ratio_mean", "bc_loss")


@dataclass
class _Targets:
    """What an update's minibatches read, fixed before the first one: flat (T*N) decision
    tensors and the (decision, k) pairs."""

    time_frac: torch.Tensor  # (T*N,) decision time as a fraction of the horizon
    old_lp: torch.Tensor  # (T*N, K') log-probabilities of the rollout's chains
    adv: torch.Tensor  # (T*N,) GAE advantages
    ret: torch.Tensor  # (T*N,) returns
    val: torch.Tensor  # (T*N,) values at the rollout
    pairs_dec: torch.Tensor  # (pairs,) decision of each pair
    pairs_k: torch.Tensor  # (pairs,) fine-tuned step of each pair
    values: np.ndarray  # (T, N)
    returns: np.ndarray  # (T, N)


class UpdateMixin:
    """The update half of the DPPO trainer (``self.actor``, ``self.critic``, optimisers)."""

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

    def _targets(self, ro: Rollout) -> _Targets:
        """Values and log-probabilities at the rollout, the scaled rewards' GAE, the pairs."""
        cfg = self.cfg
        t_len, n = ro.rewards.shape
        n_ft = cfg.ft_denoising_steps
        dec_ids = torch.nonzero(torch.from_numpy(ro.valid.reshape(-1))).squeeze(1)  # valid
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
        return _Targets(
            time_frac=time_frac,
            old_lp=old_lp,
            adv=torch.from_numpy(adv.reshape(-1)).float(),
            ret=torch.from_numpy(ret.reshape(-1)).float(),
            val=torch.from_numpy(values.reshape(-1)).float(),
            pairs_dec=dec_ids.repeat_interleave(n_ft),
            pairs_k=torch.arange(n_ft).repeat(dec_ids.numel()),
            values=values,
            returns=ret,
        )

    def _minibatch(self, ro, tg: _Targets, sel, base_chains, update_actor, stats) -> float:
        """One optimiser step on the pairs ``sel``; returns its approximate KL."""
        cfg, n_ft = self.cfg, self.cfg.ft_denoising_steps
        dec, k = tg.pairs_dec[sel], tg.pairs_k[sel]
        adv_b = tg.adv[dec]
        adv_b = (adv_b - adv_b.mean()) / (adv_b.std() + 1e-8) if adv_b.numel() > 1 else adv_b
        adv_b = adv_b * denoising_discount(k, n_ft, cfg.gamma_denoising)
        clip = clip_coefficient(
            k, n_ft, cfg.clip_ploss_coef_base, cfg.clip_ploss_coef, cfg.clip_ploss_coef_rate
        )
        pl = ppo_policy_loss(self._new_logprob(ro, dec, k), tg.old_lp[dec, k], adv_b, clip)
        vl = value_loss(
            self._values(ro, dec, tg.time_frac), tg.ret[dec], tg.val[dec], cfg.clip_vloss_coef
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
        self.critic_opt.step()
        for key, v in (
            ("policy_loss", float(pl.loss.detach())),
            ("value_loss", float(vl.detach())),
            ("approx_kl", pl.approx_kl),
            ("clip_fraction", pl.clip_fraction),
            ("ratio_mean", pl.ratio_mean),
        ):
            stats[key].append(v)
        return pl.approx_kl

    def update(self, ro: Rollout) -> dict[str, float]:
        cfg = self.cfg
        tg = self._targets(ro)
        total = tg.pairs_dec.numel()
        n_batches = max(1, total // cfg.batch_size)
        gen = iteration_generator(cfg.seed, self.iteration, 1)
        update_actor = self.iteration >= cfg.n_critic_warmup_itr
        base_chains = (
            self._base_chains(ro) if (self.base_actor is not None and update_actor) else None
        )
        stats: dict[str, list[float]] = {k: [] for k in UPDATE_STATS}
        epochs_run = actor_steps = 0
        stop = False
        for _ in range(cfg.update_epochs):
            epochs_run += 1
            perm = torch.randperm(total, generator=gen)
            for b in range(n_batches):
                sel = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
                kl = self._minibatch(ro, tg, sel, base_chains, update_actor, stats)
                actor_steps += int(update_actor)
                if cfg.target_kl is not None and kl > cfg.target_kl:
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
            tg.values.reshape(-1)[valid], tg.returns.reshape(-1)[valid]
        )
        out["epochs_run"] = epochs_run
        # Logged because the count hides in `pairs // batch_size`: at T_a 16 the cpu64 profile's
        # 4096 of 6400 pairs gave one minibatch, 5 actor steps per iteration
        # (docs/methods/modex.md).
        out["minibatches"] = n_batches
        out["actor_steps"] = actor_steps
        out["actor_updated"] = int(update_actor)
        return out
