"""DPPO's rollout: one whole stage episode in each env of the native vector env, sampled with
the stochastic fine-tuning chain (a mixin of
:class:`~modex_policies.modex.dppo_trainer.DPPOTrainer`).

Every env starts at a stage, OS and (stages 2/3) training-bank history drawn by
:func:`~modex_policies.modex.dppo.episode_specs`; the actor samples a stochastic DDIM chain per
decision (eta, std floor, noise clamp of :class:`~modex_policies.modex.dppo.DPPOConfig`) and
executes the first Ta actions, the decision's reward being the sum over them. The chain noise is
a pure function of (seed, iteration) (:func:`iteration_generator`).

Shape glossary: as :mod:`modex_policies.modex.dppo` (N envs, T decisions, K' fine-tuned steps,
To observation steps, Tp / Ta predicted / executed actions, Da = 22, G condition, P privileged).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from modex_policies.modex.dppo import episode_specs, privileged_features
from modex_policies.modex.policy import Condition


def iteration_generator(seed: int, iteration: int, stream: int) -> torch.Generator:
    """Generator of one iteration's chain noise (stream 0) or minibatch order (stream 1)."""
    state = np.random.SeedSequence([seed, iteration, stream, 0xD990]).generate_state(
        2, dtype=np.uint32
    )
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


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


@dataclass
class _Tally:
    """What a rollout accumulates per env (N) and per decision (T, N) while it steps."""

    n: int
    n_dec: int
    steps: int = 0
    alive: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n, n_dec = self.n, self.n_dec
        self.alive = np.ones(n, bool)
        self.rewards = np.zeros((n_dec, n))
        self.valid = np.zeros((n_dec, n), bool)
        self.dones = np.zeros((n_dec, n), bool)
        self.success = np.zeros(n, bool)
        self.os_ok = np.zeros(n, bool)
        self.unstable = np.zeros(n, bool)
        self.ep_return = np.zeros(n)

    def record_step(self, d: int, rew, term, trunc, info: dict[str, Any]) -> None:
        """Add one env step of decision ``d``; the envs whose episode ended stop counting."""
        alive = self.alive
        self.rewards[d] += np.where(alive, rew, 0.0)
        self.ep_return += np.where(alive, rew, 0.0)
        ended = alive & (term | trunc)
        if ended.any():
            self.success[ended] = info["is_success"][ended]
            self.os_ok[ended] = info["os_respected"][ended]
            self.unstable[ended] = info["sim_unstable"][ended]
            self.dones[d, ended] = True
            alive &= ~ended


class RolloutMixin:
    """The rollout half of the DPPO trainer (``self.actor``, ``self.env``, ``self.cfg``)."""

    def _condition(self, obs: dict[str, np.ndarray]) -> Condition:
        return self.actor.encode_condition(self.actor._obs_tensors(obs))

    def _sample_decision(self, hist: dict[str, np.ndarray], gen: torch.Generator):
        cfg = self.cfg
        with torch.no_grad():
            cond = self._condition(hist)
            chain = self.actor.sample_chain(
                cond,
                gen,
                eta=cfg.ddim_eta,
                min_std=cfg.min_sampling_std,
                noise_clip=cfg.noise_clip,
                record=True,
            )
        return cond, chain

    def _execute(self, actions: np.ndarray, d: int, hist: dict, tally: _Tally) -> None:
        """Step the envs through decision ``d``'s executed chunk (at most Ta steps, within the
        horizon, while an env is alive), shifting the observation history ``hist`` in place."""
        for j in range(self.actor.config.n_action_steps):
            if tally.steps >= self.cfg.max_episode_steps or not tally.alive.any():
                break
            obs, rew, term, trunc, info = self.env.step(actions[:, j].astype(np.float32))
            tally.steps += 1
            tally.record_step(d, rew, term, trunc, info)
            for k, v in obs.items():
                hist[k] = np.concatenate([hist[k][:, 1:], v[:, None]], axis=1)

    def rollout(self) -> Rollout:
        """One whole stage episode in each env, sampled with the stochastic fine-tuning chain."""
        cfg, a = self.cfg, self.actor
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
        hist = {k: np.repeat(v[:, None], a.config.n_obs_steps, axis=1) for k, v in obs.items()}
        gen = iteration_generator(cfg.seed, self.iteration, 0)
        tally = _Tally(n, n_dec)
        obs_rec: dict[str, list] = {k: [] for k in hist}
        conds, chains, opps = [], [], []
        for d in range(n_dec):
            cond, chain = self._sample_decision(hist, gen)
            for k, v in hist.items():
                obs_rec[k].append(v.copy())
            conds.append(cond.global_cond)
            opps.append(torch.from_numpy(hist["opposition"][:, -1].copy()))
            chains.append(chain.chunks[:, s0:])
            tally.valid[d] = tally.alive
            # The executed chunk is clipped to the normalised data range; the chain keeps the
            # sampled values, whose log-probability the update scores.
            actions = a.action_normalizer.unnormalize(chain.chunks[:, -1].clamp(-1, 1)).numpy()
            self._execute(actions, d, hist, tally)
            if not tally.alive.any():
                break
        if tally.alive.any():  # cannot happen with the registered horizon; guard the bookkeeping
            raise RuntimeError(
                f"envs {np.flatnonzero(tally.alive).tolist()} did not end within {n_dec} decisions"
            )
        t_used = len(conds)
        return Rollout(
            obs={k: np.stack(v) for k, v in obs_rec.items()},
            cond=torch.stack(conds),
            opposition=torch.stack(opps),
            chains=torch.stack(chains),
            rewards=tally.rewards[:t_used],
            valid=tally.valid[:t_used],
            dones=tally.dones[:t_used],
            success=tally.success,
            os_respected=tally.os_ok,
            unstable=tally.unstable,
            stages=np.array([s.stage for s in specs]),
            returns=tally.ep_return,
            privileged=privileged,
            env_steps=tally.steps * n,
            seconds=time.perf_counter() - t0,
        )
