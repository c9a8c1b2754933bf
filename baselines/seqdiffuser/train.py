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

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

from baselines.seqdiffuser.config import PROFILES, get_profile
from baselines.seqdiffuser.grasps import describe, extract_grasps, load_grasps, save_grasps
from modex_policies.core.cli import BCRunArgs, apply, parse
from modex_policies.core.training import BCTrainer
from modex_policies.modex.train import run_bc_training

GRASPS_FILE = "grasps.npz"


@dataclass
class SeqDiffuserArgs(BCRunArgs):
    """``python -m baselines.seqdiffuser.train``: SeqDiffuser's grasp diffusion model."""

    profile: Literal[tuple(sorted(PROFILES))] = "cpu"  # type: ignore[valid-type]
    """Config profile."""
    dataset: str = tyro.MISSING
    """Expert collection folder (data/demos)."""
    stages: tuple[int, ...] = (1, 2, 3)
    """Stages whose successful episodes give training grasps."""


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
    args = parse(SeqDiffuserArgs, argv, "python -m baselines.seqdiffuser.train", __doc__)
    prof = get_profile(args.profile)
    train_cfg = apply(prof.train, args)
    try:
        # The folder is claimed before the grasps are extracted into it: a fresh run over a run
        # is refused, and --overwrite deletes the old run's grasps with the rest.
        BCTrainer.claim(args.out, args.resume, args.overwrite)
        if args.overwrite:
            (args.out / GRASPS_FILE).unlink(missing_ok=True)
        grasps = training_grasps(
            args.dataset, args.out, args.stages, not args.no_progress, prof.policy.cloud_points
        )
    except (ValueError, RuntimeError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(describe(grasps))
    return run_bc_training("seqdiffuser", prof.policy, train_cfg, grasps, args)


if __name__ == "__main__":
    sys.exit(main())
