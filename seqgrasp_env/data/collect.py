"""Algorithm 1: collect expert demonstrations stage by stage, resumably, over worker processes.

    python -m seqgrasp_env.data.collect --stage 1 --trials 10 --workers 2 --seed 0 --out data/demos
    python -m seqgrasp_env.data.collect --stage 2 --trials 10 --workers 2 --seed 0 --out data/demos

For stage i, every (object b, OS k, trial n) is one job with a fixed id and seed. Stage 1 starts
from the home pose; stage i > 1 resumes from the final state of a successful stage i-1 episode
(picked by the job seed among those whose history does not hold k; jobs with no such state are
skipped, as Algorithm 1 skips k in h_{i-1}). Every finished job writes one file
``<out>/stage<i>/<job>.npz`` atomically (temporary file + rename), successful or not, so a run
killed with SIGKILL and restarted loses no completed episode and repeats none: done jobs are
skipped. A summary table (stage x OS x object kind success rate) is printed and saved as
``<out>/stage<i>/summary.csv``. The file format is :mod:`seqgrasp_env.data.episode_files`;
:func:`collect_stage` runs one stage from Python (the bank builder uses it).
"""

from __future__ import annotations

import csv
from collections import defaultdict
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Literal

import gymnasium as gym
import mujoco
import numpy as np
import tyro
from tqdm import tqdm

from seqgrasp_env.cli import fail
from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.expert import execute, plan_for_env, scripted_actions
from seqgrasp_env.objects import OBJECT_NAMES, get_object
from seqgrasp_env.opposition import MAX_STAGES, OPPOSITION_SPACES
from seqgrasp_env.state import StageState, starts_for_os


def job_id(stage: int, obj: str, os_: str, trial: int) -> str:
    return f"s{stage}_{obj}_{os_}_{trial:04d}"


#: Collection seeds start here, above the evaluation seeds of ``modex_policies.evaluation.protocol``
#: (100000 + ...), so no evaluation start is ever a training start.
SEED_OFFSET = 1 << 20


def job_seed(seed: int, stage: int, index: int) -> int:
    raw = int(np.random.SeedSequence([seed, stage, index]).generate_state(1)[0])
    return SEED_OFFSET + raw % ((1 << 31) - SEED_OFFSET)


def run_job(args: tuple) -> tuple[str, bool]:
    """Worker: run one expert episode and write its file. Returns (job id, success)."""
    out_dir, stage, obj, os_, trial, seed, init = args
    env = _worker_env()
    options = {"stage": stage, "opposition": os_, "object": obj}
    if init is not None:
        options["init_state"] = StageState.from_dict(init)
    traj = record_expert_episode(env, seed, options)
    success = bool(traj["infos"][-1]["is_success"])
    # The end of a successful stage i < 3 starts stage i + 1; stage 3 has no successor.
    final = env.unwrapped.stage_state() if success and stage < MAX_STAGES else None
    name = job_id(stage, obj, os_, trial)
    ef.write_episode(
        out_dir, stage, name, ef.episode_arrays(stage, obj, os_, seed, traj, final=final, init=init)
    )
    return name, success


def record_expert_episode(env, seed: int, options: dict) -> dict:
    """Run the expert and keep observations, actions, rewards, infos and, per step, the full
    MuJoCo integration state (``mj_getState(mjSTATE_INTEGRATION)``) that restores the step."""
    base = env.unwrapped
    m = base.physics.model
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    buf = np.zeros(mujoco.mj_stateSize(m, spec))

    def state() -> np.ndarray:
        mujoco.mj_getState(m, base.physics.data, buf, spec)
        return buf.copy()

    obs, info = env.reset(seed=seed, options=options)
    traj = {
        "observations": [obs],
        "actions": [],
        "rewards": [],
        "infos": [info],
        "states": [state()],
        "planner_error": "",
        # what the arm's ctrl in mj_state means (pose target with the in-model OSC, torques
        # with the Python one): a replay must use the same actuation
        "arm_actuation": base.physics.arm_actuation,
        # which sensor rendered the clouds: a policy must be evaluated with the same one
        "point_cloud_cameras": base.sensor.config.cameras,
    }
    try:
        plan, start = plan_for_env(env)
    except ValueError as exc:  # no grasp exists, e.g. both clamp fingers already busy
        traj["planner_error"] = str(exc)
        return traj

    def keep(k, a, obs, r, info):
        traj["observations"].append(obs)
        traj["actions"].append(a)
        traj["rewards"].append(r)
        traj["infos"].append(info)
        traj["states"].append(state())

    execute(env, scripted_actions(plan, start), keep)
    return traj


