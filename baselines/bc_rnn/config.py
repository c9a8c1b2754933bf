"""Configuration of the BC-RNN baseline.

Defaults are robomimic's published BC-RNN values (ARISE-Initiative/robomimic
``robomimic/config/bc_config.py`` and ``scripts/generate_paper_configs.py``, v0.3): LSTM with
2 layers of 400 units (low-dim; 1000 for images), sequence length 10 (``rnn.horizon`` and
``train.seq_length``), GMM head with 5 modes, min std 1e-4, softplus std activation,
low-noise evaluation, Adam lr 1e-4 without decay, batch 100, no EMA.

The action head follows robomimic's setting for the kind of data: a GMM for human demonstrations
(``ph``/``mh``), a deterministic tanh head with an L2 loss for machine-generated data (``mg``:
``modify_bc_rnn_config_for_dataset`` sets ``gmm.enabled = False``). The LSTM size follows the
observation: 400 units for low-dim observations, 1000 for any other (``if hdf5_type not in
["low_dim", ...]: config.algo.rnn.hidden_dim = 1000``, for machine-generated data too). SeqGrasp's
demonstrations come from a scripted expert and its observation is a point cloud, not low-dim, so
the ``cpu`` and ``paper`` profiles use the deterministic head and 1000 units (the dataclass default
stays 400, what files trained before this choice hold). The GMM head is kept (``head="gmm"``, the
dataclass default, so checkpoints trained with it load as such): trained at this project's wall
budget it fit the 16 near-constant finger dimensions with tiny stds, whose 1/sigma^2 gradients
drown the arm dimensions in the shared LSTM; the arm-pose error stayed at 6-9 cm even on 4 training
episodes, and the policy reached 0 % (docs/methods/bc_rnn.md).

robomimic's own model code is not used: robomimic 0.3.0 requires ``torchvision`` (whose PyPI
wheels pin a CUDA torch build, which this project cannot install) and ``egl_probe`` (a CMake-built
native package). This module follows its defaults instead.

The point cloud goes through the same DP3-style PointNet MoDex uses (cpu-profile widths),
trained jointly, and is concatenated with qpos (min-max normalised), f_i and h_{i-1}: the
observations MoDex gets.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field

from modex_policies.core.config_io import ConfigIO
from modex_policies.core.train_config import TrainConfig
from seqgrasp_env.spaces import ACTION_DIM, HISTORY_DIM, OS_DIM, QPOS_DIM

#: Action heads of robomimic's BC-RNN (``algo.gmm.enabled`` True / False).
HEADS = ("gmm", "deterministic")
#: Rollouts: ``reset`` is robomimic's (the hidden state carried step to step and zeroed every
#: ``seq_len`` steps, ``rnn_horizon``); ``window`` re-runs the LSTM from a zero state over the
#: env's last ``seq_len`` steps at every step (fewer at an episode's start: training windows
#: start at any step and pad only at the end), so every action comes from a context like a
#: training window's. The zeroing of ``reset`` puts a 4-9 cm jump into the commanded pose every
#: 10 steps (docs/methods/bc_rnn.md); ``window`` is a labelled variant, not the baseline.
ROLLOUTS = ("reset", "window")


@dataclass
class BCRNNConfig(ConfigIO):
    """BC-RNN policy (robomimic defaults, see the module docstring).

    Attributes:
        seq_len: training sequence length and the rollout's hidden-state reset period
            (robomimic ``rnn.horizon`` = ``train.seq_length`` = 10).
        rnn_hidden, rnn_layers: LSTM size (400, 2).
        head: ``"gmm"`` (robomimic ph/mh: a Gaussian mixture, NLL loss) or ``"deterministic"``
            (robomimic mg: tanh-squashed action, L2 loss).
        gmm_modes: mixture components (5; GMM head only).
        gmm_min_std: added to the softplus std (1e-4).
        low_noise_eval: at evaluation every component's std is 1e-4, so a sample is the mean
            of a mode drawn by the mixture weights (robomimic ``low_noise_eval``).
        rollout: ``"reset"`` (robomimic) or ``"window"`` (:data:`ROLLOUTS`); a test-time
            field, settable on a trained file (``EvalConfig.test_time``).
        pointnet_hidden, pointnet_out: the DP3 point encoder (MoDex cpu widths).
        n_points: M the policy was trained on (reference; the encoder max-pools).
        action_dim, qpos_dim, os_dim, history_dim: the env's dimensions.
    """

    seq_len: int = 10
    head: str = "gmm"
    rnn_hidden: int = 400
    rnn_layers: int = 2
    gmm_modes: int = 5
    gmm_min_std: float = 1e-4
    low_noise_eval: bool = True
    rollout: str = "reset"
    pointnet_hidden: tuple[int, ...] = (64, 128)
    pointnet_out: int = 64
    n_points: int = 512
    action_dim: int = ACTION_DIM
    qpos_dim: int = QPOS_DIM
    os_dim: int = OS_DIM
    history_dim: int = HISTORY_DIM

    def __post_init__(self) -> None:
        self.pointnet_hidden = tuple(int(v) for v in self.pointnet_hidden)
        for name in (
            "seq_len",
            "rnn_hidden",
            "rnn_layers",
            "gmm_modes",
            "pointnet_out",
            "n_points",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"BCRNNConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.rollout not in ROLLOUTS:
            raise ValueError(f"BCRNNConfig.rollout must be one of {ROLLOUTS}, got {self.rollout!r}")
        if self.head not in HEADS:
            raise ValueError(f"BCRNNConfig.head must be one of {HEADS}, got {self.head!r}")
        if self.gmm_min_std <= 0:
            raise ValueError(f"BCRNNConfig.gmm_min_std must be > 0, got {self.gmm_min_std}")

    @property
    def obs_feature_dim(self) -> int:
        return self.pointnet_out + self.qpos_dim + self.os_dim + self.history_dim


@dataclass(frozen=True)
class Profile:
    policy: BCRNNConfig
    train: TrainConfig = field(default_factory=TrainConfig)


#: robomimic's training loop: Adam-style lr 1e-4 held constant, batch 100, no EMA, no warm-up.
ROBOMIMIC_TRAIN = TrainConfig(
    steps=10000,
    batch_size=100,
    lr=1e-4,
    warmup_steps=0,
    lr_schedule="constant",
    use_ema=False,
    weight_decay=0.0,
    betas=(0.9, 0.999),
    checkpoint_every=500,
)

PROFILES: dict[str, Profile] = {
    # robomimic's machine-generated-data setting (see the module docstring): deterministic head.
    "paper": Profile(BCRNNConfig(head="deterministic", rnn_hidden=1000), ROBOMIMIC_TRAIN),
    "cpu": Profile(BCRNNConfig(head="deterministic", rnn_hidden=1000), ROBOMIMIC_TRAIN),
    # robomimic's human-data setting, the one measured at 0 % here (kept for comparison).
    "cpu-gmm": Profile(BCRNNConfig(head="gmm"), ROBOMIMIC_TRAIN),
    "test": Profile(
        BCRNNConfig(
            seq_len=4,
            rnn_hidden=32,
            rnn_layers=2,
            gmm_modes=2,
            pointnet_hidden=(16,),
            pointnet_out=16,
            n_points=16,
        ),
        dataclasses.replace(
            ROBOMIMIC_TRAIN,
            steps=40,
            batch_size=8,
            lr=1e-3,
            checkpoint_every=20,
            log_every=5,
            num_threads=1,
        ),
    ),
}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ValueError(f"unknown BC-RNN profile {name!r}; valid: {sorted(PROFILES)}")
    return copy.deepcopy(PROFILES[name])
