"""The expert's success under the Python OSC and under the in-model OSC plugin, trial by trial.

Issue #8: "the expert's success by stage and OS on a fixed set of seeded trials, with the expert
code pinned at one commit, unchanged within noise". The expert (Algorithm 1,
:func:`seqgrasp_env.expert.run_expert_episode`) is the code of the current commit (printed in
the header); every trial runs twice, on

* ``arm_actuation="motor"``: the Python ``OperationalSpaceController`` evaluated at every physics
  step (``SeqGraspEnv._simulate``'s loop, the controller the expert was tuned on), and
* ``arm_actuation="osc_plugin"``: the same OSC_POSE law as the MuJoCo actuator plugin
  ``seqgrasp.osc`` (one ``mj_step(m, d, 25)`` per control step, the default),

both ``gym.make("SeqGrasp-v0", point_cloud=False, scene_config=SceneConfig(arm_actuation=...))``,
so only the controller differs. Trials:

* stage 1: every object of ``OBJECT_NAMES`` x every OS x ``--seeds`` seeds;
* stages 2 and 3: start states of the bundled init-state bank; for each OS, the banked states
  whose history lacks the OS, at most ``--per-pair`` per (history, OS) (a seeded draw without
  replacement when there are more); the target object is drawn by the env from the trial seed.

Every seed comes from ``np.random.SeedSequence(ENTROPY, spawn_key=<the trial's identity>)`` and
skips the evaluation range 100000-130000, so a trial's seed depends on what the trial is, not on
how many trials there are or in which order they run. Each env reset is seeded (and
``mj_resetData`` clears the physics), so a trial's outcome does not depend on which worker ran
it or what ran before it there. A trial the planner refuses (``ValueError``) is a failure under
both controllers and is listed.

Output (stdout and ``--out``, plus ``<out stem>.csv`` with every trial): successes / trials per
stage and OS for both controllers and their difference, the per-sequence (history -> OS) tables
of stages 2 and 3, the trials whose outcome differs between the controllers, and a 95 % interval
for the overall success difference from the paired 2x2 table (Newcombe's hybrid score interval
for paired proportions, and the Wald interval from the discordant pairs), with McNemar's exact
test.

    python benchmarks/expert_success.py [--seeds 2] [--per-pair 3] [--workers 2]
                                        [--out runs/expert_success/table.md]
"""

from __future__ import annotations

import argparse
import csv
import datetime
import multiprocessing as mp
import os
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from modex_policies.core.evaluate import paired_difference

#: Fixed entropy of every trial seed (and of the per-pair draws).
ENTROPY = 0x5E06_A5B8
#: Seeds the evaluation uses; no trial here takes one of them.
EVAL_RANGE = (100_000, 130_000)
MODES = ("motor", "osc_plugin")
LABEL = {"motor": "Python OSC (motor)", "osc_plugin": "OSC plugin"}


# ------------------------------------------------------------------ trials
def trial_seed(*key: int) -> int:
    """The seed of the trial identified by ``key`` (outside :data:`EVAL_RANGE`)."""
    for word in np.random.SeedSequence(
        ENTROPY, spawn_key=tuple(int(k) for k in key)
    ).generate_state(8):
        s = int(word)
        if not EVAL_RANGE[0] <= s <= EVAL_RANGE[1]:
            return s
    raise RuntimeError(f"no seed outside the evaluation range for trial {key}")  # pragma: no cover


