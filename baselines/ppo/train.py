"""``python -m baselines.ppo.train``: PPO from scratch (stable-baselines3) on SeqGrasp-v0.

Usage::

    python -m baselines.ppo.train --out runs/ppo_seed0                 # 1 M env steps, 2 workers
    python -m baselines.ppo.train --out runs/ppo_seed0 --resume        # after a kill
    python -m baselines.ppo.train --out runs/ppo_seed0 --export        # policy.safetensors from the state
    python -m modex_policies.evaluate --checkpoint runs/ppo_seed0/policy.safetensors

Output folder: ``checkpoint.json`` naming ``ppo_state.<steps>.zip`` + ``vecnormalize.<steps>.pkl``
(SB3's own resumable state and the observation statistics of the same update, written every
``checkpoint_every`` env steps; the pointer is replaced atomically), ``policy.safetensors`` (the deterministic actor
for the zoo, loaded without unpickling: :class:`baselines.ppo.policy.PPOPolicy`), ``log.csv``
(one row per rollout: env steps, episodes, success by stage, mean return), ``curves.png``,
``tb/`` (SB3's TensorBoard log) and ``provenance.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.ppo.config import PROFILES, PPOConfig, get_profile
from modex_policies.core.csvlog import append_row, read_rows, rewind

#: The pointer to a run's resumable state: {"num_timesteps", "state", "vecnormalize"}, the last
#: two naming files of OUT written for that step (``ppo_state.<steps>.zip``,
#: ``vecnormalize.<steps>.pkl``). The pointer is replaced atomically after both files are on
#: disk, so a kill at any moment leaves one consistent pair (SB3 zip and VecNormalize stats of
#: the same update), never a new zip with old statistics.
STATE_FILE = "checkpoint.json"
LEGACY_STATE, LEGACY_VECNORM = "ppo_state.zip", "vecnormalize.pkl"
POLICY_FILE = "policy.safetensors"
LOG_FILE = "log.csv"
LOG_FIELDS = (
    "env_steps",
    "episodes",
    "success",
    "success_stage1",
    "success_stage2",
    "success_stage3",
    "episodes_stage1",
    "episodes_stage2",
    "episodes_stage3",
    "os_respected",
    "return_mean",
)


def export_policy(model, venv, cfg: PPOConfig, path: Path, cameras: tuple[str, ...]) -> None:
    """The trained actor as a zoo checkpoint (safetensors + config, method ``ppo``); ``cameras``
    are those of its training envs' clouds, which its evaluation must use too."""
    from baselines.ppo.policy import PPOPolicy
    from modex_policies.core.checkpoint import cameras_metadata, save_policy

    # A fresh SB3 policy's initialisation draws from torch's global RNG: keep the training
    # stream independent of how often a checkpoint exports.
    with torch.random.fork_rng():
        ours = PPOPolicy(cfg)
    ours.load_sb3_state(model.policy.state_dict())
    rms = venv.obs_rms["qpos"]
    ours.set_normalization(rms.mean, rms.var, venv.clip_obs, venv.epsilon)
    save_policy(
        ours,
        path,
        method="ppo",
        extra_metadata={"env_steps": str(model.num_timesteps), **cameras_metadata(cameras)},
    )


