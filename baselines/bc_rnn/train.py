"""``python -m baselines.bc_rnn.train``: train the BC-RNN baseline on the expert data.

Usage::

    python -m baselines.bc_rnn.train --dataset data/demos --out runs/bc_rnn_cpu_seed0
    python -m baselines.bc_rnn.train --dataset data/demos --out runs/bc_rnn_cpu_seed0 --resume
    python -m modex_policies.evaluate --checkpoint runs/bc_rnn_cpu_seed0/policy.safetensors

The loop is the method-neutral :class:`modex_policies.core.training.BCTrainer` (exact resume
after a kill) with robomimic's training settings (:data:`baselines.bc_rnn.config.ROBOMIMIC_TRAIN`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Literal

from baselines.bc_rnn.config import PROFILES, get_profile
from modex_policies.core.cli import BCRunArgs, apply, parse
from modex_policies.modex.train import load_training_episodes, run_bc_training


@dataclass
class BCRNNArgs(BCRunArgs):
    """``python -m baselines.bc_rnn.train``: the BC-RNN baseline."""

    profile: Literal[tuple(sorted(PROFILES))] = "cpu"  # type: ignore[valid-type]
    """Config profile."""
    dataset: str | None = None
    """Collection folder (data/demos), Minari id or Minari root; or --synthetic."""
    synthetic: bool = False
    """Train on synthetic_episodes() instead of a --dataset."""


def main(argv: list[str] | None = None) -> int:
    args = parse(BCRNNArgs, argv, "python -m baselines.bc_rnn.train", __doc__)
    prof = get_profile(args.profile)
    train_cfg = apply(prof.train, args)
    try:
        episodes = load_training_episodes(args.dataset, args.synthetic, seed=args.seed)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run_bc_training("bc-rnn", prof.policy, train_cfg, episodes, args)


if __name__ == "__main__":
    sys.exit(main())
