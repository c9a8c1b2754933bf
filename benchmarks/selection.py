"""``python -m benchmarks.selection``: automatic OS and grasp-order selection, measured in
full-sequence mode against a uniformly random valid choice and the best fixed sequence.

    python -m benchmarks.selection --out runs/selection            # expert, 3 x 70 per arm
    python -m benchmarks.selection --out runs/selection --method modex-bc \\
        --checkpoint checkpoints/modex_bc_cpu.safetensors

Trial ``t`` of evaluation seed ``s`` (env seed ``SELECTION_START_SEED + 1000 s + t``, a range of
its own) draws three distinct catalogue objects from that seed. Each object is shown alone to
the depth camera (:class:`~modex_policies.selection.perception.Surveyor`, survey seeds
``SELECTION_SURVEY_SEED ..``) and classified from its cloud; then three arms plan the episode
from the same objects:

* ``selector``: :class:`~modex_policies.selection.selector.RateSelector` on the estimated
  objects (kinds and sizes from the clouds), its rates fit on the expert collections;
* ``random``: a uniformly random valid plan (order and feasible sequence), seeded by the trial;
* ``fixed``: the best fixed sequence by the same training-side rates, objects in drawn order.

Every arm plays its plan in SeqGrasp-Sequence-v0 (sequential spawn) with the same env seed, so
the comparison is paired by object set. The report gives, per arm, the % of episodes with >= 1,
2, 3 objects held (mean ± std over seeds, pooled Wilson 95 %), and the paired difference of
3-object success (selector minus each other arm) with a paired bootstrap 95 % interval.
Nothing here is fit on these seeds: the rates come from the Algorithm-1 collections, the
estimator from its own survey range, the fixed sequence from the rates. Rows are cached like
the tables' (``OUT/cache``), so a killed run resumes.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from modex_policies.core.registry import get_method
from modex_policies.core.shipped import checkpoint_path
from modex_policies.evaluation.cache import cached_evaluation, package_context
from modex_policies.evaluation.guards import check_writable
from modex_policies.evaluation.sequences import (
    SequenceSpec,
    held_stats,
    run_sequence_trials,
    sequence_spec_id,
)
from modex_policies.evaluation.stats import paired_bootstrap
from modex_policies.selection.perception import SURVEY_FIT_SEED, ObjectEstimator, Surveyor
from modex_policies.selection.selector import (
    FixedSequenceSelector,
    RandomSelector,
    RateSelector,
    SuccessRates,
)
from seqgrasp_env.npzio import atomic_write_bytes
from seqgrasp_env.objects import OBJECT_NAMES, get_object
from seqgrasp_env.outputs import OutputBusyError, OutputLock
from seqgrasp_env.sequence import DEFAULT_HOLD_STEPS

#: Env seeds of the selection trials (outside every other range: stage-wise evaluation 100000..,
#: full sequence 300000.., survey fit 600000.., expert collections 2**20..).
SELECTION_START_SEED = 400_000
#: Survey clouds of the trials' objects: ``SELECTION_SURVEY_SEED + 10 (1000 s + t) + i``.
SELECTION_SURVEY_SEED = 500_000
ARMS = ("selector", "random", "fixed")
#: Evaluation seeds 0..9 keep every survey seed below the estimator's fit range.
MAX_SEEDS = 10
BOOTSTRAP = 10_000


def draw_objects(env_seed: int, k: int = 3) -> list[str]:
    """``k`` distinct catalogue objects of a trial, drawn from its env seed."""
    rng = np.random.default_rng([env_seed, 0x0B5])
    return [OBJECT_NAMES[i] for i in rng.choice(len(OBJECT_NAMES), size=k, replace=False)]


def plan_trials(seeds, per_seed: int, estimator, rates) -> tuple[dict[str, list], list[dict]]:
    """The specs of every arm and one record per trial (objects, estimates, plans)."""
    selector, fixed = RateSelector(rates), FixedSequenceSelector(rates.best_fixed_sequence())
    specs: dict[str, list] = {a: [] for a in ARMS}
    records = []
    surveyor = Surveyor()
    try:
        for s in seeds:
            for t in range(per_seed):
                env_seed = SELECTION_START_SEED + 1000 * s + t
                objects = draw_objects(env_seed)
                estimates = [
                    estimator.estimate(
                        surveyor.cloud(o, SELECTION_SURVEY_SEED + 10 * (1000 * s + t) + i)
                    )
                    for i, o in enumerate(objects)
                ]
                plans = {
                    "selector": selector.plan(estimates),
                    "random": RandomSelector([env_seed, 0x4A4D]).plan(objects),
                    "fixed": fixed.plan(objects),
                }
                for arm, plan in plans.items():
                    specs[arm].append(
                        SequenceSpec(
                            s,
                            t,
                            env_seed,
                            ">".join(plan.sequence),
                            ">".join(objects[i] for i in plan.order),
                        )
                    )
                records.append(
                    {
                        "seed": s,
                        "trial": t,
                        "env_seed": env_seed,
                        "objects": objects,
                        "estimated": [e.name for e in estimates],
                        **{
                            f"plan_{a}": specs[a][-1].sequence + " / " + specs[a][-1].targets
                            for a in ARMS
                        },
                        "selector_score": plans["selector"].score,
                    }
                )
    finally:
        surveyor.close()
    return specs, records


def summarize(results: dict[str, Any], records: list[dict], seeds) -> dict[str, Any]:
    ok = {a: r for a, r in results.items() if r.status == "ok"}
    summary: dict[str, Any] = {"arms": {}, "paired": {}}
    for arm, r in ok.items():
        summary["arms"][arm] = {f"held_{k}": held_stats(r.rows, seeds, k) for k in (1, 2, 3)}
    if "selector" in ok:
        sel = [row["stages_completed"] >= 3 for row in ok["selector"].rows]
        for arm in ("random", "fixed"):
            if arm in ok:
                other = [row["stages_completed"] >= 3 for row in ok[arm].rows]
                summary["paired"][arm] = paired_bootstrap(sel, other, BOOTSTRAP)
    objs = [
        (o, e) for rec in records for o, e in zip(rec["objects"], rec["estimated"], strict=True)
    ]
    summary["estimator"] = {
        "objects": len(objs),
        "exact": float(np.mean([o == e for o, e in objs])) if objs else float("nan"),
        "kind": float(np.mean([get_object(o).kind == get_object(e).kind for o, e in objs]))
        if objs
        else float("nan"),
    }
    return summary


def report_lines(method_title, results, summary, seeds, per_seed, fixed_sequence, wall_s):
    """``selection.md``: per arm the % with >= k held, the paired differences, the estimator."""
    lines = [
        f"# OS and grasp-order selection: {method_title} in SeqGrasp-Sequence-v0",
        "",
        f"{len(seeds)} seeds x {per_seed} sequences per arm (env seeds "
        f"{SELECTION_START_SEED} + 1000 s + t), the same three objects per trial in every arm; "
        f"% of episodes with at least k objects grasped and held (mean ± std over seeds, "
        "pooled Wilson 95 %).",
        "",
        "| arm | >= 1 held | >= 2 held | >= 3 held | episodes |",
        "|---|---|---|---|---|",
    ]
    labels = {
        "selector": "selector (estimated objects, expert rates)",
        "random": "uniformly random valid plan",
        "fixed": f"best fixed sequence ({fixed_sequence})",
    }
    for arm in ARMS:
        r = results.get(arm)
        if r is None or r.status != "ok":
            lines.append(f"| {labels[arm]} | {getattr(r, 'status', 'not run')} | | | |")
            continue
        cells = [summary["arms"][arm][f"held_{k}"] for k in (1, 2, 3)]
        text = " | ".join(
            f"{c['mean']:.1f} ± {c['std']:.1f} [{c['wilson_lo']:.0f}-{c['wilson_hi']:.0f}]"
            for c in cells
        )
        lines.append(f"| {labels[arm]} | {text} | {len(r.rows)} |")
    lines += [
        "",
        "Paired difference of 3-object success, selector minus arm (percentage points, "
        f"bootstrap 95 % over trials, {BOOTSTRAP} resamples):",
        "",
    ]
    for arm, d in summary["paired"].items():
        lines.append(f"- vs {labels[arm]}: {d['diff']:+.1f} [{d['lo']:+.1f}, {d['hi']:+.1f}]")
    est = summary["estimator"]
    if not est["objects"]:  # no arm has rows: nothing was estimated
        return lines + ["", "No trial ran: no object estimates.", ""]
    return lines + [
        "",
        f"Object estimates from the survey clouds: {100 * est['exact']:.1f} % exact "
        f"catalogue object, {100 * est['kind']:.1f} % right kind ({est['objects']} objects).",
        "",
        *([f"Wall time of the runs here: {wall_s:.0f} s.", ""] if wall_s is not None else []),
    ]


@dataclass
class SelectionCommand:
    """Automatic OS and grasp-order selection against a random valid plan and the best fixed
    sequence, in full-sequence mode."""

    out: Path = Path("runs/selection")
    """Output folder (selection.md, selection.json, cache/)."""
    method: str = "expert"
    """The registered method that plays the plans."""
    checkpoint: Path | None = None
    """Its checkpoint (methods loaded from one): a file or a shipped checkpoint's name."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Evaluation seeds (0..9)."""
    per_seed: int = 70
    """Sequences per seed and arm (3 x 70 >= 200)."""
    workers: int = 2
    """Worker processes of the full-sequence runner."""
    rates: Path | None = None
    """Success-rate file (default: the shipped one)."""

    def __post_init__(self) -> None:
        if not 1 <= self.per_seed < 1000:
            raise SystemExit(f"--per-seed must be in 1..999 (the seed block), got {self.per_seed}")
        if not all(0 <= s < MAX_SEEDS for s in self.seeds):
            raise SystemExit(
                f"--seeds must be in 0..{MAX_SEEDS - 1}: larger ones would reach the "
                f"estimator's fit range (survey seeds {SELECTION_SURVEY_SEED} + "
                f"10 (1000 s + t) + i stay below {SURVEY_FIT_SEED})"
            )


