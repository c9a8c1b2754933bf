"""The PPO baseline's resumable state, written by us and read without unpickling anything.

SB3's own ``model.save`` / ``PPO.load`` and ``VecNormalize.save`` / ``load`` pickle Python
objects, so a planted file in a run folder would run code on ``--resume`` or ``--export``.
Here the PPO wrapper is a :class:`~modex_policies.core.workspace.Workspace`: its state is the SB3
policy's parameters, the optimiser's state, the ``VecNormalize`` statistics (per key of
``obs_rms`` mean / var / count, ``ret_rms``, the clip and discount settings), ``num_timesteps``
and the update count, the torch / numpy / python RNG states and the config, in the one state
format of :mod:`modex_policies.core.state_io` (safetensors + JSON). A resume builds the PPO model
from the config and loads those tensors into it (``policy.load_state_dict``, the optimiser's
``load_state_dict``, the normaliser's arrays).

A folder of the earlier layout (``checkpoint.json`` naming an SB3 zip and a pickled
``VecNormalize``) is refused, its files never opened: :class:`OldPPOStateError`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.ppo.config import PPOConfig
from baselines.ppo.policy import PPOPolicy
from modex_policies.core.checkpoint import cameras_metadata, save_policy
from modex_policies.core.state_io import StateFormatError, save_state
from modex_policies.core.workspace import LOG_FILE, ROLLOUT_FIELDS, Workspace, prepare_out_dir

STATE_FILE = "ppo_state.safetensors"
POLICY_FILE = "policy.safetensors"
#: What the earlier, pickling layout left in a run folder (glob patterns).
OLD_STATE_FILES = ("checkpoint.json", "ppo_state*.zip", "vecnormalize*.pkl")
LOG_FIELDS = (
    "env_steps",
    "episodes",
    *ROLLOUT_FIELDS,
    "return_mean",
)


class OldPPOStateError(StateFormatError):
    """A run folder holds a PPO state of the pickling layout, which this code does not read."""


def old_state_files(out: Path) -> list[Path]:
    return sorted({p for pattern in OLD_STATE_FILES for p in Path(out).glob(pattern)})


def refuse_old_state(out: Path) -> None:
    """Raise :class:`OldPPOStateError` where ``out`` holds a state of the pickling layout."""
    found = old_state_files(out)
    if found:
        raise OldPPOStateError(
            f"{out} holds a PPO state in the old format ({', '.join(p.name for p in found)}: "
            "an SB3 zip and a pickled VecNormalize), which this code no longer loads because "
            "unpickling a file can run code; nothing of it was read. Retrain the run into a new "
            "--out (or pass --overwrite to delete the old files and train afresh here)"
        )


class NormalizerState:
    """``state_dict`` / ``load_state_dict`` over a ``VecNormalize``'s statistics and settings."""

    SETTINGS = ("clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs", "norm_reward")

    def __init__(self, venv):
        self.venv = venv

    @staticmethod
    def _rms(rms) -> dict[str, Any]:
        return {
            "mean": np.asarray(rms.mean).copy(),
            "var": np.asarray(rms.var).copy(),
            "count": float(rms.count),
        }

    def state_dict(self) -> dict[str, Any]:
        v = self.venv
        return {
            "obs_rms": {k: self._rms(r) for k, r in v.obs_rms.items()},
            "ret_rms": self._rms(v.ret_rms),
            "norm_obs_keys": list(v.norm_obs_keys),
            **{k: getattr(v, k) for k in self.SETTINGS},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        v = self.venv
        mine = {"norm_obs_keys": list(v.norm_obs_keys), **{k: getattr(v, k) for k in self.SETTINGS}}
        theirs = {k: state[k] for k in mine}
        if mine != theirs:
            raise StateFormatError(
                f"VecNormalize settings differ from the state's: {mine} vs {theirs}"
            )
        if set(state["obs_rms"]) != set(v.obs_rms):
            raise StateFormatError(
                f"the state normalises {sorted(state['obs_rms'])}, not {sorted(v.obs_rms)}"
            )
        for key, saved in [*state["obs_rms"].items(), ("", state["ret_rms"])]:
            rms = v.obs_rms[key] if key else v.ret_rms
            if key and np.shape(saved["mean"]) != np.shape(rms.mean):  # ret_rms: () or (1,)
                raise StateFormatError(f"normaliser {key or 'ret_rms'} has another shape")
            rms.mean = np.asarray(saved["mean"], np.float64).copy()
            rms.var = np.asarray(saved["var"], np.float64).copy()
            rms.count = float(saved["count"])


class PPOWorkspace(Workspace):
    """Save, load and log for an SB3 PPO model and its ``VecNormalize`` (see the module)."""

    STATE_FILE = STATE_FILE
    LOG_FIELDS = LOG_FIELDS
    LOG_KEY = "env_steps"
    TB_PREFIX = "ppo"  # SB3 writes its own TensorBoard log: rows go to log.csv only
    RUN_FILES = (LOG_FILE, POLICY_FILE)
    exclude_state_keys = ("model", "venv")

    def __init__(self, model, venv, cfg: PPOConfig, out: Path, cameras: tuple[str, ...]):
        self.out_dir = Path(out)
        self.cfg = cfg
        self.model, self.venv, self.cameras = model, venv, tuple(cameras)
        self.policy = model.policy
        self.optimizer = model.policy.optimizer
        self.normalizer = NormalizerState(venv)

    @classmethod
    def claim(cls, out_dir, resume: bool, overwrite: bool = False) -> bool:
        """The base's claim, after refusing (or, with ``overwrite``, deleting) a state of the
        pickling layout: never opened, never resumed."""
        if not overwrite:
            refuse_old_state(Path(out_dir))
        return prepare_out_dir(
            Path(out_dir),
            resume=resume,
            overwrite=overwrite,
            state_files=(STATE_FILE,),
            run_files=(*cls.RUN_FILES, *OLD_STATE_FILES),
        )

    @classmethod
    def read_state(cls, out_dir) -> dict[str, Any] | None:
        refuse_old_state(Path(out_dir))
        return super().read_state(out_dir)

    def extra_state(self) -> dict[str, Any]:
        m = self.model
        return {
            "num_timesteps": int(m.num_timesteps),
            "n_updates": int(m._n_updates),
            "episode_num": int(m._episode_num),
            "config": self.cfg.to_dict(),
            "point_cloud_cameras": list(self.cameras),
        }

    def load_extra_state(self, extra: dict[str, Any]) -> None:
        self.model.num_timesteps = int(extra["num_timesteps"])
        self.model._n_updates = int(extra["n_updates"])
        self.model._episode_num = int(extra["episode_num"])
        self.rewind_log(self.model.num_timesteps)

    def save_checkpoint(self) -> None:
        """The state (atomically), then the zoo policy exported from it."""
        state = self.state_dict()

        save_state(state, self.out_dir / STATE_FILE)
        export_state_policy(state, self.out_dir / POLICY_FILE)


def export_state_policy(state: dict[str, Any], path: Path) -> None:
    """The deterministic actor of a PPO state as a zoo checkpoint (safetensors + config, method
    ``ppo``), with its training envs' cloud cameras (its evaluation must use the same)."""

    extra, attrs = state["extra"], state["attributes"]
    cfg = PPOConfig.from_dict(extra["config"])
    # A fresh SB3 policy's initialisation draws from torch's global RNG: keep the training
    # stream independent of how often a checkpoint exports.
    with torch.random.fork_rng():
        ours = PPOPolicy(cfg)
    ours.load_sb3_state(attrs["policy"])
    norm = attrs["normalizer"]
    rms = norm["obs_rms"]["qpos"]
    ours.set_normalization(rms["mean"], rms["var"], norm["clip_obs"], norm["epsilon"])
    meta = {
        "env_steps": str(extra["num_timesteps"]),
        **cameras_metadata(tuple(extra["point_cloud_cameras"])),
    }
    save_policy(ours, path, method="ppo", extra_metadata=meta)
