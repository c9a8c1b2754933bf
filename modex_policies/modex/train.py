"""Behaviour-cloning pre-training of MoDex-BC: the command line.

Usage::

    python -m modex_policies.train --profile cpu --synthetic --steps 2000 --out runs/bc_cpu
    python -m modex_policies.train --profile cpu --dataset data/demos --out runs/modex_bc_cpu
    python -m modex_policies.train --profile cpu --dataset seqgrasp/expert-v0 --out runs/bc_minari
    python -m modex_policies.train --out runs/modex_bc_cpu --dataset data/demos --resume  # killed

The loop (AdamW, warm-up + cosine, EMA, exact resumption after SIGKILL) is the method-neutral
:class:`modex_policies.core.training.BCTrainer`; this module maps the flags onto MoDex's config
profiles (:mod:`modex_policies.modex.config`) and the loss is MoDex's DDPM loss.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from modex_policies.core.train_config import TrainConfig
from modex_policies.core.training import POLICY_FILE, BCTrainer
from modex_policies.modex.config import PROFILES, ModexConfig, get_profile
from seqgrasp_env.data.episodes import Episode, synthetic_episodes


def load_training_episodes(dataset: str | None, synthetic: bool, seed: int = 0) -> list[Episode]:
    """The demonstrations to train on: synthetic ones, or a dataset given as a collection folder
    (``data/demos``), an exported Minari dataset id (``seqgrasp/expert-stage1-v0``, or
    ``seqgrasp/expert-v0`` for all stages) or a Minari root folder
    (:func:`seqgrasp_env.data.dataset.load_dataset`).

    Raises:
        ValueError: neither or both sources given, or a dataset that cannot be found or read.
    """
    if synthetic == (dataset is not None):
        raise ValueError("give exactly one of --synthetic or --dataset PATH_OR_ID")
    if synthetic:
        return synthetic_episodes(n_episodes=8, length=40, n_points=64, seed=seed)
    from seqgrasp_env.data.dataset import load_dataset  # minari/h5py only when needed

    return load_dataset(dataset)  # raises ValueError on an empty or unreadable dataset


# ---- CLI -----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m modex_policies.train", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default="cpu",
        help="config profile: paper (DP3 sizes), cpu (trains here), test (unit tests)",
    )
    p.add_argument("--steps", type=int, help="optimiser steps (profile default if omitted)")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--dataset",
        help="collection folder (data/demos), exported Minari dataset id "
        "(seqgrasp/expert-stage1-v0, seqgrasp/expert-v0 = all stages) or Minari root",
    )
    src.add_argument("--synthetic", action="store_true", help="train on synthetic_episodes()")
    p.add_argument("--resume", action="store_true", help="continue the run in OUT from its state")
    p.add_argument("--overwrite", action="store_true", help="delete the run already in OUT first")
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--log-every", type=int)
    p.add_argument("--num-threads", type=int)
    p.add_argument(
        "--no-os-conditioning", action="store_true", help="ablation: no f_i in the chunk"
    )
    p.add_argument("--no-history", action="store_true", help="ablation: no grasp-history context")
    p.add_argument(
        "--prediction-type",
        choices=["epsilon", "sample"],
        help="what the network predicts (profile default if omitted)",
    )
    p.add_argument("--no-progress", action="store_true")
    return p


def configs_from_args(args: argparse.Namespace) -> tuple[ModexConfig, TrainConfig]:
    profile = get_profile(args.profile)
    policy = dataclasses.replace(
        profile.policy,
        use_os_conditioning=not args.no_os_conditioning,
        use_history=not args.no_history,
    )
    if getattr(args, "prediction_type", None):
        policy = dataclasses.replace(policy, prediction_type=args.prediction_type)
    overrides = {
        "steps": args.steps,
        "batch_size": args.batch_size,
        "seed": args.seed,
        "checkpoint_every": args.checkpoint_every,
        "log_every": args.log_every,
        "num_threads": args.num_threads,
    }
    train = dataclasses.replace(
        profile.train, **{k: v for k, v in overrides.items() if v is not None}
    )
    return policy, train


def write_provenance(
    out: Path, dataset, seed: int, method: str = "modex-bc", extra: dict | None = None
) -> None:
    """What this run trains on: the manifest id (seqgrasp_env.data.manifest), dataset, seed
    (and, for a fine-tune, ``extra``: its init checkpoint and reward)."""
    from seqgrasp_env.data.manifest import manifest_id, software_stack
    from seqgrasp_env.npzio import atomic_write_bytes

    prov = {
        "manifest": manifest_id(),
        "dataset": str(dataset),
        "seed": seed,
        "method": method,
        "software": software_stack(),
        **(extra or {}),
    }
    atomic_write_bytes(
        Path(out) / "provenance.json", (json.dumps(prov, indent=2, sort_keys=True) + "\n").encode()
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        policy_cfg, train_cfg = configs_from_args(args)
        episodes = load_training_episodes(args.dataset, args.synthetic, seed=args.seed)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run_bc_training("modex-bc", policy_cfg, train_cfg, episodes, args)


def run_bc_training(
    method: str,
    policy_cfg,
    train_cfg: TrainConfig,
    episodes: list[Episode],
    args: argparse.Namespace,
) -> int:
    """The BC CLIs' shared tail (MoDex-BC, BC-RNN): resume to the run's own step count unless
    ``--steps`` is given, train, write the provenance, report."""
    state = BCTrainer.read_state(args.out) if args.resume else None
    if state is not None and args.steps is None:
        # Resuming without --steps continues to the step count the run was started with.
        saved = json.loads(state["extra"]["train_config"])
        train_cfg = dataclasses.replace(train_cfg, steps=int(saved["steps"]))
    try:
        trainer = BCTrainer(
            policy_cfg,
            train_cfg,
            episodes,
            args.out,
            method=method,
            resume=args.resume,
            show_progress=not args.no_progress,
            overwrite=args.overwrite,
        )
    except (ValueError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    write_provenance(args.out, args.dataset, args.seed, method=method)
    if trainer.step >= trainer.cfg.steps:
        print(f"already trained to step {trainer.step} (>= --steps {trainer.cfg.steps})")
        return 0
    result = trainer.run()
    print(
        f"trained to step {result['step']}: mean loss {result['loss']:.4f}; "
        f"policy in {args.out / POLICY_FILE}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
