"""``python -m baselines.bc_rnn.train``: train the BC-RNN baseline on the expert data.

Usage::

    python -m baselines.bc_rnn.train --dataset data/demos --out runs/bc_rnn_cpu_seed0
    python -m baselines.bc_rnn.train --dataset data/demos --out runs/bc_rnn_cpu_seed0 --resume
    python -m modex_policies.evaluate --checkpoint runs/bc_rnn_cpu_seed0/policy.safetensors

The loop is the method-neutral :class:`modex_policies.core.training.BCTrainer` (exact resume
after a kill) with robomimic's training settings (:data:`baselines.bc_rnn.config.ROBOMIMIC_TRAIN`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from baselines.bc_rnn.config import PROFILES, get_profile
from modex_policies.core.train_config import train_config_from_args
from modex_policies.modex.train import load_training_episodes, run_bc_training


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m baselines.bc_rnn.train", description=__doc__.split("\n")[0]
    )
    p.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    p.add_argument("--steps", type=int, help="optimiser steps (profile default if omitted)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", help="collection folder (data/demos), Minari id or Minari root")
    src.add_argument("--synthetic", action="store_true", help="train on synthetic_episodes()")
    p.add_argument("--resume", action="store_true", help="continue the run in OUT from its state")
    p.add_argument("--overwrite", action="store_true", help="delete the run already in OUT first")
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--num-threads", type=int)
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    prof = get_profile(args.profile)
    train_cfg = train_config_from_args(prof.train, args)
    try:
        episodes = load_training_episodes(args.dataset, args.synthetic, seed=args.seed)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run_bc_training("bc-rnn", prof.policy, train_cfg, episodes, args)


if __name__ == "__main__":
    sys.exit(main())