def _make_callback(cfg: PPOConfig, out: Path, venv_ref: dict):
    from stable_baselines3.common.callbacks import BaseCallback

    class LogAndCheckpoint(BaseCallback):
        """Per-rollout CSV row (success by stage from the episodes that ended) and atomic
        checkpoints every ``cfg.checkpoint_every`` env steps, written at the start of a
        rollout: after the previous rollout's update, so weights, step counter, VecNormalize
        statistics and log rows all describe the same point (a checkpoint taken at a
        rollout's last step would hold the weights before its update)."""

        def _on_training_start(self) -> None:
            self._reset_counts()
            self._last_ckpt = self.model.num_timesteps

        def _reset_counts(self) -> None:
            self.ends: list[dict[str, Any]] = []

        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done and "episode" in info:
                    self.ends.append(
                        {
                            "stage": int(info.get("stage", 0)),
                            "success": bool(info.get("is_success", False)),
                            "os": bool(info.get("os_respected", False)),
                            "ret": float(info["episode"]["r"]),
                        }
                    )
            return True

        def _on_rollout_start(self) -> None:
            if self.model.num_timesteps - self._last_ckpt >= cfg.checkpoint_every:
                save_state(self.model, venv_ref["venv"], cfg, out)
                self._last_ckpt = self.model.num_timesteps

        def _on_rollout_end(self) -> None:
            ends = self.ends
            row = {
                "env_steps": self.model.num_timesteps,
                "episodes": len(ends),
                "success": np.mean([e["success"] for e in ends]) if ends else float("nan"),
                "os_respected": np.mean([e["os"] for e in ends]) if ends else float("nan"),
                "return_mean": np.mean([e["ret"] for e in ends]) if ends else float("nan"),
            }
            for stage in (1, 2, 3):
                sel = [e["success"] for e in ends if e["stage"] == stage]
                row[f"episodes_stage{stage}"] = len(sel)
                row[f"success_stage{stage}"] = float(np.mean(sel)) if sel else float("nan")
                self.logger.record(f"rollout/success_stage{stage}", row[f"success_stage{stage}"])
            append_row(out / LOG_FILE, LOG_FIELDS, row)
            self._reset_counts()

    return LogAndCheckpoint()


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def read_state_pointer(out: Path) -> dict | None:
    """The run's state pointer (``STATE_FILE``: file names of the SB3 zip and VecNormalize
    stats, the cloud cameras); None without one. A corrupt pointer is an error."""
    pointer = out / STATE_FILE
    if not pointer.exists():
        return None
    try:
        meta = json.loads(pointer.read_text())
        if not isinstance(meta, dict):
            raise TypeError(f"a JSON object was expected, got {type(meta).__name__}")
        return meta
    except (ValueError, TypeError) as e:
        raise ValueError(f"{pointer} is corrupt ({e}); restore it or start another --out") from e


def state_paths(out: Path) -> tuple[Path, Path] | None:
    """(SB3 zip, VecNormalize stats) of the run in OUT, from its pointer; None without a state.
    A pointer naming a missing file is an error (a folder copied in part), not a fresh start."""
    meta = read_state_pointer(out)
    if meta is None:
        legacy = out / LEGACY_STATE, out / LEGACY_VECNORM  # runs written before the pointer
        return legacy if legacy[0].exists() and legacy[1].exists() else None
    try:
        paths = out / meta["state"], out / meta["vecnormalize"]
    except (KeyError, TypeError) as e:
        raise ValueError(
            f"{out / STATE_FILE} is corrupt (missing or bad entry {e}); restore it "
            "or start another --out"
        ) from e
    for path in paths:
        if not path.exists():
            raise FileNotFoundError(f"{path} named by {out / STATE_FILE} is missing")
    return paths


def save_state(model, venv, cfg: PPOConfig, out: Path) -> None:
    """SB3 zip + VecNormalize stats under this step's names (each synced), then the pointer,
    atomically, then the previous pair is removed; then the export."""
    from seqgrasp_env.npzio import atomic_write_bytes

    previous = state_paths(out)
    steps = int(model.num_timesteps)
    zip_path, vn_path = out / f"ppo_state.{steps}.zip", out / f"vecnormalize.{steps}.pkl"
    model.save(zip_path)
    venv.save(vn_path)
    for path in (zip_path, vn_path):
        _fsync(path)
    cameras = tuple(venv.get_attr("point_cloud_cameras", indices=[0])[0])  # the training sensor
    meta = {
        "num_timesteps": steps,
        "state": zip_path.name,
        "vecnormalize": vn_path.name,
        "point_cloud_cameras": list(cameras),
    }
    atomic_write_bytes(out / STATE_FILE, (json.dumps(meta) + "\n").encode())
    for path in previous or ():
        if path not in (zip_path, vn_path):
            path.unlink(missing_ok=True)  # the pointer no longer names it
    export_policy(model, venv, cfg, out / POLICY_FILE, cameras)


