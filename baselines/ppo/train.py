"""``python -m baselines.ppo.train``: PPO from scratch (stable-baselines3) on SeqGrasp-v0.

Usage::

    python -m baselines.ppo.train --out runs/ppo_seed0                 # 1 M env steps, 2 workers
    python -m baselines.ppo.train --out runs/ppo_seed0 --resume        # after a kill
    python -m baselines.ppo.train --out runs/ppo_seed0 --export        # policy from the state
    python -m modex_policies.evaluate --checkpoint runs/ppo_seed0/policy.safetensors

Output folder: ``ppo_state.safetensors`` (the resumable state: SB3 policy parameters,
optimiser, ``VecNormalize`` statistics, step counters, RNG states, config; written by
:mod:`baselines.ppo.state` every ``checkpoint_every`` env steps, atomically, and read without
unpickling anything), ``policy.safetensors`` (the deterministic actor for the zoo,
:class:`baselines.ppo.policy.PPOPolicy`), ``log.csv`` (one row per rollout: env steps,
episodes, success by stage, mean return), ``curves.png``, ``tb/`` (SB3's TensorBoard log),
``config.json`` and ``provenance.json``. A folder of the earlier layout (SB3 zip + pickled
``VecNormalize``) is refused, never unpickled.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import torch
import tyro

from baselines.ppo.config import PROFILES, PPOConfig, get_profile
from baselines.ppo.env import home_action, make_vec_env
from baselines.ppo.policy import policy_kwargs
from baselines.ppo.state import (
    LOG_FIELDS as LOG_FIELDS,
)
from baselines.ppo.state import (
    POLICY_FILE,
    STATE_FILE,
    PPOWorkspace,
    export_state_policy,
)
from modex_policies.core.cli import apply, parse
from modex_policies.core.csvlog import read_rows
from modex_policies.core.workspace import LOG_FILE
from modex_policies.modex.train import write_provenance
from seqgrasp_env.spaces import action_space


def _make_callback(cfg: PPOConfig, ws: PPOWorkspace):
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
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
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
                ws.save_checkpoint()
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
            ws.log(row)
            self._reset_counts()

    return LogAndCheckpoint()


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


#: Settings a resume may change: the budget and the machine's bookkeeping, not the algorithm.
RESUME_MAY_CHANGE = ("total_timesteps", "checkpoint_every", "num_threads")


def check_resume_config(cfg: PPOConfig, saved: PPOConfig, out: Path) -> None:
    """A resume continues the run it finds: refuse a config that differs from the state's (a
    changed entropy coefficient would otherwise be silently trained with)."""
    diff = {
        k: (getattr(saved, k), getattr(cfg, k))
        for k in saved.__dataclass_fields__
        if getattr(saved, k) != getattr(cfg, k) and k not in RESUME_MAY_CHANGE
    }
    if diff:
        raise ValueError(
            f"--resume with a config that differs from the run in {out}: "
            + ", ".join(f"{k}: run {a!r}, now {b!r}" for k, (a, b) in diff.items())
        )


def export_from_state(out: Path) -> Path:
    """Write OUT/policy.safetensors again from the run's state alone (no envs, no SB3 model,
    nothing unpickled): after a change of the export format, or to ship a run."""
    out = Path(out)
    state = PPOWorkspace.read_state(out)  # refuses a folder of the pickling layout
    if state is None:
        raise FileNotFoundError(f"{out / STATE_FILE} missing: not a PPO run folder")
    export_state_policy(state, out / POLICY_FILE)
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


def build_model(cfg: PPOConfig, venv, out: Path, env_kwargs: dict[str, Any] | None, fresh: bool):
    """SB3's PPO on ``venv`` from the config (seeded with the run's first seed); a fresh run's
    action mean starts at the home action (``init_mean_at_home``), a resumed one's is loaded."""
    from stable_baselines3 import PPO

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
    if fresh and cfg.init_mean_at_home:
        space = action_space()
        home = 2 * (home_action(env_kwargs) - space.low) / (space.high - space.low) - 1
        with torch.no_grad():
            model.policy.action_net.bias.copy_(torch.as_tensor(home, dtype=torch.float32))
    return model


