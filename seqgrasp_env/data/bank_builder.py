"""Build the stage-2/3 init-state bank (:class:`seqgrasp_env.bank.InitStateBank`) offline.

From a collection folder of the collector (Algorithm 1's output):

    python -m seqgrasp_env.data.bank_builder --from-dataset data/demos --per-history 25 \\
        --seed 0 --out PATH

or by running the collector first (stages 1 and 2 into ``--work``, resumable), then the same:

    python -m seqgrasp_env.data.bank_builder --from-expert --trials 1 --work data/bank_demos \\
        --per-history 25 --seed 0 --out PATH

``--out`` is required. The packaged bank (``seqgrasp_env/assets/init_states.npz``, what
``gym.make("SeqGrasp-v0", stage=2)`` uses) is only overwritten with ``--overwrite-packaged``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np

from seqgrasp_env.bank import InitStateBank, default_bank_path
from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.state import StageState


def from_dataset(root: str | os.PathLike, per_history: int, seed: int) -> InitStateBank:
    """Final states of successful stage-1/2 episodes of a collection folder (Algorithm 1's
    output), at most ``per_history`` per OS history, drawn with ``seed``."""
    rng = np.random.default_rng(seed)
    chosen: list[StageState] = []
    for stage in (1, 2):
        groups: dict[tuple, list[StageState]] = {}
        for st in ef.final_states(ef.stage_dir(root, stage)):
            groups.setdefault(tuple(st.history), []).append(st)
        for key in sorted(groups):
            states = groups[key]
            idx = rng.permutation(len(states))[:per_history]
            chosen += [states[i] for i in sorted(idx)]
    if not chosen:
        raise ValueError(f"no successful stage-1/2 episodes under {root}")
    return InitStateBank(chosen, source=str(root))


def from_expert(work: str | os.PathLike, trials: int, per_history: int, seed: int,
                workers: int = 2, progress: bool = True) -> InitStateBank:
    """Collect stages 1 and 2 with the collector (``trials`` per object and OS, resuming what
    ``work`` already holds), then :func:`from_dataset` on that folder."""
    from seqgrasp_env.data.collect import collect_stage

    for stage in (1, 2):
        collect_stage(work, stage, trials, seed, workers, progress)
    return from_dataset(work, per_history, seed)


def is_packaged(path: str | os.PathLike) -> bool:
    """Whether ``path`` is the bank shipped with the package."""
    return Path(path).resolve() == default_bank_path().resolve()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Build the stage-2/3 init-state bank.")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--from-dataset", metavar="DIR",
                     help="collection folder (data/demos): take the final states from it")
    src.add_argument("--from-expert", action="store_true",
                     help="collect stages 1 and 2 into --work first, then take them from there")
    parser.add_argument("--per-history", type=int, default=25, help="states kept per OS history")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trials", type=int, default=1,
                        help="with --from-expert: trials per (object, OS) and stage")
    parser.add_argument("--workers", type=int, default=2, help="with --from-expert")
    parser.add_argument("--work", default=None,
                        help="with --from-expert: collection folder (kept, resumable); "
                             "default: a temporary folder, deleted afterwards")
    parser.add_argument("--out", required=True, help="bank file to write")
    parser.add_argument("--overwrite-packaged", action="store_true",
                        help=f"allow --out to be the packaged bank {default_bank_path()}")
    args = parser.parse_args(argv)
    if is_packaged(args.out) and not args.overwrite_packaged:
        parser.error(f"--out {args.out} is the packaged init-state bank ({default_bank_path()}), "
                     "which every gym.make('SeqGrasp-v0', stage>1) uses; write elsewhere or "
                     "pass --overwrite-packaged")
    if args.from_dataset:
        bank = from_dataset(args.from_dataset, args.per_history, args.seed)
    elif args.work is not None:
        bank = from_expert(args.work, args.trials, args.per_history, args.seed, args.workers)
    else:
        with tempfile.TemporaryDirectory(prefix="seqgrasp-bank-") as work:
            bank = from_expert(work, args.trials, args.per_history, args.seed, args.workers)
    bank.save(args.out)
    for stage in (2, 3):
        hist: dict[str, int] = {}
        for s in bank.for_stage(stage):
            key = ef.format_sequence(s.history)
            hist[key] = hist.get(key, 0) + 1
        print(f"stage {stage}: {len(bank.for_stage(stage))} states {hist}")
    print(f"wrote {args.out} ({Path(args.out).stat().st_size / 1e3:.1f} kB)")


if __name__ == "__main__":
    main()
