"""Why trials failed: the failure breakdown per method and stage (``failures_<protocol>.md``)
and the ``all`` protocol's split into feasible and infeasible commands (``commands_all.md``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.all_protocol_split import split_rates, split_table
from benchmarks.tables.harness import (
    invalid_rows,
)
from modex_policies.evaluation.cache import (
    MethodResult,
)
from modex_policies.evaluation.protocol import (
    spec_id,
)
from seqgrasp_env.npzio import atomic_write_bytes

FAILURE_KINDS = (
    "could not run",
    "no feasible grasp",
    "planner failure",
    "held object dropped",
    "hand-table collision",
    "wrong fingers",
    "target not lifted",
    "timeout (lifted, not 10 cm / not held)",
)


def failure_kind(row: dict[str, Any]) -> str | None:
    """Why a trial failed (None for a success), the first matching cause in FAILURE_KINDS order.

    Read at the trial's final step (the horizon: the env never ends a stage early except on a
    physics blow-up), except the hand-table count, which covers every step:

    - could not run: the env refused the start (no compatible start state) or the trial raised;
    - no feasible grasp / planner failure: the method said so (SeqDiffuser's ``trial_note``);
    - held object dropped: an earlier object is no longer held;
    - hand-table collision: the target is not lifted (< 2 cm) and the hand touched the table
      on at least one step;
    - wrong fingers: the target is not lifted and in contact with the hand, but not with the
      commanded OS (``os_respected`` false);
    - target not lifted: < 2 cm up (or not reported);
    - timeout: the target moved up but is not 10 cm up and in the hand at the horizon.
    """
    if row["success"]:
        return None
    if not row["valid"]:
        return "could not run"
    note = str(row.get("note", ""))
    if note.startswith("no_feasible_grasp"):
        return "no feasible grasp"
    if note.startswith("planner_failure"):
        return "planner failure"
    if not row.get("held_all", True):
        return "held object dropped"
    dz = row.get("target_dz")
    lifted = dz not in (None, "") and float(dz) >= 0.02  # the object clearly moved up
    if not lifted and (row.get("hand_table_steps") or 0) > 0:
        return "hand-table collision"
    if not lifted and row.get("target_held") and not row.get("os_respected", True):
        return "wrong fingers"
    if not lifted:
        return "target not lifted"
    return "timeout (lifted, not 10 cm / not held)"


def write_failures(out: Path, protocol: str, results: list[MethodResult], stages) -> None:
    lines = [
        f"Failure breakdown, protocol `{protocol}` (trials per cause, final step; a trial "
        "counts once, under its first cause):",
        "",
        "| method | stage | trials | successes | " + " | ".join(FAILURE_KINDS) + " |",
        "|---|---|---|---|" + "---|" * len(FAILURE_KINDS),
    ]
    for r in results:
        if r.status not in ("ok", "refused"):
            continue
        for stage in stages:
            rows = [x for x in r.rows if x["stage"] == stage]
            kinds = [failure_kind(x) for x in rows]
            lines.append(
                f"| {r.title} | {stage} | {len(rows)} | {kinds.count(None)} | "
                + " | ".join(str(kinds.count(k)) for k in FAILURE_KINDS)
                + " |"
            )
    listed = [(r, x) for r in results if r.status in ("ok", "refused") for x in invalid_rows(r)]
    lines += ["", f"Trials that could not run: {len(listed)}."]
    if listed:
        lines += [
            "",
            "| method | trial (seed/stage/OS/trial/env seed/history) | error |",
            "|---|---|---|",
        ]
        lines += [
            f"| {r.title} | {spec_id(x)} | {str(x.get('error', '')).replace('|', '/')} |"
            for r, x in listed
        ]
    atomic_write_bytes(out / f"failures_{protocol}.md", ("\n".join(lines) + "\n").encode())


def write_commands(out: Path, results: list[MethodResult]) -> None:
    """``commands_all.md``: each column's stage-2/3 success and OS respected on the ``all``
    protocol, split into commands that can be done after the start's history and those that
    cannot (:mod:`benchmarks.all_protocol_split`; the rows' ``start_history``). Columns whose
    rows predate that field (an old cache) are left out and named."""

    ok = [
        r
        for r in results
        if r.status in ("ok", "refused") and r.rows and any(x["stage"] > 1 for x in r.rows)
    ]
    have = [r for r in ok if all("start_history" in x for x in r.rows)]
    if not have:
        return
    lines = [
        "Protocol `all`, stages 2-3 split by whether the commanded OS can still be done "
        "after the start's history (the protocol's feasible sequences, "
        "`seqgrasp_env/protocol.py`): success % / OS respected % (trials). A policy that "
        "ignores the command can lift the object on the infeasible ones with the free "
        "fingers; one that obeys it fails them.",
        "",
    ]
    lines.append(
        split_table([r.title for r in have], [split_rates(r.rows) for r in have], first="method")
    )
    missing = [r.title for r in ok if r not in have]
    if missing:
        lines.append(
            f"Left out (rows without start_history, from an older cache): {', '.join(missing)}."
        )
    text = "\n".join(lines).rstrip("\n") + "\n"
    atomic_write_bytes(out / "commands_all.md", text.encode())
