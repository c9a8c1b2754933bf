"""SeqDiffuser: grasp diffusion on privileged full clouds, MuJoCo ranking, RRTConnect, scripted
closure (SeqGrasp, Lu et al. 2025, as the MoDex paper's SeqDiffuser baseline).

Per trial, at its first step:

1. read the target's and the held objects' full clouds from the simulator
   (:meth:`seqgrasp_env.env.SeqGraspEnv.full_object_clouds`, privileged: the policy observation
   has only the partial cloud), centred on the target's centroid;
2. sample ``n_candidates`` grasps (:mod:`baselines.seqdiffuser.grasps`) from the conditional
   diffusion model (DDIM, a generator seeded by the trial's env seed);
3. rank them with MuJoCo: IK must reach the pre-grasp and the grasp pose, the open hand must not
   penetrate the table at the pre-grasp, nor grossly at the grasp, nor the target beyond
   ``target_depth``; among those, more OS fingers touching the target with the closure posture
   ranks higher, then less table contact at the grasp, then sample order (the labelled variant
   ``rank_candidates=False`` skips this step: the first sample, IK only);
4. plan RRTConnect from the current arm configuration to the pre-grasp one (held objects moving
   with the hand, :class:`~baselines.seqdiffuser.planner.PlanningScene`) for the best
   ``max_plan_attempts`` candidates;
5. play the path's forward-kinematics hand poses through the env's Cartesian action
   (``transit_steps`` control steps), then the expert executor's approach, closure, lift and hold.

``trial_note`` says how a trial ended before execution: ``""`` (a path was planned),
``no_feasible_grasp: ...`` (every candidate failed the checks: a grasp failure) or
``planner_failure: ...`` (feasible grasps, no path: the decoupled planner's failure, which the
paper blames); the evaluation writes it to ``episodes.csv``.

Shape glossary:
    B   batch of training grasps;  N  candidates at test time
    n   points per object cloud;   2n the packed held-object cloud
    G   grasp dimensions (47);     C  condition features (2 * pointnet_out + 4 + 8)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from baselines.seqdiffuser.config import SeqDiffuserConfig
from baselines.seqdiffuser.grasps import (
    Grasp,
    GraspSet,
    decode_grasp,
    grasp_condition,
    subsample_condition,
)
from baselines.seqdiffuser.planner import PlannerConfig, PlanningScene
from modex_policies.core.interface import EnvPlannedPolicy
from modex_policies.core.normalizer import MinMaxNormalizer
from modex_policies.modex.networks import PointNetEncoder
from modex_policies.modex.networks.unet import SinusoidalStepEmbedding
from modex_policies.modex.scheduler import DiffusionSchedule, sample_from_step
from seqgrasp_env.expert import ExecutorConfig, scripted_actions
from seqgrasp_env.kinematics import quat_to_axis_angle
from seqgrasp_env.opposition import FINGER_JOINTS, FINGERS, busy_fingers, os_fingers, os_name


class FiLMResBlock(nn.Module):
    """``h + MLP(LN(h) * (1 + scale) + shift)`` with (scale, shift) from the condition."""

    def __init__(self, width: int, cond_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.film = nn.Linear(cond_dim, 2 * width)
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.Mish(), nn.Linear(width, width))

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(cond).chunk(2, dim=-1)
        return h + self.mlp(self.norm(h) * (1 + scale) + shift)


class GraspDenoiser(nn.Module):
    """The denoiser (x0 or epsilon, ``prediction_type``): (B, G), (B,), (B, C) -> (B, G)."""

    def __init__(self, config: SeqDiffuserConfig):
        super().__init__()
        e = config.step_embed_dim
        self.step_embed = nn.Sequential(
            SinusoidalStepEmbedding(e), nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e)
        )
        cond_dim = config.cond_dim + e
        self.inp = nn.Linear(config.grasp_dim, config.width)
        self.blocks = nn.ModuleList(
            FiLMResBlock(config.width, cond_dim) for _ in range(config.n_blocks)
        )
        self.out = nn.Sequential(
            nn.LayerNorm(config.width), nn.Mish(), nn.Linear(config.width, config.grasp_dim)
        )

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = torch.cat([cond, self.step_embed(t)], dim=-1)
        h = self.inp(x)
        for block in self.blocks:
            h = block(h, c)
        return self.out(h)


class SeqDiffuserPolicy(nn.Module, EnvPlannedPolicy):
    """The SeqDiffuser baseline behind the zoo interface (one env at a time, privileged).

    Args:
        config: :class:`~baselines.seqdiffuser.config.SeqDiffuserConfig`.
    """

    config_class = SeqDiffuserConfig
    #: Config fields that change no tensor: a loaded file may be evaluated with other values
    #: (``EvalConfig.test_time``), e.g. the first sampled grasp without the MuJoCo ranking.
    TEST_TIME_FIELDS = ("rank_candidates", "n_candidates", "max_plan_attempts")

    def __init__(self, config: SeqDiffuserConfig):
        nn.Module.__init__(self)
        self.config = config
        self.target_encoder = PointNetEncoder(config.pointnet_hidden, config.pointnet_out)
        self.held_encoder = PointNetEncoder(config.pointnet_hidden, config.pointnet_out)
        self.denoiser = GraspDenoiser(config)
        self.grasp_normalizer = MinMaxNormalizer(config.grasp_dim)
        self.schedule = DiffusionSchedule(config.num_train_timesteps, config.num_inference_steps)
        self.planner_config = PlannerConfig(waypoints=config.transit_steps + 1)
        self.executor = dataclasses.replace(ExecutorConfig(), pregrasp_steps=1)
        EnvPlannedPolicy.__init__(self)
        self.trial_note = ""

    # ---- training (BCTrainer's hooks) ---------------------------------------------------------
    def training_windows(self, grasps: dict) -> GraspSet:
        return GraspSet(grasps, self.config.n_points)

    def fit_normalizer(self, grasps: dict) -> None:
        self.grasp_normalizer.fit(grasps["grasp"])

    def condition(
        self,
        target_cloud: torch.Tensor,
        held_cloud: torch.Tensor,
        opposition: torch.Tensor,
        history: torch.Tensor,
    ) -> torch.Tensor:
        """(B, n, 3), (B, 2n, 3), (B, 4), (B, 8) -> (B, C)."""
        return torch.cat(
            [self.target_encoder(target_cloud), self.held_encoder(held_cloud), opposition, history],
            dim=-1,
        )

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None):
        """DDPM MSE on the normalised grasp: against the clean grasp (``sample``) or the
        noise (``epsilon``)."""
        if not bool(self.grasp_normalizer.fitted):
            raise RuntimeError("fit_normalizer() before training")
        t = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in batch.items()}
        x0 = self.grasp_normalizer.normalize(t["grasp"])
        cond = self.condition(t["target_cloud"], t["held_cloud"], t["opposition"], t["history"])
        noise = torch.randn(x0.shape, generator=generator)
        steps = torch.randint(
            0, self.config.num_train_timesteps, (x0.shape[0],), generator=generator
        )
        pred = self.denoiser(self.schedule.add_noise(x0, noise, steps), steps, cond)
        target = x0 if self.config.prediction_type == "sample" else noise
        loss = torch.nn.functional.mse_loss(pred, target)
        return loss, {"loss": float(loss.detach())}

    @torch.no_grad()
    def sample_grasps(
        self, cond_inputs: dict, n: int, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """(n, G) grasps (relative to the target centroid) for one scene's condition inputs
        (:func:`~baselines.seqdiffuser.grasps.grasp_condition`), DDIM with eta 0."""
        if not bool(self.grasp_normalizer.fitted):
            raise RuntimeError(
                "SeqDiffuser's grasp normaliser is not fitted: train or load a checkpoint first"
            )
        f = lambda k: torch.as_tensor(cond_inputs[k], dtype=torch.float32)[None].expand(  # noqa: E731
            n, *np.shape(cond_inputs[k])
        )
        cond = self.condition(f("target_cloud"), f("held_cloud"), f("opposition"), f("history"))
        x = torch.randn((n, self.config.grasp_dim), generator=generator)
        for t in self.schedule.timesteps.tolist():
            eps = self.denoiser(x, torch.full((n,), t, dtype=torch.int64), cond)  # or x0
            x = sample_from_step(
                self.schedule.ddim_step_gaussian(
                    x, eps, t, eta=0.0, prediction_type=self.config.prediction_type
                )
            )
        return self.grasp_normalizer.unnormalize(x).numpy().astype(np.float64)

    # ---- acting (EnvPlannedPolicy: bind, one-env checks, plan once, play) -----------------------
    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        super().reset(env_ids)
        self.trial_note = ""

    def _trial_generator(self) -> torch.Generator:
        seed = getattr(self._env.unwrapped, "np_random_seed", None)
        seed = 0 if seed is None or int(seed) < 0 else int(seed)
        return torch.Generator().manual_seed(seed % 2**63)

    def plan_trial(self, obs_batch) -> list[np.ndarray]:
        base = self._env.unwrapped
        hold = [base.task.ep.start_action.copy()]
        cfg = self.config
        # The training labels' reference: the centroid of cloud_points surface samples; the
        # encoders then see a random n_points subset, as in training.
        clouds = base.full_object_clouds(n_points=cfg.cloud_points)
        opposition = np.asarray(obs_batch["opposition"][0], dtype=np.float32)
        cond = grasp_condition(clouds, opposition, np.asarray(obs_batch["history"][0]))
        gen = self._trial_generator()
        rng = np.random.default_rng(int(gen.initial_seed()))
        cond = subsample_condition(cond, cfg.n_points, cfg.cloud_points, rng)
        grasps = [
            self.keep_held_fingers(
                decode_grasp(g, cond["centroid"]), hold[0][6:], base.task.ep.history
            )
            for g in self.sample_grasps(cond, cfg.n_candidates, gen)
        ]
        scene = PlanningScene(self._env, self.planner_config)
        os_ = os_name(opposition)
        if cfg.rank_candidates:
            ranked, counts = self.rank_candidates(scene, grasps, os_)
        else:
            ranked, counts = self.first_candidate(scene, grasps)
        if not ranked:
            self.trial_note = "no_feasible_grasp: " + ", ".join(
                f"{k} {v}" for k, v in counts.items() if v
            )
            return hold
        reasons = []
        for _, i, q_pre in ranked[: cfg.max_plan_attempts]:
            g = grasps[i]
            path, why = scene.plan(scene.start_arm, q_pre, g.open_q)
            if path is not None:
                return self._actions_for(scene, g, os_, path)
            reasons.append(why)
        self.trial_note = f"planner_failure: {'; '.join(sorted(set(reasons)))}"
        return hold

    @staticmethod
    def keep_held_fingers(g: Grasp, hand_targets: np.ndarray, history) -> Grasp:
        """The fingers that hold earlier objects keep their current joint targets through the
        whole grasp: the generator proposes the new grasp, it may not loosen an old one."""
        idx = [j for f in busy_fingers(history) for j in FINGER_JOINTS[f]]
        g.open_q[idx] = hand_targets[idx]
        g.close_q[idx] = hand_targets[idx]
        return g

    @staticmethod
    def first_candidate(scene: PlanningScene, grasps):
        """The ``rank_candidates=False`` variant: the first sample alone, as (score, index,
        pre-grasp arm q), with no collision check; only IK, which the planner's goal needs."""
        g = grasps[0]
        q_pre = scene.ik(g.pre_pos, g.hand_quat)
        if q_pre is None:
            return [], {"unreachable": 1}
        return [(0, 0, q_pre)], {}

    def rank_candidates(self, scene: PlanningScene, grasps, opposition: str):
        """Feasible candidates as (score, index, pre-grasp arm q), best first, and a count of
        why the others were refused."""
        part = scene.physics.geom_hand_part
        os_parts = {FINGERS.index(f) for f in os_fingers(opposition)}
        counts = {"unreachable": 0, "pre-grasp in collision": 0, "grasp in collision": 0}
        ranked = []
        for i, g in enumerate(grasps):
            q_pre = scene.ik(g.pre_pos, g.hand_quat)
            q_at = None if q_pre is None else scene.ik(g.hand_pos, g.hand_quat, q_pre)
            if q_at is None:
                counts["unreachable"] += 1
                continue
            if scene.in_collision(q_pre, g.open_q):
                counts["pre-grasp in collision"] += 1
                continue
            if scene.in_collision(
                q_at,
                g.open_q,
                target_depth=self.config.target_depth,
                table_depth=scene.config.grasp_table_depth,
                held_target_depth=self.config.held_target_depth,
            ):
                counts["grasp in collision"] += 1
                continue
            touching = {
                int(part[geom])
                for geom, obst, _ in scene.penetrations(q_at, g.close_q)
                if obst == scene.target_geom
            }
            table = max(
                [
                    d
                    for _, obst, d in scene.penetrations(q_at, g.open_q)
                    if obst != scene.target_geom
                ]
                + [0.0]
            )
            ranked.append((len(touching & os_parts), table, i, q_pre))
        # More OS fingers on the target first, then less table contact, then sample order.
        ranked.sort(key=lambda r: (-r[0], r[1], r[2]))
        return [(score, i, q) for score, _, i, q in ranked], counts

    def _actions_for(
        self, scene: PlanningScene, g, opposition: str, path: np.ndarray
    ) -> list[np.ndarray]:
        """Transit along the path's FK hand poses (hand opening on the way), then the
        executor's approach, closure, lift and hold from the pre-grasp."""
        # The hand starts from its current joint *targets* (what holds the earlier objects),
        # not from the measured joints, so the held fingers' commands never jump.
        start_hand = self._env.unwrapped.task.ep.start_action[6:].copy()
        steps = len(path) - 1
        acts = []
        for k, q in enumerate(path[1:], start=1):
            pos, quat = scene.hand_pose(q)
            hand = start_hand + (k / steps) * (g.open_q - start_hand)
            acts.append(np.concatenate([pos, quat_to_axis_angle(quat), hand]))
        acts += scripted_actions(g.plan(opposition), acts[-1], self.executor)
        return acts
