"""The soak's saved state: counters, flagged episodes, the verdict, ``summary.json`` and
``memory.csv`` (both written atomically)."""

from __future__ import annotations

import csv
import datetime as _dt
import io
import json
from pathlib import Path

from benchmarks.studies.soak.plan import FAR_SCALE, KINDS, WALK_SIGMA_FRAC
from seqgrasp_env.npzio import atomic_write_bytes

SUMMARY = "summary.json"
MEMORY_CSV = "memory.csv"
STATE_VERSION = 1
#: Flagged-episode lists (unstable, non-finite, ...) keep at most this many indices each.
FLAG_CAP = 500
#: Episode outcomes that count as crashes.
CRASHES = ("reset_failure", "step_crash", "worker_died")
MEMORY_FIELDS = (
    "segment",
    "worker",
    "pid",
    "tag",
    "worker_episodes",
    "total_episodes_done",
    "rss_mb",
    "peak_rss_mb",
    "time",
)

COUNTERS = (
    "episodes",
    "steps",
    "crashes",
    "reset_failures",
    "step_crashes",
    "worker_deaths",
    "reset_refused",
    "nonfinite_obs_steps",
    "nonfinite_reward_steps",
    "nonfinite_info_steps",
    "nonfinite_episodes",
    "sim_unstable",
    "out_of_space_steps",
    "out_of_space_episodes",
    "clipped_entries",
    "clipped_steps",
    "ncon_sum",
    "ncon_max",
    "target_held_steps",
    "success_episodes",
    "episode_seconds",
)


def now() -> str:
    """Local time, ISO 8601 to the second."""
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def new_counts() -> dict:
    return dict.fromkeys(COUNTERS, 0)


def add_counts(acc: dict, rec: dict) -> None:
    """Fold one episode record into a counter dict."""
    st = rec["status"]
    acc["episodes"] += 1
    acc["steps"] += rec["steps"]
    acc["crashes"] += st in CRASHES
    acc["reset_failures"] += st == "reset_failure"
    acc["step_crashes"] += st == "step_crash"
    acc["worker_deaths"] += st == "worker_died"
    acc["reset_refused"] += st == "refused"
    acc["nonfinite_obs_steps"] += rec["nonfinite_obs"]
    acc["nonfinite_reward_steps"] += rec["nonfinite_reward"]
    acc["nonfinite_info_steps"] += rec["nonfinite_info"]
    acc["nonfinite_episodes"] += bool(
        rec["nonfinite_obs"] or rec["nonfinite_reward"] or rec["nonfinite_info"]
    )
    acc["sim_unstable"] += bool(rec["unstable"])
    acc["out_of_space_steps"] += rec["out_of_space"]
    acc["out_of_space_episodes"] += bool(rec["out_of_space"])
    acc["clipped_entries"] += rec["clipped"]
    acc["clipped_steps"] += rec["clipped_steps"]
    acc["ncon_sum"] += rec["ncon_sum"]
    acc["ncon_max"] = max(acc["ncon_max"], rec["ncon_max"])
    acc["target_held_steps"] += rec["target_held_steps"]
    acc["success_episodes"] += bool(rec["success"])
    acc["episode_seconds"] += rec["seconds"]


def new_state(args, pairs, missing) -> dict:
    """A fresh run's state for the config ``args`` and the (stage, OS) pairs of the bank."""
    return {
        "version": STATE_VERSION,
        "config": {
            "episodes": args.episodes,
            "seed_base": args.seed_base,
            "pairs": pairs,
            "pairs_without_start_state": missing,
            "kinds": list(KINDS),
            "far_scale": FAR_SCALE,
            "walk_sigma_frac": WALK_SIGMA_FRAC,
            "warmup": args.warmup,
            "mem_every": args.mem_every,
            "rss_max_mb": args.rss_max_mb,
            "rss_max_frac": args.rss_max_frac,
            "env": "gym.make('SeqGrasp-v0') (point cloud on)",
        },
        "started": now(),
        "updated": now(),
        "complete": False,
        "done": [],
        "totals": new_counts(),
        "by_pair": {},
        "by_kind": {},
        "workers": {},
        "segments": [],
        "tracebacks": [],
        "flagged": {},
        "memory": [],
        "verdict": {},
    }