def make_trials(seeds: int = 2, per_pair: int = 3, bank=None) -> list[dict]:
    """The fixed trial list: dicts with ``id``, ``stage``, ``history``, ``os``, ``object``
    (stage 1; ``None`` = drawn by the seed), ``bank_index`` (stages 2/3) and ``seed``."""
    from seqgrasp_env.bank import InitStateBank
    from seqgrasp_env.objects import OBJECT_NAMES
    from seqgrasp_env.opposition import OPPOSITION_SPACES

    oss = list(OPPOSITION_SPACES)
    trials = []
    for i, obj in enumerate(OBJECT_NAMES):
        for j, os_ in enumerate(oss):
            for k in range(seeds):
                trials.append(
                    {
                        "id": f"s1/{os_}/{obj}/{k}",
                        "stage": 1,
                        "history": (),
                        "os": os_,
                        "object": obj,
                        "bank_index": -1,
                        "seed": trial_seed(1, i, j, k),
                    }
                )
    bank = InitStateBank.load() if bank is None else bank
    for stage in (2, 3):
        by_hist: dict[tuple, list[int]] = defaultdict(list)
        for b, s in enumerate(bank.states):
            if s.stage == stage:
                by_hist[tuple(s.history)].append(b)
        for hist in sorted(by_hist):
            idx = by_hist[hist]
            for j, os_ in enumerate(oss):
                if os_ in hist:
                    continue
                if len(idx) > per_pair:  # seeded draw, in bank order
                    key = (0, stage, *[oss.index(h) for h in hist], j)
                    rng = np.random.default_rng(np.random.SeedSequence(ENTROPY, spawn_key=key))
                    pick = sorted(rng.choice(idx, size=per_pair, replace=False).tolist())
                else:
                    pick = list(idx)
                for b in pick:
                    trials.append(
                        {
                            "id": f"s{stage}/{'-'.join(hist)}->{os_}/b{b}",
                            "stage": stage,
                            "history": hist,
                            "os": os_,
                            "object": None,
                            "bank_index": b,
                            "seed": trial_seed(stage, b, j),
                        }
                    )
    return trials


def make_env(mode: str):
    import gymnasium as gym

    import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
    from seqgrasp_env.models.scene import SceneConfig

    return gym.make("SeqGrasp-v0", point_cloud=False, scene_config=SceneConfig(arm_actuation=mode))


def run_trial(envs: dict, trial: dict, bank=None) -> dict:
    """Run ``trial`` on each env of ``envs`` (mode -> env); one result row."""
    from seqgrasp_env.expert import run_expert_episode

    options = {"opposition": trial["os"]}
    if trial["stage"] == 1:
        options["object"] = trial["object"]
    else:
        options["init_state"] = bank.states[trial["bank_index"]]
    row = {k: trial[k] for k in ("id", "stage", "os", "bank_index", "seed")}
    row["history"] = "-".join(trial["history"])
    row["object"] = trial["object"] or ""
    row["refused"] = ""
    hand = {}
    for mode, env in envs.items():
        t0 = time.perf_counter()
        try:
            r = run_expert_episode(env, seed=trial["seed"], options=options)
        except ValueError as e:  # the planner (plan_for_env) refuses this start
            row["refused"] = str(e)
            row[f"{mode}_success"], row[f"{mode}_dz"], row[f"{mode}_steps"] = 0, np.nan, 0
            row[f"{mode}_truncated"] = 0
            hand[mode] = np.full(3, np.nan)
        else:
            info = r["info"]
            row[f"{mode}_success"] = int(r["success"])
            row[f"{mode}_dz"] = float(info["target_dz"])
            row[f"{mode}_steps"] = int(r["steps"])
            row[f"{mode}_truncated"] = int(r["truncated"])
            hand[mode] = env.unwrapped.physics.hand_pose()[0]
        row[f"{mode}_s"] = time.perf_counter() - t0
        if not row["object"]:
            row["object"] = env.unwrapped.task.ep.objects[-1]
    if len(hand) == 2:
        row["hand_diff_mm"] = float(np.linalg.norm(hand[MODES[0]] - hand[MODES[1]]) * 1e3)
    return row


_WORKER: dict = {}


def _init_worker() -> None:
    from seqgrasp_env.bank import InitStateBank

    _WORKER["envs"] = {m: make_env(m) for m in MODES}
    _WORKER["bank"] = InitStateBank.load()


def _work(trial: dict) -> dict:
    return run_trial(_WORKER["envs"], trial, _WORKER["bank"])


# ------------------------------------------------------------------ statistics
# paired_difference (Newcombe interval, McNemar test) lives with the evaluator's statistics.


# ------------------------------------------------------------------ tables
def _pct(x: int, n: int) -> str:
    return f"{x}/{n} ({100 * x / n:.0f} %)" if n else "-"


def _group_rows(rows: list[dict], key) -> list[str]:
    groups: dict = defaultdict(list)
    for r in rows:
        groups[key(r)].append(r)
    out = []
    for k in sorted(groups):
        g = groups[k]
        a = sum(r["motor_success"] for r in g)
        b = sum(r["osc_plugin_success"] for r in g)
        dis = sum(r["motor_success"] != r["osc_plugin_success"] for r in g)
        out.append((k, len(g), a, b, dis))
    return out


