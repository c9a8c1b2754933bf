"""MoDex: DPPO fine-tuning of a MoDex-BC checkpoint on the paper's reward (the command line).

Usage::

    python -m modex_policies.finetune --init checkpoints/modex_bc_cpu.safetensors --profile cpu \\
        --out runs/modex_cpu
    python -m modex_policies.finetune --init ... --out runs/modex_cpu --resume        # after a kill
    python -m modex_policies.finetune --init ... --reward-without grasp --out runs/dppo_wo_grasp
    python -m modex_policies.finetune --init ... --out runs/modex_cpu --export DST.safetensors

The trainer is :class:`~modex_policies.modex.dppo_trainer.DPPOTrainer` (rollout in
:mod:`~modex_policies.modex.dppo_rollout`, update in :mod:`~modex_policies.modex.dppo_update`,
the objective's pieces in :mod:`~modex_policies.modex.dppo`); its names stay importable here.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from modex_policies.core.checkpoint import CheckpointError
from modex_policies.modex.dppo_config import DPPO_PROFILES, UNET_PARTS, DPPOConfig, get_dppo_profile
from modex_policies.modex.dppo_rollout import Rollout as Rollout
from modex_policies.modex.dppo_rollout import iteration_generator as iteration_generator
from modex_policies.modex.dppo_trainer import DPPO_CONFIG_KEY as DPPO_CONFIG_KEY
from modex_policies.modex.dppo_trainer import LOG_FIELDS as LOG_FIELDS
from modex_policies.modex.dppo_trainer import (
    POLICY_FILE,
    DPPOTrainer,
    export_policy,
    load_resume_state,
)
from modex_policies.modex.dppo_trainer import REWARD_WITHOUT_KEY as REWARD_WITHOUT_KEY
from modex_policies.modex.dppo_trainer import STATE_FILE as STATE_FILE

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
    p.add_argument("--resume", action="store_true", help="continue the run in OUT from its state")
    p.add_argument("--overwrite", action="store_true", help="delete the run already in OUT first")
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
            saved = json.loads(state["extra"]["dppo_config"])
            check_resume_overrides(args, saved)
            if args.iterations is None:
                cfg = cfg.replace(iterations=int(saved["iterations"]))
        trainer = DPPOTrainer(
            cfg,
            args.init,
            args.out,
            resume=args.resume,
            show_progress=not args.no_progress,
            state=state,
            overwrite=args.overwrite,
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
    success = last.get("success", float("nan"))
    print(
        f"fine-tuned to iteration {trainer.iteration}: rollout success {success:.3f}; "
        f"policy in {args.out / POLICY_FILE}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