def _workspace(cfg: PPOConfig, out: Path, state, env_kwargs, subprocess: bool) -> PPOWorkspace:
    """Envs, normaliser, model and their workspace; a resumed run's state loaded into them."""
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(
        make_vec_env(cfg, env_kwargs, subprocess),
        norm_obs=True,
        norm_reward=True,
        norm_obs_keys=["qpos"],
        gamma=cfg.gamma,
    )
    model = build_model(cfg, venv, out, env_kwargs, fresh=state is None)
    cameras = tuple(venv.get_attr("point_cloud_cameras", indices=[0])[0])  # the training sensor
    ws = PPOWorkspace(model, venv, cfg, out, cameras)
    if state is not None:
        ws.load_state_dict(state)
        model.set_random_seed(resume_seed(cfg, model.num_timesteps))
    return ws


def train(
    cfg: PPOConfig,
    out: Path,
    resume: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    subprocess: bool = True,
    overwrite: bool = False,
) -> Any:
    """Train (or resume) PPO to ``cfg.total_timesteps`` env steps; returns the SB3 model.

    Raises:
        RunExistsError: a fresh run into a folder that holds a run (without ``overwrite``).
        OldPPOStateError: the folder holds a state of the earlier, pickling layout.
        ValueError: a resume whose algorithm config differs from the run's.
    """

    out = Path(out)
    state = PPOWorkspace.read_state(out) if PPOWorkspace.claim(out, resume, overwrite) else None
    if state is not None:
        check_resume_config(cfg, PPOConfig.from_dict(state["extra"]["config"]), out)
    torch.set_num_threads(cfg.num_threads)
    ws = _workspace(cfg, out, state, env_kwargs, subprocess)
    ws.write_config(cfg.to_dict())
    if state is None:
        write_provenance(
            out, None, cfg.seed, method="ppo", extra={"reward_without": list(cfg.reward_without)}
        )
    model, remaining = ws.model, cfg.total_timesteps - ws.model.num_timesteps
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                reset_num_timesteps=False,
                tb_log_name="ppo",
                callback=_make_callback(cfg, ws),
            )
        ws.save_checkpoint()
        plot_curves(out)
    finally:
        ws.venv.close()
    return model


@dataclass
class PPOArgs:
    """``python -m baselines.ppo.train``: PPO from scratch."""

    out: Path = tyro.MISSING
    """Output folder."""
    profile: Literal[tuple(sorted(PROFILES))] = "cpu"  # type: ignore[valid-type]
    """Config profile."""
    total_timesteps: Annotated[int | None, tyro.conf.arg(name="timesteps")] = None
    """Env-step budget (the profile's if omitted: 1 M)."""
    seed: int = 0
    """SB3's torch / numpy seed (env seeds derive from it)."""
    ent_coef: float | None = None
    """Entropy bonus (the profile's if omitted)."""
    log_std_init: float | None = None
    """Initial log std of the action Gaussian (the profile's if omitted)."""
    resume: bool = False
    """Continue the run in OUT from its state (a fresh start where it has none)."""
    overwrite: bool = False
    """Delete the run already in OUT (state, log, policy) and start afresh."""
    export: bool = False
    """Only rewrite OUT/policy.safetensors (and curves.png) from the run's state."""


def main(argv: list[str] | None = None) -> int:
    args = parse(PPOArgs, argv, "python -m baselines.ppo.train", __doc__)
    try:
        if args.export:
            print(f"exported {export_from_state(args.out)}; curves in {plot_curves(args.out)}")
            return 0
        cfg = apply(get_profile(args.profile), args)
        model = train(cfg, args.out, resume=args.resume, overwrite=args.overwrite)
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"trained to {model.num_timesteps} env steps; policy in {args.out / POLICY_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