def render(rows: list[dict], header: list[str]) -> str:
    L = list(header)
    L += [
        "",
        "## By stage and OS",
        "",
        "| stage | OS | trials | Python OSC (motor) | OSC plugin | plugin - motor | discordant |",
        "|---|---|---|---|---|---|---|",
    ]
    for stage in (1, 2, 3):
        srows = [r for r in rows if r["stage"] == stage]
        for (os_,), n, a, b, dis in _group_rows(srows, lambda r: (r["os"],)):
            L.append(
                f"| {stage} | {os_} | {n} | {_pct(a, n)} | {_pct(b, n)} | {b - a:+d} | {dis} |"
            )
        n = len(srows)
        a = sum(r["motor_success"] for r in srows)
        b = sum(r["osc_plugin_success"] for r in srows)
        dis = sum(r["motor_success"] != r["osc_plugin_success"] for r in srows)
        L.append(f"| {stage} | all | {n} | {_pct(a, n)} | {_pct(b, n)} | {b - a:+d} | {dis} |")
    n = len(rows)
    a = sum(r["motor_success"] for r in rows)
    b = sum(r["osc_plugin_success"] for r in rows)
    dis = sum(r["motor_success"] != r["osc_plugin_success"] for r in rows)
    L.append(f"| all | all | {n} | {_pct(a, n)} | {_pct(b, n)} | {b - a:+d} | {dis} |")

    for stage in (2, 3):
        srows = [r for r in rows if r["stage"] == stage]
        L += [
            "",
            f"## Stage {stage} by sequence (history -> OS)",
            "",
            "| sequence | trials | Python OSC (motor) | OSC plugin | plugin - motor |",
            "|---|---|---|---|---|",
        ]
        for (hist, os_), m, a, b, _ in _group_rows(srows, lambda r: (r["history"], r["os"])):
            seq = "->".join(hist.split("-") + [os_])
            L.append(f"| {seq} | {m} | {a} | {b} | {b - a:+d} |")

    n = len(rows)
    both = sum(bool(r["motor_success"] and r["osc_plugin_success"]) for r in rows)
    only_a = sum(bool(r["motor_success"] and not r["osc_plugin_success"]) for r in rows)
    only_b = sum(bool(r["osc_plugin_success"] and not r["motor_success"]) for r in rows)
    st = paired_difference(both, only_a, only_b, n - both - only_a - only_b)
    lo, hi = st["newcombe"]
    wl, wh = st["wald"]
    L += [
        "",
        "## Paired comparison",
        "",
        (
            f"- trials whose outcome differs between the controllers: **{st['discordant']}** of {n} "
            f"(motor only: {only_a}, plugin only: {only_b}; both succeed: {both})"
        ),
        (
            f"- overall success difference plugin - motor: {100 * st['diff']:+.2f} points; 95 % "
            f"interval (Newcombe hybrid score, paired) [{100 * lo:+.2f}, {100 * hi:+.2f}] points; "
            f"discordant-pair Wald [{100 * wl:+.2f}, {100 * wh:+.2f}]; McNemar exact p = "
            f"{st['p_mcnemar']:.3g}"
        ),
    ]
    dmm = np.array([r.get("hand_diff_mm", np.nan) for r in rows], dtype=float)
    ok = np.isfinite(dmm)
    if ok.any():
        L.append(
            f"- final hand-base position, plugin vs motor: median {np.median(dmm[ok]):.3f} mm, "
            f"max {dmm[ok].max():.3f} mm ({int((dmm[ok] > 1.0).sum())} trials > 1 mm)"
        )
    disc = [r for r in rows if r["motor_success"] != r["osc_plugin_success"]]
    if disc:
        L += [
            "",
            "Discordant trials:",
            "",
            "| trial | object | seed | motor | plugin | dz motor (m) | dz plugin (m) | hand diff mm |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in disc:
            L.append(
                f"| {r['id']} | {r['object']} | {r['seed']} | {r['motor_success']} | "
                f"{r['osc_plugin_success']} | {r['motor_dz']:.3f} | {r['osc_plugin_dz']:.3f} | "
                f"{r.get('hand_diff_mm', np.nan):.2f} |"
            )
    refused = [r for r in rows if r["refused"]]
    L += ["", f"Trials the planner refused (counted as failures under both): {len(refused)}"]
    if refused:
        L += [""] + [
            f"- {r['id']} ({r['object']}, seed {r['seed']}): {r['refused']}" for r in refused
        ]
    return "\n".join(L) + "\n"


def _git(*args: str) -> str:
    try:
        return subprocess.run(
            ["git", "--no-optional-locks", *args],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parents[1],
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def source_digest() -> str:
    """SHA-256 (first 12 hex digits) of the env and expert sources (``seqgrasp_env``: .py, .c),
    taken before and after the run: the code under test must not change while it runs."""
    import hashlib

    import seqgrasp_env

    root = Path(seqgrasp_env.__file__).parent
    h = hashlib.sha256()
    for f in sorted(list(root.rglob("*.py")) + list(root.rglob("*.c"))):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2, help="stage-1 seeds per object and OS")
    parser.add_argument(
        "--per-pair", type=int, default=3, help="stage-2/3 banked starts per (history, OS)"
    )
    parser.add_argument("--workers", type=int, default=2, help="worker processes (spawn)")
    parser.add_argument("--out", default="runs/expert_success/table.md")
    args = parser.parse_args(argv)

    from seqgrasp_env.bank import InitStateBank

    bank = InitStateBank.load()
    trials = make_trials(args.seeds, args.per_pair, bank)
    make_env("osc_plugin").close()  # build (or find) the plugin library once, before the workers
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--", "seqgrasp_env")
    digest = source_digest()
    started = datetime.datetime.now().astimezone()
    t0 = time.perf_counter()
    rows: list[dict] = []
    order = {t["id"]: i for i, t in enumerate(trials)}
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.workers, initializer=_init_worker) as pool:
        for k, row in enumerate(pool.imap_unordered(_work, trials, chunksize=1), 1):
            rows.append(row)
            if k % 20 == 0 or k == len(trials):
                print(
                    f"[{time.perf_counter() - t0:6.0f} s] {k}/{len(trials)} trials",
                    file=sys.stderr,
                    flush=True,
                )
    rows.sort(key=lambda r: order[r["id"]])
    wall = time.perf_counter() - t0
    changed = _git("rev-parse", "HEAD") != commit or source_digest() != digest

    cmd = "python benchmarks/expert_success.py" + "".join(f" {a}" for a in (argv or sys.argv[1:]))
    n1 = sum(t["stage"] == 1 for t in trials)
    header = [
        "# Expert success: Python OSC vs in-model OSC plugin",
        "",
        f"- command: `{cmd}`",
        f"- commit: `{commit}` (expert and env code of this commit"
        + (
            f"; seqgrasp_env has uncommitted changes: {dirty.splitlines()}"
            if dirty
            else "; seqgrasp_env clean"
        )
        + f"; source digest {digest}"
        + (
            "; WARNING: the commit or the sources changed during the run"
            if changed
            else ", unchanged during the run"
        )
        + ")",
        (
            f"- controllers: `{MODES[0]}` ({LABEL[MODES[0]]}) vs `{MODES[1]}` ({LABEL[MODES[1]]}), "
            '`gym.make("SeqGrasp-v0", point_cloud=False, scene_config=SceneConfig(arm_actuation=MODE))`'
        ),
        (
            f"- trials: {len(trials)} (stage 1: {n1} = objects x OS x {args.seeds} seeds; stages 2/3: "
            f"{len(trials) - n1} banked starts, <= {args.per_pair} per (history, OS)), each under both "
            f"controllers with the same seed (SeedSequence({ENTROPY:#x}, spawn_key=trial), outside "
            f"{EVAL_RANGE[0]}-{EVAL_RANGE[1]})"
        ),
        (
            f"- date: {started:%Y-%m-%d %H:%M %Z}; wall time {wall:.0f} s on {args.workers} spawn "
            f"workers; episode time summed: motor {sum(r['motor_s'] for r in rows):.0f} s, plugin "
            f"{sum(r['osc_plugin_s'] for r in rows):.0f} s"
        ),
    ]
    text = render(rows, header)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    keys = ["id", "stage", "history", "os", "object", "bank_index", "seed"]
    keys += [f"{m}_{f}" for m in MODES for f in ("success", "dz", "steps", "truncated", "s")]
    keys += ["hand_diff_mm", "refused"]
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out} and {out.with_suffix('.csv')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
