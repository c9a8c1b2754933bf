"""The soak's markdown tables: segments, counters (total, by action kind, worker and (stage,
OS)), resident memory per worker and the first tracebacks."""

from __future__ import annotations

from benchmarks.studies.soak.plan import KINDS
from benchmarks.studies.soak.state import verdict

#: (counter, column header) of the counter tables; ``mean_ncon`` is computed.
COLUMNS = (
    ("episodes", "episodes"),
    ("steps", "steps"),
    ("crashes", "crashes"),
    ("reset_failures", "reset failures"),
    ("reset_refused", "reset refused (no start state)"),
    ("nonfinite_episodes", "non-finite (episodes)"),
    ("nonfinite_obs_steps", "non-finite obs (steps)"),
    ("nonfinite_reward_steps", "non-finite reward (steps)"),
    ("sim_unstable", "sim_unstable truncations"),
    ("out_of_space_episodes", "obs outside space (episodes)"),
    ("clipped_steps", "steps with clipped action"),
    ("mean_ncon", "mean contacts"),
    ("target_held_steps", "steps target in hand"),
    ("success_episodes", "successes"),
)


def _segments(state: dict, v: dict) -> list[str]:
    t, cfg = state["totals"], state["config"]
    done = t["episodes"]
    lines = [
        f"Episodes done: {done} of {cfg['episodes']} "
        f"({'complete' if state['complete'] else 'partial'}); seeds "
        f"{cfg['seed_base']}..{cfg['seed_base'] + cfg['episodes'] - 1}; "
        f"verdict: {'PASS' if v['ok'] else 'FAIL: ' + '; '.join(v['reasons'])}.",
        "",
        "| segment | started | workers | episodes | steps | wall s | steps/s (all workers) |",
        "|---|---|---|---|---|---|---|",
    ]
    walls = sum(s.get("wall_s") or 0 for s in state["segments"])
    steps = sum(s.get("steps") or 0 for s in state["segments"])
    for s in state["segments"]:
        lines.append(
            f"| {s['segment']} | {s['started']} | {s['workers']} | {s.get('episodes', 0)} "
            f"| {s.get('steps', 0)} | {s.get('wall_s', 0)} | {s.get('steps_per_s')} |"
        )
    if walls:
        lines.append(f"| all | | | {done} | {steps} | {walls:.1f} | {steps / walls:.1f} |")
    lines.append("")
    return lines


def _row(name: str, c: dict) -> str:
    vals = []
    for k, _ in COLUMNS:
        if k == "mean_ncon":
            vals.append(f"{c['ncon_sum'] / c['steps']:.1f}" if c["steps"] else "-")
        else:
            vals.append(str(c[k]))
    return f"| {name} | " + " | ".join(vals) + " |"


def _counts(state: dict) -> list[str]:
    cfg = state["config"]
    header = "| | " + " | ".join(h for _, h in COLUMNS) + " |"
    sep = "|---" * (len(COLUMNS) + 1) + "|"
    lines = ["Totals, by action kind and by worker:", "", header, sep]
    lines.append(_row("**total**", state["totals"]))
    for k in KINDS:
        if k in state["by_kind"]:
            lines.append(_row(f"kind {k}", state["by_kind"][k]))
    for w, c in state["workers"].items():
        lines.append(_row(f"worker {w}", c))
    lines += ["", "By (stage, OS):", "", header, sep]
    for s, o in cfg["pairs"]:
        key = f"{s}/{o}"
        if key in state["by_pair"]:
            lines.append(_row(f"stage {s} {o}", state["by_pair"][key]))
    if cfg.get("pairs_without_start_state"):
        lines.append("")
        lines.append(
            "Pairs without a start state in the bank (not cycled): "
            + ", ".join(f"{s}/{o}" for s, o in cfg["pairs_without_start_state"])
        )
    return lines


def _memory(state: dict, v: dict) -> list[str]:
    lines = [
        "",
        "Resident memory per worker (MB):",
        "",
        (
            "| worker | after make | first after warm-up (episode) | last (episode) | growth | "
            "within bound | env steps/s (in episodes) |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    for w, m in v["memory"].items():
        c = state["workers"].get(w, {})
        warm = f"{m['warm_mb']:.1f} ({m['warm_episodes']})" if m["warm_mb"] is not None else "-"
        growth = (
            f"{m['growth_mb']:+.1f} MB ({100 * m['growth_frac']:+.1f} %)"
            if m["growth_mb"] is not None
            else "-"
        )
        lines.append(
            f"| {w} | {m['first_mb']:.1f} | {warm} | {m['last_mb']:.1f} "
            f"({m['last_episodes']}) | {growth} | "
            f"{'-' if m['ok'] is None else ('yes' if m['ok'] else 'NO')} | "
            f"{c.get('steps_per_s', '-')} |"
        )
    return lines


def _tracebacks(state: dict) -> list[str]:
    if not state["tracebacks"]:
        return []
    lines = ["", "First tracebacks:", ""]
    for tb in state["tracebacks"]:
        lines += [
            f"episode {tb['i']} ({tb['where']}, worker {tb['worker']}):",
            "```",
            tb["tb"].rstrip(),
            "```",
        ]
    return lines


def markdown(state: dict) -> str:
    """The markdown report of a soak state (``summary.json``), verdict first."""
    v = verdict(state)
    lines = _segments(state, v) + _counts(state) + _memory(state, v) + _tracebacks(state)
    return "\n".join(lines) + "\n"