def resume_seed(cfg: PPOConfig, num_timesteps: int) -> int:
    """SB3's seed for a run resumed at ``num_timesteps``. ``PPO.load`` re-seeds torch, numpy,
    the action space and the envs with the run's first seed, which would replay the starts
    (stage, OS, history, object) and sampling noise of step 0 after every resume; a resumed
    run instead continues on fresh streams of its own: env seeds ``PPO_SEED_BASE + 10**6 *
    (1 + rollouts done) + 1000 * seed + rank``, above every fresh run's block (1000 per seed)
    and the sweep's (seed 100), still inside the PPO range and outside every evaluation seed."""
    rollouts = num_timesteps // (cfg.n_steps * cfg.n_envs)
    return 10**6 * (1 + rollouts) + cfg.seed * 1000


#: Settings a resume may change: the budget and the machine's bookkeeping, not the algorithm.
RESUME_MAY_CHANGE = ("total_timesteps", "checkpoint_every", "num_threads")


def check_resume_config(cfg: PPOConfig, out: Path) -> None:
    """A resume continues the run it finds: refuse a config that differs from OUT/config.json
    (a changed entropy coefficient would be ignored by SB3's zip yet written into the export)."""
    path = out / "config.json"
    if not path.exists():
        return
    saved = PPOConfig.from_dict(json.loads(path.read_text()))
    diff = {
        k: (getattr(saved, k), getattr(cfg, k))
        for k in saved.__dataclass_fields__
        if getattr(saved, k) != getattr(cfg, k) and k not in RESUME_MAY_CHANGE
    }
    if diff:
        raise ValueError(
            f"--resume with a config that differs from {path}: "
            + ", ".join(f"{k}: run {a!r}, now {b!r}" for k, (a, b) in diff.items())
        )


def state_cameras(out: Path) -> tuple[str, ...]:
    """The cloud cameras the run in OUT trained with (from its state pointer; runs before it
    recorded them trained on the one-camera sensor)."""
    from seqgrasp_env.data.episode_files import LEGACY_CAMERAS

    meta = read_state_pointer(out) or {}
    return tuple(meta.get("point_cloud_cameras", LEGACY_CAMERAS))


def export_from_state(out: Path) -> Path:
    """Write OUT/policy.safetensors again from the run's resumable state (SB3 zip, VecNormalize
    stats, config.json), without envs: after a change of the export format, or to ship a run."""
    import pickle

    from stable_baselines3 import PPO

    paths = state_paths(out)
    if paths is None or not (out / "config.json").exists():
        missing = out / (STATE_FILE if paths is None else "config.json")
        raise FileNotFoundError(f"{missing} missing: not a PPO run folder")
    zip_path, vn_path = paths
    cfg = PPOConfig.from_dict(json.loads((out / "config.json").read_text()))
    model = PPO.load(zip_path, device="cpu")
    with open(vn_path, "rb") as f:
        vecnorm = pickle.load(f)  # our own file (written by save_state), without its venv
    export_policy(model, vecnorm, cfg, out / POLICY_FILE, state_cameras(out))
    return out / POLICY_FILE


