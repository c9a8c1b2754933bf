"""Configuration of the SeqDiffuser baseline (grasp diffusion + OMPL planner).

SeqGrasp (Lu et al. 2025, the paper's SeqDiffuser citation) generates a grasp with a diffusion
model conditioned on the object and the hand's current grasp state, then reaches it with a
separate planner. Its exact network and sizes are not in the MoDex paper; this baseline follows
the same split on our data: the DP3-style PointNet (as MoDex, wider output) on the target's and
the held objects' full clouds, a residual MLP denoiser with FiLM conditioning, the DDPM/DDIM
schedule MoDex uses (100 training steps, 10 DDIM steps, squared-cosine betas) with DP3's
sample prediction, DP3's optimiser settings (AdamW 1e-4, warm-up 500, cosine, EMA).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field

from baselines.seqdiffuser.grasps import GRASP_DIM
from modex_policies.core.config_io import ConfigIO
from modex_policies.core.train_config import TrainConfig
from modex_policies.modex.config import MAX_TRAIN_TIMESTEPS
from seqgrasp_env.spaces import HISTORY_DIM, OS_DIM


@dataclass
class SeqDiffuserConfig(ConfigIO):
    """Grasp generator and the test-time pipeline.

    Attributes:
        pointnet_hidden, pointnet_out: PointNet widths (DP3: 64-128-256) and feature size.
        n_points: points per object cloud fed to the encoders (training subsamples, test samples).
        width, n_blocks, step_embed_dim: the denoiser MLP.
        num_train_timesteps, num_inference_steps: DDPM K and DDIM S (MoDex's 100 / 10).
        prediction_type: ``sample`` (DP3's default: the network predicts the clean grasp) or
            ``epsilon``. Measured on the cpu profile (4000 steps): with ``epsilon`` the sampled
            grasps of *training* examples were still 1.4-1.8 cm off their label per axis (label
            std 2-3 cm), i.e. barely conditioned; docs/methods/modex_bc.md records the same gap
            for MoDex on short budgets.
        n_candidates: grasps sampled per trial and ranked by the MuJoCo checks.
        rank_candidates: ``True``: the MuJoCo checks refuse and rank the candidates (ours);
            ``False``: the first sampled grasp goes to the planner unchecked (IK only: the
            planner needs a goal), a labelled variant one step toward the paper's generator
            + planner, which names no such checks. A test-time field (``EvalConfig.test_time``).
        max_plan_attempts: best-ranked candidates tried with RRTConnect before giving up.
        transit_steps: control steps of the planned arm path to the pre-grasp (the expert's
            pre-grasp phase: 25).
        target_depth: penetration into the target (m) allowed for the open hand at the grasp,
            and ``held_target_depth`` for the objects it holds: 3 cm and 4.5 cm, just above
            the deepest of the expert's own grasps over 88 training-side calibration starts
            (hand 2.7 cm, p95 1.5 cm; held objects 4.3 cm, they press on the target; the study
            ``git show 16a51ba:benchmarks/seqdiffuser_planner_check.py``, ``--calibrate``), so
            no grasp the expert would make is refused.
        cloud_points: points sampled per object surface (``seqgrasp_env.full_cloud``, seed 0):
            the grasp labels are relative to the centroid of these, training stores them, and
            the encoders see a random ``n_points`` subset (at test time drawn by the trial's
            generator), so training and test share the reference point exactly.
    """

    pointnet_hidden: tuple[int, ...] = (64, 128, 256)
    pointnet_out: int = 128
    n_points: int = 128
    width: int = 512
    n_blocks: int = 3
    step_embed_dim: int = 64
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    # The dataclass default is MoDex's epsilon, so a config saved before this field existed
    # (the first, epsilon-trained run) still loads as what it was trained with; the profiles
    # below set "sample".
    prediction_type: str = "epsilon"
    n_candidates: int = 32
    rank_candidates: bool = True
    max_plan_attempts: int = 3
    transit_steps: int = 25
    target_depth: float = 0.03
    held_target_depth: float = 0.045
    cloud_points: int = 1024
    grasp_dim: int = GRASP_DIM
    os_dim: int = OS_DIM
    history_dim: int = HISTORY_DIM

    def __post_init__(self) -> None:
        self.pointnet_hidden = tuple(int(v) for v in self.pointnet_hidden)
        if self.n_points > self.cloud_points:
            raise ValueError(
                f"SeqDiffuserConfig.n_points ({self.n_points}) must be <= "
                f"cloud_points ({self.cloud_points})"
            )
        for name in (
            "pointnet_out",
            "n_points",
            "width",
            "n_blocks",
            "step_embed_dim",
            "num_inference_steps",
            "n_candidates",
            "max_plan_attempts",
            "transit_steps",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(
                    f"SeqDiffuserConfig.{name} must be >= 1, got {getattr(self, name)}"
                )
        if self.prediction_type not in ("epsilon", "sample"):
            raise ValueError(
                f"SeqDiffuserConfig.prediction_type must be 'epsilon' or 'sample', "
                f"got {self.prediction_type!r}"
            )
        if self.num_train_timesteps > MAX_TRAIN_TIMESTEPS:
            raise ValueError(
                f"SeqDiffuserConfig.num_train_timesteps must be <= {MAX_TRAIN_TIMESTEPS}, "
                f"got {self.num_train_timesteps}"
            )
        if self.num_train_timesteps % self.num_inference_steps:
            raise ValueError("num_train_timesteps must be a multiple of num_inference_steps")

    @property
    def cond_dim(self) -> int:
        return 2 * self.pointnet_out + self.os_dim + self.history_dim


@dataclass(frozen=True)
class Profile:
    policy: SeqDiffuserConfig
    train: TrainConfig = field(default_factory=TrainConfig)


#: DP3's loop (AdamW 1e-4, betas 0.95/0.999, warm-up 500, cosine, EMA) on the grasp set.
DP3_TRAIN = TrainConfig(steps=4000, batch_size=128, checkpoint_every=500, log_every=50)

PROFILES: dict[str, Profile] = {
    "paper": Profile(
        SeqDiffuserConfig(prediction_type="sample"), dataclasses.replace(DP3_TRAIN, steps=30000)
    ),
    "cpu": Profile(SeqDiffuserConfig(prediction_type="sample"), DP3_TRAIN),
    "test": Profile(
        SeqDiffuserConfig(
            prediction_type="sample",
            pointnet_hidden=(16,),
            pointnet_out=16,
            n_points=32,
            cloud_points=64,
            width=32,
            n_blocks=1,
            step_embed_dim=8,
            num_train_timesteps=10,
            num_inference_steps=2,
            n_candidates=4,
        ),
        dataclasses.replace(
            DP3_TRAIN,
            steps=20,
            batch_size=8,
            lr=1e-3,
            warmup_steps=2,
            checkpoint_every=10,
            log_every=5,
            num_threads=1,
        ),
    ),
}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ValueError(f"unknown SeqDiffuser profile {name!r}; valid: {sorted(PROFILES)}")
    return copy.deepcopy(PROFILES[name])