_ENV = None


def _worker_env():
    global _ENV
    if _ENV is None:
        _ENV = gym.make("SeqGrasp-v0")
    return _ENV


def plan_jobs(stage: int, trials: int, seed: int, out: Path) -> list[tuple]:
    """All jobs of Algorithm 1 for this stage, minus those already on disk."""
    starts: list[StageState] = []
    if stage > 1:
        starts = ef.final_states(ef.stage_dir(out, stage - 1))
        if not starts:
            raise SystemExit(
                f"no successful stage-{stage - 1} episodes in {out}; collect them first"
            )
    done = ef.done_names(out, stage)
    jobs, index = [], 0
    for obj in OBJECT_NAMES:
        for os_ in OPPOSITION_SPACES:
            for n in range(trials):
                index += 1
                s = job_seed(seed, stage, index)
                init = None
                if stage > 1:
                    pool = starts_for_os(starts, os_)
                    if not pool:
                        continue  # Algorithm 1: f_k in h_{i-1} -> skip
                    init = pool[s % len(pool)].to_dict()
                if job_id(stage, obj, os_, n) in done:
                    continue
                jobs.append((str(out), stage, obj, os_, n, s, init))
    return jobs


def trial_records(stage_dir: Path) -> list[dict]:
    """One pass over a stage folder: OS, object kind, OS sequence and success of each trial."""
    records = []
    for f in ef.list_files(stage_dir):
        d = ef.read_header(f)
        records.append(
            {
                "os": str(d["opposition"]),
                "kind": get_object(str(d["object"])).kind,
                "sequence": ef.format_sequence(ef.episode_sequence(d)),
                "success": bool(d["success"]),
            }
        )
    return records


def _rates(records: list[dict], *keys: str) -> list[dict]:
    """Success counts and rate grouped by ``keys``, sorted by them."""
    counts: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])
    for r in records:
        c = counts[tuple(r[k] for k in keys)]
        c[0] += int(r["success"])
        c[1] += 1
    return [
        {**dict(zip(keys, group, strict=True)), "success": s, "trials": n, "rate": s / n}
        for group, (s, n) in sorted(counts.items())
    ]


def summarize(records: list[dict]) -> list[dict]:
    """Success rate per (OS, object kind) of a stage's :func:`trial_records`."""
    return _rates(records, "os", "kind")


def sequence_table(records: list[dict]) -> list[dict]:
    """Success per full OS sequence (history -> OS) of a stage's :func:`trial_records`."""
    return _rates(records, "sequence")