def plot_curves(out: Path) -> Path | None:
    """Success by stage and mean return against env steps, from ``log.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_rows(out / LOG_FILE)
    if not rows:
        return None
    steps = np.array([float(r["env_steps"]) for r in rows]) / 1e3
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for stage in (1, 2, 3):
        axes[0].plot(
            steps, [100 * float(r[f"success_stage{stage}"]) for r in rows], label=f"stage {stage}"
        )
    axes[0].set(
        xlabel="env steps (x1000)", ylabel="success % (rollout)", title="PPO from scratch: success"
    )
    axes[0].legend()
    axes[1].plot(steps, [float(r["return_mean"]) for r in rows])
    axes[1].set(xlabel="env steps (x1000)", ylabel="episode return (r_base)", title="return")
    fig.tight_layout()
    png = out / "curves.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def train(
    cfg: PPOConfig,
    out: Path,
    resume: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    subprocess: bool = True,
) -> Any:
    """Train (or resume) PPO to ``cfg.total_timesteps`` env steps; returns the SB3 model."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines.ppo.env import home_action, make_vec_env
    from baselines.ppo.policy import policy_kwargs
    from modex_policies.modex.train import write_provenance
    from seqgrasp_env.spaces import action_space

    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.num_threads)
    venv = make_vec_env(cfg, env_kwargs, subprocess)
    paths = state_paths(out)
    if resume and paths is not None:
        check_resume_config(cfg, out)
        venv = VecNormalize.load(str(paths[1]), venv)
        model = PPO.load(paths[0], env=venv, device="cpu")
        model.set_random_seed(resume_seed(cfg, model.num_timesteps))
        rewind(out / LOG_FILE, LOG_FIELDS, "env_steps", model.num_timesteps)
    else:
        if paths is not None:
            raise FileExistsError(
                f"{out} holds a PPO run: pass --resume to continue it, or another --out"
            )
        (out / LOG_FILE).unlink(missing_ok=True)  # a log without a state belongs to no run
        venv = VecNormalize(
            venv, norm_obs=True, norm_reward=True, norm_obs_keys=["qpos"], gamma=cfg.gamma
        )
        model = PPO(
            "MultiInputPolicy",
            venv,
            learning_rate=cfg.lr,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_range,
            ent_coef=cfg.ent_coef,
            vf_coef=cfg.vf_coef,
            max_grad_norm=cfg.max_grad_norm,
            policy_kwargs=policy_kwargs(cfg),
            tensorboard_log=str(out / "tb"),
            seed=cfg.seed * 1000,
            device="cpu",
            verbose=0,
        )
        if cfg.init_mean_at_home:
            space = action_space()
            home = 2 * (home_action(env_kwargs) - space.low) / (space.high - space.low) - 1
            with torch.no_grad():
                model.policy.action_net.bias.copy_(torch.as_tensor(home, dtype=torch.float32))
        (out / "config.json").write_text(cfg.to_json() + "\n")
        write_provenance(
            out, None, cfg.seed, method="ppo", extra={"reward_without": list(cfg.reward_without)}
        )
    venv_ref = {"venv": venv}
    remaining = cfg.total_timesteps - model.num_timesteps
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                reset_num_timesteps=False,
                tb_log_name="ppo",
                callback=_make_callback(cfg, out, venv_ref),
            )
        save_state(model, venv, cfg, out)
        plot_curves(out)
    finally:
        venv.close()
    return model


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m baselines.ppo.train", description=__doc__.split("\n")[0]
    )
    p.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--timesteps", type=int, help="env-step budget (profile default: 1 M)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ent-coef", type=float)
    p.add_argument("--log-std-init", type=float)
    p.add_argument(
        "--resume", action="store_true", help="continue from the state OUT/checkpoint.json names"
    )
    p.add_argument(
        "--export",
        action="store_true",
        help="only rewrite OUT/policy.safetensors (and curves.png) from the run's state",
    )
    args = p.parse_args(argv)
    if args.export:
        print(f"exported {export_from_state(args.out)}; curves in {plot_curves(args.out)}")
        return 0
    cfg = get_profile(args.profile).replace(seed=args.seed)
    for flag, name in (
        ("timesteps", "total_timesteps"),
        ("ent_coef", "ent_coef"),
        ("log_std_init", "log_std_init"),
    ):
        if getattr(args, flag) is not None:
            cfg = cfg.replace(**{name: getattr(args, flag)})
    model = train(cfg, args.out, resume=args.resume)
    print(f"trained to {model.num_timesteps} env steps; policy in {args.out / POLICY_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
