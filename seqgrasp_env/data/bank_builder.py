"""Build the stage-2/3 init-state bank (:class:`seqgrasp_env.bank.InitStateBank`) offline.

From a collection folder of the collector (Algorithm 1's output):

    python -m seqgrasp_env.data.bank_builder --from-dataset data/demos --per-history 25 \\
        --seed 0 --out PATH

or by running the collector first (stages 1 and 2 into ``--work``, resumable), then the same:

    python -m seqgrasp_env.data.bank_builder --from-expert --trials 1 --work data/bank_demos \\
        --per-history 25 --seed 0 --out PATH

The evaluation bank (``seqgrasp_env/assets/eval_states.npz``, what ``modex_policies.evaluate``
starts stages 2 and 3 from), from expert chains of its own seed range, never from training data:

    python -m seqgrasp_env.data.bank_builder --for-evaluation --trials 40 --per-history 25 \
        --seed 0 --out seqgrasp_env/assets/eval_states.npz --overwrite-packaged

``--out`` is required. The packaged bank (``seqgrasp_env/assets/init_states.npz``, what
``gym.make("SeqGrasp-v0", stage=2)`` uses) is only overwritten with ``--overwrite-packaged``.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import tyro
from tqdm import tqdm

from seqgrasp_env.bank import InitStateBank, default_bank_path, default_eval_bank_path
from seqgrasp_env.cli import fail
from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.data.collect import _worker_env, collect_stage
from seqgrasp_env.expert import run_expert_episode
from seqgrasp_env.objects import OBJECT_NAMES
from seqgrasp_env.opposition import OPPOSITION_SPACES
from seqgrasp_env.protocol import FEASIBLE_STAGE2, FEASIBLE_STAGE3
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


def from_expert(
    work: str | os.PathLike,
    trials: int,
    per_history: int,
    seed: int,
    workers: int = 2,
    progress: bool = True,
) -> InitStateBank:
    """Collect stages 1 and 2 with the collector (``trials`` per object and OS, resuming what
    ``work`` already holds), then :func:`from_dataset` on that folder."""
    for stage in (1, 2):
        collect_stage(work, stage, trials, seed, workers, progress)
    return from_dataset(work, per_history, seed)


#: Seeds of the evaluation bank's own collection: from 2**31 on, above every training-collection
#: seed (``collect.job_seed``: 2**20 .. 2**31 - 1) and the policy evaluation seeds (100000 on),
#: so no evaluation start state is ever a training start state.
EVAL_BANK_SEED_BASE = 1 << 31
#: Fewest start states per (history) the evaluation bank accepts.
MIN_PER_HISTORY = 10


def eval_bank_seed(seed: int, stage: int, index: int) -> int:
    raw = int(np.random.SeedSequence([seed, stage, index, 0xE7A1]).generate_state(1)[0])
    return EVAL_BANK_SEED_BASE + raw % (1 << 30)


def _eval_job(args: tuple) -> tuple[tuple, dict | None]:
    """Worker: one expert episode from ``init`` (None: stage 1); the final state if it succeeded."""
    key, stage, os_, seed, init = args
    env = _worker_env()
    rng = np.random.default_rng(seed)
    options = {
        "stage": stage,
        "opposition": os_,
        "object": OBJECT_NAMES[int(rng.integers(len(OBJECT_NAMES)))],
    }
    if init is not None:
        options["init_state"] = StageState.from_dict(init)
    try:
        result = run_expert_episode(env, seed=seed, options=options)
    except ValueError:  # the planner refuses: no start state from this trial
        return key, None
    return key, env.unwrapped.stage_state().to_dict() if result["success"] else None


def from_sequences(
    per_history: int,
    trials: int,
    seed: int = 0,
    workers: int = 2,
    progress: bool = True,
    min_per_history: int = MIN_PER_HISTORY,
) -> InitStateBank:
    """The evaluation bank: for every history the feasible protocol draws
    (:mod:`seqgrasp_env.protocol`), ``trials`` expert chains with seeds of their own range
    (:data:`EVAL_BANK_SEED_BASE`), keeping at most ``per_history`` successful final states.

    Stage-2 starts: stage-1 grasps with each OS (target object drawn by the seed). Stage-3 starts:
    for each stage-2 pair (h1, h2) of the feasible list (every ordered pair but the ring twice,
    which never succeeds; a superset of the feasible stage-3 histories, so the ``all`` protocol
    draws from every history a stage-2 grasp can end with), an h2 grasp from a kept (h1,) state
    (drawn by the seed). Raises if a history ends with fewer than ``min_per_history`` states
    (default 10). ``workers <= 1`` runs in this process."""
    jobs, index = _stage1_jobs(trials, seed)
    stage2 = _keep(_run_jobs(jobs, workers, progress), per_history)
    jobs, index = _stage2_jobs(stage2, trials, seed, index)
    stage3 = _keep(_run_jobs(jobs, workers, progress), per_history)
    short = _short_histories(stage2, stage3, min_per_history)
    if short:
        raise RuntimeError(
            f"histories with fewer than {min_per_history} evaluation start "
            f"states: {short}; raise --trials"
        )
    states = [st for group in (stage2, stage3) for key in sorted(group) for st in group[key]]
    return InitStateBank(states, source=f"from_sequences(seed={seed}, trials={trials})")


def _run_jobs(jobs: list[tuple], workers: int, progress: bool) -> list[tuple]:
    """:func:`_eval_job` over ``jobs``, results in job order (so the bank does not depend on
    worker timing); ``workers <= 1`` runs in this process."""
    if workers <= 1:
        return [_eval_job(j) for j in tqdm(jobs, disable=not progress, desc="eval bank")]
    with get_context("spawn").Pool(workers) as pool:
        it = pool.imap(_eval_job, jobs, chunksize=1)
        return list(tqdm(it, total=len(jobs), disable=not progress, desc="eval bank"))


def _keep(results: list[tuple], per_history: int) -> dict[tuple, list[StageState]]:
    """The first ``per_history`` successful final states per history key."""
    out: dict[tuple, list[StageState]] = {}
    for key, final in results:
        if final is not None and len(out.setdefault(key, [])) < per_history:
            out[key].append(StageState.from_dict(final))
    return out


def _stage1_jobs(trials: int, seed: int) -> tuple[list[tuple], int]:
    """Stage-1 chains: ``trials`` grasps with each OS from the home pose. Returns the jobs and
    the last job index (the stage-2 jobs number on from it)."""
    index = 0
    jobs = []
    for os_ in OPPOSITION_SPACES:
        for _ in range(trials):
            index += 1
            jobs.append(((os_,), 1, os_, eval_bank_seed(seed, 1, index), None))
    return jobs, index


def _stage2_jobs(
    stage2: dict[tuple, list[StageState]], trials: int, seed: int, index: int
) -> tuple[list[tuple], int]:
    """Stage-2 chains: for each feasible (h1, h2), ``trials`` h2 grasps from kept (h1,) states
    (drawn by the job seed), job indices on from ``index``."""
    jobs = []
    for h1, h2 in FEASIBLE_STAGE2:
        starts = stage2.get((h1,), [])
        if not starts:
            raise RuntimeError(f"no successful stage-1 {h1} grasp for the evaluation bank")
        for _ in range(trials):
            index += 1
            s = eval_bank_seed(seed, 2, index)
            jobs.append(((h1, h2), 2, h2, s, starts[s % len(starts)].to_dict()))
    return jobs, index


def _short_histories(
    stage2: dict[tuple, list[StageState]],
    stage3: dict[tuple, list[StageState]],
    min_per_history: int,
) -> dict[tuple, int]:
    """History -> state count, for the histories with fewer than ``min_per_history`` states."""
    short = {
        k: len(stage3.get(k, []))
        for k in sorted({q[:2] for q in FEASIBLE_STAGE3})
        if len(stage3.get(k, [])) < min_per_history
    }
    short.update(
        {
            (o,): len(stage2.get((o,), []))
            for o in OPPOSITION_SPACES
            if len(stage2.get((o,), [])) < min_per_history
        }
    )
    return short


def is_packaged(path: str | os.PathLike) -> bool:
    """Whether ``path`` is one of the banks shipped with the package (training or evaluation)."""
    return Path(path).resolve() in (
        default_bank_path().resolve(),
        default_eval_bank_path().resolve(),
    )


@dataclass(frozen=True)
class BankBuilderConfig:
    """Build the stage-2/3 init-state bank from one of --from-dataset, --from-expert or
    --for-evaluation."""

    out: str
    """bank file to write"""
    from_dataset: str | None = None
    """collection folder (data/demos): take the final states from it"""
    from_expert: bool = False
    """collect stages 1 and 2 into --work first, then take them from there"""
    for_evaluation: bool = False
    """the evaluation bank: expert chains for every feasible history, seeds from 2**31 on"""
    per_history: int = 25
    """states kept per OS history"""
    seed: int = 0
    """seed of the draw and of the expert episodes"""
    trials: int = 1
    """trials per (object, OS) and stage (--from-expert), chains per history (--for-evaluation)"""
    workers: int = 2
    """worker processes, with --from-expert or --for-evaluation"""
    work: str | None = None
    """collection folder of --from-expert (kept, resumable); default: a deleted temporary one"""
    overwrite_packaged: bool = False
    """allow --out to be a packaged bank (seqgrasp_env/assets/{init,eval}_states.npz)"""

    def __post_init__(self) -> None:
        sources = [self.from_dataset is not None, self.from_expert, self.for_evaluation]
        if sum(sources) != 1:
            raise ValueError(
                "give exactly one of --from-dataset DIR, --from-expert, --for-evaluation"
            )


def build_bank(args: BankBuilderConfig) -> InitStateBank:
    """The bank the config asks for (not yet saved)."""
    if args.from_dataset is not None:
        return from_dataset(args.from_dataset, args.per_history, args.seed)
    if args.for_evaluation:
        return from_sequences(args.per_history, args.trials, args.seed, args.workers)
    if args.work is not None:
        return from_expert(args.work, args.trials, args.per_history, args.seed, args.workers)
    with tempfile.TemporaryDirectory(prefix="seqgrasp-bank-") as work:
        return from_expert(work, args.trials, args.per_history, args.seed, args.workers)


def main(argv=None) -> None:
    args = tyro.cli(BankBuilderConfig, args=argv, prog="python -m seqgrasp_env.data.bank_builder")
    if is_packaged(args.out) and not args.overwrite_packaged:
        fail(
            f"--out {args.out} is a packaged init-state bank (the training bank, which "
            "every gym.make('SeqGrasp-v0', stage>1) uses, or the evaluation bank of "
            "modex_policies.evaluate); write elsewhere or pass --overwrite-packaged"
        )
    bank = build_bank(args)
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
