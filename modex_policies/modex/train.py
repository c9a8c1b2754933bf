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

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from modex_policies.core.cli import BCRunArgs, apply, parse
from modex_policies.core.train_config import TrainConfig
from modex_policies.core.training import POLICY_FILE, BCTrainer
from modex_policies.modex.config import PROFILES, ModexConfig, get_profile
from seqgrasp_env.data.dataset import load_dataset
from seqgrasp_env.data.episodes import Episode, synthetic_episodes
from seqgrasp_env.data.manifest import manifest_id, software_stack
from seqgrasp_env.npzio import atomic_write_bytes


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

    return load_dataset(dataset)  # raises ValueError on an empty or unreadable dataset


# ---- CLI -----------------------------------------------------------------------------------


@dataclass
class TrainArgs(BCRunArgs):
    """``python -m modex_policies.train``: MoDex-BC pre-training."""

    profile: Literal[tuple(sorted(PROFILES))] = "cpu"  # type: ignore[valid-type]
    """Config profile: paper (DP3 sizes), cpu (trains here), test (unit tests)."""
    dataset: str | None = None
    """Collection folder (data/demos), exported Minari dataset id (seqgrasp/expert-stage1-v0,
    seqgrasp/expert-v0 = all stages) or Minari root; or --synthetic."""
    synthetic: bool = False
    """Train on synthetic_episodes() instead of a --dataset."""
    batch_size: int | None = None
    """Samples per step (the profile's if omitted)."""
    log_every: int | None = None
    """Steps between log rows (the profile's if omitted)."""
    use_os_conditioning: Annotated[bool, tyro.conf.arg(name="os-conditioning")] = True
    """Condition the action chunk on the OS f_i (off: the ablation without it)."""
    use_history: Annotated[bool, tyro.conf.arg(name="history")] = True
    """Give the policy the grasp-history context (off: the ablation without it)."""
    prediction_type: Literal["epsilon", "sample"] | None = None
    """What the network predicts (the profile's if omitted)."""


def configs_from_args(args: TrainArgs) -> tuple[ModexConfig, TrainConfig]:
    """The profile's configs with the options given on the command line, by field name."""
    profile = get_profile(args.profile)
    return apply(profile.policy, args), apply(profile.train, args)


def write_provenance(
    out: Path, dataset, seed: int, method: str = "modex-bc", extra: dict | None = None
) -> None:
    """What this run trains on: the manifest id (seqgrasp_env.data.manifest), dataset, seed
    (and, for a fine-tune, ``extra``: its init checkpoint and reward)."""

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
    args = parse(TrainArgs, argv, "python -m modex_policies.train", __doc__)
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
    args: BCRunArgs,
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
