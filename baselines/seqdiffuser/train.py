"""``python -m baselines.seqdiffuser.train``: train SeqDiffuser's grasp diffusion model.

Usage::

    python -m baselines.seqdiffuser.train --dataset data/demos --out runs/seqdiffuser_cpu_seed0
    python -m baselines.seqdiffuser.train --dataset data/demos --out runs/seqdiffuser_cpu_seed0 \\
        --resume
    python -m modex_policies.evaluate --checkpoint runs/seqdiffuser_cpu_seed0/policy.safetensors

The training grasps (one per successful expert episode,
:func:`baselines.seqdiffuser.grasps.extract_grasps`) are extracted once into ``OUT/grasps.npz``
and reused on resume. The loop is the method-neutral
:class:`modex_policies.core.training.BCTrainer` (exact resume after a kill).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from baselines.seqdiffuser.config import PROFILES, get_profile
from baselines.seqdiffuser.grasps import describe, extract_grasps, load_grasps, save_grasps
from modex_policies.core.train_config import train_config_from_args
from modex_policies.modex.train import run_bc_training

GRASPS_FILE = "grasps.npz"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m baselines.seqdiffuser.train", description=__doc__.split("\n")[0]
    )
    p.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    p.add_argument("--steps", type=int, help="optimiser steps (profile default if omitted)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--dataset", required=True, help="expert collection folder (data/demos)")
    p.add_argument("--stages", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--resume", action="store_true", help="continue the run in OUT from its state")
    p.add_argument("--overwrite", action="store_true", help="delete the run already in OUT first")
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--num-threads", type=int)
    p.add_argument("--no-progress", action="store_true")
    return p


def training_grasps(dataset: str, out: Path, stages, progress: bool, cloud_points: int) -> dict:
    """The run's grasp set: ``OUT/grasps.npz`` if present, else extracted and written there."""
    path = out / GRASPS_FILE
    if path.exists():
        grasps = load_grasps(path)
        if grasps["target_cloud"].shape[1] != cloud_points:
            raise ValueError(
                f"{path} stores {grasps['target_cloud'].shape[1]} points per "
                f"object, the config asks for cloud_points={cloud_points}"
            )
        return grasps
    grasps = extract_grasps(dataset, n_points=cloud_points, stages=tuple(stages), progress=progress)
    save_grasps(path, grasps)
    return grasps


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    prof = get_profile(args.profile)
    train_cfg = train_config_from_args(prof.train, args)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        grasps = training_grasps(
            args.dataset, args.out, args.stages, not args.no_progress, prof.policy.cloud_points
        )
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(describe(grasps))
    return run_bc_training("seqdiffuser", prof.policy, train_cfg, grasps, args)


if __name__ == "__main__":
    sys.exit(main())
