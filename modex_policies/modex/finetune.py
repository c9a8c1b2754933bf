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

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import tyro

from modex_policies.core.checkpoint import CheckpointError
from modex_policies.core.cli import given, parse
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


@dataclass
class FinetuneArgs:
    """``python -m modex_policies.finetune``: DPPO fine-tuning of MoDex-BC into MoDex."""

    init: Path = tyro.MISSING
    """MoDex-BC (or MoDex) policy checkpoint to fine-tune (.safetensors), or a shipped
    checkpoint's name (modex-bc)."""
    out: Path = tyro.MISSING
    """Output folder."""
    profile: Literal[tuple(sorted(DPPO_PROFILES))] = "cpu64"  # type: ignore[valid-type]
    """DPPO config profile (cpu64: the shipped MoDex)."""
    iterations: int | None = None
    """Iterations (the profile's if omitted; on --resume the run's own)."""
    n_envs: int | None = None
    """Envs per iteration (the profile's if omitted)."""
    seed: int = 0
    """Fine-tuning seed."""
    reward_without: tuple[str, ...] = ()
    """r_base terms to switch off (Table 2: grasp, maintain)."""
    bc_loss_coeff: float | None = None
    """Weight of DPPO's BC regulariser (the profile's if omitted; 0: off)."""
    num_threads: int | None = None
    """Torch and physics threads (the profile's if omitted)."""
    batch_size: int | None = None
    """(Decision, denoising step) pairs per minibatch (the profile's if omitted)."""
    update_epochs: int | None = None
    """Update epochs per iteration (the profile's if omitted)."""
    actor_lr: float | None = None
    """Actor learning rate (the profile's if omitted)."""
    unet_parts: tuple[Literal[UNET_PARTS], ...] | None = None  # type: ignore[valid-type]
    """Fine-tune only these U-Net parts (all if omitted)."""
    resume: bool = False
    """Continue the run in OUT from its state (a fresh start where it has none)."""
    overwrite: bool = False
    """Delete the run already in OUT (state, log, policy, snapshots) and start afresh."""
    no_progress: bool = False
    """No progress bar."""
    export: Path | None = None
    """Train nothing: write OUT's fine-tuned policy (from its state) to EXPORT with this code's
    metadata."""


def parse_args(argv: list[str] | None = None) -> FinetuneArgs:
    return parse(FinetuneArgs, argv, "python -m modex_policies.finetune", __doc__)


def config_from_args(args: FinetuneArgs) -> DPPOConfig:
    """The profile with the options given on the command line, by field name."""
    return get_dppo_profile(args.profile).replace(**given(args, DPPOConfig))


def check_resume_overrides(args: FinetuneArgs, saved: dict[str, Any]) -> None:
    """A resume continues the saved config (only ``iterations`` may grow): an option given on
    the command line (not its default) that differs from it is refused, not silently ignored."""
    defaults = FinetuneArgs()
    diff = {
        name: (saved.get(name), value)
        for name, value in given(args, DPPOConfig).items()
        if name != "iterations"
        and value != getattr(defaults, name)
        and (list(value) if isinstance(value, tuple) else value) != saved.get(name)
    }
    if diff:
        raise ValueError(
            "--resume continues the run's saved config; these options differ from "
            "it: " + ", ".join(f"{k}: run {a!r}, now {b!r}" for k, (a, b) in diff.items())
        )


def _export(args: FinetuneArgs) -> int:
    try:
        dst = export_policy(args.out, args.init, args.export)
    except (ValueError, FileNotFoundError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"policy of {args.out} written to {dst}")
    return 0


def _trainer(args: FinetuneArgs) -> DPPOTrainer:
    cfg = config_from_args(args)
    # Read once (~20 MB for the cpu profile): the options are checked against it and the
    # trainer restores from the same dict.
    state = load_resume_state(args.out) if args.resume else None
    if state is not None:
        saved = json.loads(state["extra"]["dppo_config"])
        check_resume_overrides(args, saved)
        if args.iterations is None:
            cfg = cfg.replace(iterations=int(saved["iterations"]))
    return DPPOTrainer(
        cfg,
        args.init,
        args.out,
        resume=args.resume,
        show_progress=not args.no_progress,
        state=state,
        overwrite=args.overwrite,
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.export is not None:
        return _export(args)
    try:
        trainer = _trainer(args)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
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
