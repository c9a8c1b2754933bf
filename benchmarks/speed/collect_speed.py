"""Expert collection throughput: episodes/s per worker and the projected paper-size wall time.

Runs ``--episodes`` stage-1 expert episodes in one process (the per-worker rate), then the same
number split over ``--workers`` processes (the pool rate on this machine), and projects the
wall time of a paper-size collection (564 + 592 + 525 successful trajectories, paper Sec.
"Dataset Curation") from the pool rate and the measured success rates per stage.

    python -m benchmarks.speed.collect_speed [--episodes 24] [--workers 2]
"""

from __future__ import annotations

import csv
import dataclasses
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path

import tyro

from seqgrasp_env.data import collect

PAPER_SUCCESSES = {1: 564, 2: 592, 3: 525}


@dataclasses.dataclass(frozen=True)
class Config:
    """Expert collection throughput and the projected paper-size wall time."""

    episodes: int = 24
    """Stage-1 expert episodes timed (once in one process, once over the pool)."""
    workers: int = 2
    """Worker processes of the pool (spawn)."""
    success_rates: tuple[float, float, float] | None = None
    """Expert success per stage for the projection (default: stage 1 measured here, stages 2/3
    from data/demos/stage*/summary.csv)."""


def _run(jobs, workers: int) -> float:
    t0 = time.perf_counter()
    if workers == 1:
        for j in jobs:
            collect.run_job(j)
    else:
        with get_context("spawn").Pool(workers) as pool:
            list(pool.imap_unordered(collect.run_job, jobs))
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    args = tyro.cli(Config, args=argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        (out / "stage1").mkdir()
        jobs = collect.plan_jobs(1, 1, 0, out)[: args.episodes]
        t_single = _run(jobs, 1)
        for f in (out / "stage1").glob("*.npz"):
            f.unlink()
        t_pool = _run(jobs, args.workers)
        rates1 = collect.summarize(collect.trial_records(out / "stage1"))
    s1 = sum(r["success"] for r in rates1) / max(sum(r["trials"] for r in rates1), 1)
    rates = args.success_rates or [s1, *_measured_rates()]
    per_worker = len(jobs) / t_single
    pool_rate = len(jobs) / t_pool
    episodes_needed = sum(PAPER_SUCCESSES[s] / max(rates[s - 1], 1e-3) for s in (1, 2, 3))
    print(f"episodes: {len(jobs)} (stage 1)")
    print(f"1 worker : {per_worker:.2f} episodes/s ({t_single:.1f} s)")
    print(
        f"{args.workers} workers: {pool_rate:.2f} episodes/s ({t_pool:.1f} s), "
        f"speed-up {pool_rate / per_worker:.2f}x"
    )
    print(f"success rates used: stage1 {rates[0]:.2f} stage2 {rates[1]:.2f} stage3 {rates[2]:.2f}")
    print(
        f"paper-size collection (564/592/525 successes): {episodes_needed:.0f} episodes, "
        f"{episodes_needed / pool_rate / 60:.1f} min with {args.workers} workers (goal < 30 min)"
    )


def _measured_rates() -> list[float]:
    rates = []
    for stage in (2, 3):
        path = Path("data/demos") / f"stage{stage}" / "summary.csv"
        if not path.exists():
            rates.append(0.5)  # placeholder until collected; printed above
            continue
        rows = list(csv.DictReader(path.open()))
        rates.append(
            sum(int(r["success"]) for r in rows) / max(sum(int(r["trials"]) for r in rows), 1)
        )
    return rates


if __name__ == "__main__":
    main()