def run_arms(
    method: str, checkpoint: Path | None, specs: dict[str, list], workers: int, cache_dir: Path,
    log=print,
) -> dict[str, Any]:  # fmt: skip
    """Every arm's rows, through the row cache."""

    def run(factory, todo, on_row):
        run_sequence_trials(factory, todo, workers, on_row)

    results = {}
    for arm in ARMS:
        context = {
            **package_context(),
            "kind": f"sel-{arm}",
            "env_id": "SeqGrasp-Sequence-v0",
            "hold_steps": DEFAULT_HOLD_STEPS,
        }
        results[arm] = cached_evaluation(
            method, checkpoint, f"selection: {arm}", context, specs[arm],
            sequence_spec_id, run, cache_dir, log,
        )  # fmt: skip
    return results


def run_selection(
    method: str, checkpoint: Path | None, seeds, per_seed: int, workers: int, cache_dir: Path,
    rates: Path | None = None, log=print,
) -> tuple[dict[str, Any], list[dict], str]:  # fmt: skip
    """Plan every trial and play every arm: ``(results by arm, trial records, the fixed
    sequence)``. Each row carries its trial's objects and the estimates from their clouds, so
    the rows alone rebuild the report (:func:`records_from_rows`)."""
    loaded = SuccessRates.load(rates)
    specs, records = plan_trials(seeds, per_seed, ObjectEstimator.fit_from_env(), loaded)
    results = run_arms(method, checkpoint, specs, workers, cache_dir, log)
    by_trial = {(rec["seed"], rec["trial"]): rec for rec in records}
    for r in results.values():
        for row in r.rows:
            rec = by_trial[(row["seed"], row["trial"])]
            row.update(objects=rec["objects"], estimated=rec["estimated"])
    return results, records, "->".join(loaded.best_fixed_sequence())