def flag(state: dict, key: str, i: int) -> None:
    lst = state["flagged"].setdefault(key, [])
    if len(lst) < FLAG_CAP:
        lst.append(i)


def _worker_memory(rows: list[dict], cfg: dict) -> tuple[dict, str | None]:
    """One worker's memory row (first reading, first after warm-up, last, growth, in bounds)
    and the failure reason when the growth is beyond the bound."""
    rows = sorted(rows, key=lambda r: r["worker_episodes"])
    warm = [r for r in rows if r["worker_episodes"] >= cfg["warmup"]]
    row = {
        "first_mb": rows[0]["rss_mb"],
        "last_mb": rows[-1]["rss_mb"],
        "last_episodes": rows[-1]["worker_episodes"],
        "readings": len(rows),
    }
    if not warm:
        row.update(warm_mb=None, growth_mb=None, growth_frac=None, ok=None)
        return row, None
    base, last = warm[0], rows[-1]
    growth = last["rss_mb"] - base["rss_mb"]
    frac = growth / base["rss_mb"] if base["rss_mb"] else 0.0
    row.update(
        warm_mb=base["rss_mb"],
        warm_episodes=base["worker_episodes"],
        growth_mb=round(growth, 2),
        growth_frac=round(frac, 4),
        ok=bool(growth <= cfg["rss_max_mb"] and frac <= cfg["rss_max_frac"]),
    )
    if row["ok"]:
        return row, None
    return row, (
        f"RSS {base['rss_mb']:.1f} -> {last['rss_mb']:.1f} MB "
        f"(+{growth:.1f} MB, {100 * frac:+.1f} %) from episode "
        f"{base['worker_episodes']} to {last['worker_episodes']}"
    )


def memory_verdict(state: dict) -> tuple[list[str], dict]:
    """Per worker: first reading after warm-up and last reading, and whether growth is in bounds."""
    by_worker: dict[str, list[dict]] = {}
    for r in state["memory"]:
        by_worker.setdefault(r["worker"], []).append(r)
    reasons, table = [], {}
    for w, rows in by_worker.items():
        table[w], reason = _worker_memory(rows, state["config"])
        if reason:
            reasons.append(f"worker {w}: {reason}")
    return reasons, table


def verdict(state: dict) -> dict:
    """``ok`` (no crash, no non-finite value, memory in bounds), the reasons, the memory table."""
    t = state["totals"]
    reasons = []
    if t["crashes"]:
        reasons.append(
            f"{t['crashes']} crashes ({t['reset_failures']} in reset, "
            f"{t['step_crashes']} in step, {t['worker_deaths']} worker deaths)"
        )
    for k in ("nonfinite_obs_steps", "nonfinite_reward_steps", "nonfinite_info_steps"):
        if t[k]:
            reasons.append(f"{t[k]} {k.replace('_', ' ')}")
    mem_reasons, mem_table = memory_verdict(state)
    reasons += mem_reasons
    return {"ok": not reasons, "reasons": reasons, "memory": mem_table}


def save(state: dict, out: Path) -> None:
    """Write ``summary.json`` (with a fresh verdict) and ``memory.csv`` into ``out``."""
    state["updated"] = now()
    state["verdict"] = verdict(state)
    atomic_write_bytes(out / SUMMARY, (json.dumps(state, indent=1) + "\n").encode())
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(MEMORY_FIELDS), extrasaction="ignore")
    w.writeheader()
    for r in state["memory"]:
        w.writerow(r)
    atomic_write_bytes(out / MEMORY_CSV, buf.getvalue().encode())