def write_report(out: Path) -> tuple[str, dict[int, list[dict]]]:
    """Markdown tables of every collected stage (OS x object kind, and per OS sequence), saved
    as ``<out>/summary.md``. Returns the text and each stage's :func:`trial_records`."""
    lines = ["# Expert success (Algorithm 1)", ""]
    all_records: dict[int, list[dict]] = {}
    for stage in (1, 2, 3):
        records = trial_records(ef.stage_dir(out, stage))
        if not records:
            continue
        all_records[stage] = records
        rows = summarize(records)
        kinds = sorted({r["kind"] for r in rows})
        lines += [
            f"## Stage {stage}",
            "",
            "| OS | " + " | ".join(kinds) + " | all |",
            "|---|" + "---|" * (len(kinds) + 1),
        ]
        for os_ in OPPOSITION_SPACES:
            cells, tot = [], [0, 0]
            for k in kinds:
                r = next((r for r in rows if r["os"] == os_ and r["kind"] == k), None)
                cells.append(f"{r['success']}/{r['trials']}" if r else "-")
                if r:
                    tot[0] += r["success"]
                    tot[1] += r["trials"]
            all_cell = f"{tot[0]}/{tot[1]} ({100 * tot[0] / tot[1]:.0f} %)" if tot[1] else "-"
            lines.append(f"| {os_} | " + " | ".join(cells) + f" | {all_cell} |")
        total = sum(r["success"] for r in rows)
        lines += ["", f"successful trajectories: {total} of {sum(r['trials'] for r in rows)}", ""]
        if stage > 1:
            lines += ["| sequence | success | trials | rate |", "|---|---|---|---|"]
            for r in sequence_table(records):
                lines.append(
                    f"| {r['sequence']} | {r['success']} | {r['trials']} | "
                    f"{100 * r['rate']:.0f} % |"
                )
            lines.append("")
    text = "\n".join(lines)
    (out / "summary.md").write_text(text)
    return text, all_records


def collect_stage(
    out: str | Path, stage: int, trials: int, seed: int, workers: int = 2, progress: bool = True
) -> list[dict]:
    """Run (or resume) Algorithm 1's stage ``stage`` into the collection folder ``out``, then
    write ``<out>/summary.md`` and ``<out>/stage<i>/summary.csv``. Returns the stage's
    :func:`summarize` rows. ``progress``: print the job count and a progress bar."""
    out = Path(out)
    ef.stage_dir(out, stage).mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(stage, trials, seed, out)
    if progress:
        print(f"stage {stage}: {len(jobs)} jobs to run")
    if jobs:
        if workers > 1:
            with get_context("spawn").Pool(workers) as pool:
                for _ in tqdm(
                    pool.imap_unordered(run_job, jobs), total=len(jobs), disable=not progress
                ):
                    pass
        else:
            for job in tqdm(jobs, disable=not progress):
                run_job(job)
    _, records = write_report(out)
    rows = summarize(records.get(stage, []))
    with open(ef.stage_dir(out, stage) / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["os", "kind", "success", "trials", "rate"])
        w.writeheader()
        w.writerows(rows)
    return rows


@dataclass(frozen=True)
class CollectConfig:
    """Collect expert demonstrations (Algorithm 1)."""

    stage: Literal[1, 2, 3] | None = None
    """stage to collect (stage i > 1 starts from the successful stage i-1 episodes in --out)"""
    report: bool = False
    """only print and save the success tables of --out (summary.md)"""
    trials: int = 10
    """N trials per (object, OS)"""
    workers: int = 2
    """worker processes (1: run in this process)"""
    seed: int = 0
    """seed of the job seeds"""
    out: str = "data/demos"
    """collection folder"""


def main(argv=None) -> None:
    args = tyro.cli(CollectConfig, args=argv, prog="python -m seqgrasp_env.data.collect")
    out = Path(args.out)
    if args.report:
        print(write_report(out)[0])
        return
    if args.stage is None:
        fail("--stage is required (or --report)")
    rows = collect_stage(out, args.stage, args.trials, args.seed, args.workers)
    print(f"{'OS':<5}{'kind':<10}{'success':>8}{'trials':>8}{'rate':>8}")
    for r in rows:
        print(f"{r['os']:<5}{r['kind']:<10}{r['success']:>8}{r['trials']:>8}{r['rate']:>8.2f}")
    total = sum(r["success"] for r in rows)
    print(f"stage {args.stage}: {total} successful of {sum(r['trials'] for r in rows)}")


if __name__ == "__main__":
    main()