def records_from_rows(results: dict[str, Any]) -> list[dict]:
    """The trial records :func:`summarize` reads (objects and their estimates), from the rows
    of any arm (every arm plays the same trials)."""
    rows = next((r.rows for r in results.values() if r.rows), [])
    return [{"objects": row["objects"], "estimated": row["estimated"]} for row in rows]


def selection_report(method_title: str, results: dict[str, Any], seeds, wall_s=None) -> str:
    """``selection.md`` from the arms' rows alone (a live run and a rebuilt one read alike)."""
    rows = next((r.rows for r in results.values() if r.rows), [])
    per_seed = len({(row["seed"], row["trial"]) for row in rows}) // max(len(seeds), 1)
    fixed_rows = results.get("fixed")
    fixed = (
        fixed_rows.rows[0]["sequence"].replace(">", "->") if fixed_rows and fixed_rows.rows else "?"
    )
    summary = summarize(results, records_from_rows(results), seeds)
    return "\n".join(report_lines(method_title, results, summary, seeds, per_seed, fixed, wall_s))


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.cli(SelectionCommand, args=argv, prog="python -m benchmarks.selection")
    try:
        check_writable(cmd.out, "folder", "--out")  # before the plans and trials, not after
        if cmd.checkpoint is not None:  # a shipped name -> its file
            cmd.checkpoint = checkpoint_path(cmd.checkpoint)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        with OutputLock(cmd.out):  # a second run into this folder is refused, not mixed in
            return run(cmd)
    except OutputBusyError as e:
        print(f"error: --out {e}", file=sys.stderr)
        return 2


def run(cmd: SelectionCommand) -> int:
    """Plan, play every arm and write the report; the exit status (1: an arm failed)."""
    t0 = time.perf_counter()
    results, records, fixed = run_selection(
        cmd.method, cmd.checkpoint, cmd.seeds, cmd.per_seed, cmd.workers, cmd.out / "cache",
        cmd.rates,
    )  # fmt: skip
    summary = summarize(results, records, cmd.seeds)
    title = get_method(cmd.method).title
    text = selection_report(title, results, cmd.seeds, time.perf_counter() - t0)
    atomic_write_bytes(cmd.out / "selection.md", text.encode())
    lines = text.splitlines()
    record = {
        "summary": summary,
        "fixed_sequence": fixed,
        "seeds": list(cmd.seeds),
        "per_seed": cmd.per_seed,
        "records": records,
    }
    text = json.dumps(record, indent=1, default=float) + "\n"
    atomic_write_bytes(cmd.out / "selection.json", text.encode())
    print("\n".join(lines))
    return 0 if all(r.status == "ok" for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
