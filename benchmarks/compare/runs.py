"""Iteration-by-iteration comparison of two DPPO fine-tuning runs on the same rollout starts.

Two ``modex_policies.finetune`` runs with the same fine-tuning seed and envs per iteration draw the
same episode starts (stage, OS, history, object, pose, chain-noise seed) at every iteration, so
the difference of their rollout success is best read iteration by iteration: the start
difficulty, most of an iteration's swing, cancels. Per rate (all stages, each stage, OS
respected): B's mean over the chosen iterations and the mean per-iteration difference B - A
with its standard error. An iteration whose per-stage episode counts differ between the two
logs did not share its starts; that is an error naming it, since a difference there would mix
the policies with the starts.
"""

from __future__ import annotations

from pathlib import Path

from modex_policies.evaluation.results import read_log
from modex_policies.evaluation.stats import mean_and_standard_error

#: The rates compared (log column -> label).
RATES = {
    "success": "all",
    "success_stage1": "stage 1",
    "success_stage2": "stage 2",
    "success_stage3": "stage 3",
    "os_respected": "OS respected",
}
#: Columns that must agree for an iteration's starts to be the same.
START_KEYS = ("episodes", "episodes_stage1", "episodes_stage2", "episodes_stage3")


def read_dppo_log(path: str | Path) -> dict[int, dict[str, str]]:
    """``{iteration: row}`` of a fine-tuning run's ``log.csv`` (the file or the run folder)."""
    rows = read_log(path, "DPPO log", ("iteration", *RATES, *START_KEYS))
    return {int(r["iteration"]): r for r in rows}


def paired_iterations(
    a: dict[int, dict[str, str]],
    b: dict[int, dict[str, str]],
    first: int = 0,
    last: int | None = None,
) -> list[int]:
    """The iterations both logs hold in ``[first, last]``, each checked to share its starts."""
    its = sorted(i for i in a.keys() & b.keys() if i >= first and (last is None or i <= last))
    if not its:
        raise ValueError(f"the two logs share no iteration in [{first}, {last}]")
    for i in its:
        diff = [k for k in START_KEYS if a[i][k] != b[i][k]]
        if diff:
            raise ValueError(
                f"iteration {i}: the runs did not share their starts ({diff[0]}: "
                f"{a[i][diff[0]]} vs {b[i][diff[0]]}); same seed and n_envs?"
            )
    return its


def compare_runs(
    a: dict[int, dict[str, str]],
    b: dict[int, dict[str, str]],
    first: int = 0,
    last: int | None = None,
) -> dict[str, dict[str, float]]:
    """Per rate: B's mean % and the mean per-iteration difference B - A (points) +- its s.e."""
    its = paired_iterations(a, b, first, last)
    out: dict[str, dict[str, float]] = {}
    for key, label in RATES.items():
        d = [100.0 * (float(b[i][key]) - float(a[i][key])) for i in its]
        m, se = mean_and_standard_error(d)
        out[label] = {
            "b_pct": 100.0 * sum(float(b[i][key]) for i in its) / len(its),
            "diff": m,
            "se": se,
            "iterations": len(its),
            "first": its[0],
            "last": its[-1],
        }
    return out


def to_markdown(res: dict[str, dict[str, float]], names: tuple[str, str]) -> str:
    r0 = next(iter(res.values()))
    head = (
        f"iterations {r0['first']}-{r0['last']} ({r0['iterations']} paired): "
        f"{names[1]} and {names[1]} - {names[0]}\n\n"
    )
    lines = [
        "| | " + " | ".join(res) + " |",
        "|---" * (len(res) + 1) + "|",
        f"| {names[1]} % | " + " | ".join(f"{v['b_pct']:.1f}" for v in res.values()) + " |",
        f"| {names[1]} - {names[0]} (points, +- s.e.) | "
        + " | ".join(f"{v['diff']:+.2f} +- {v['se']:.2f}" for v in res.values())
        + " |",
    ]
    return head + "\n".join(lines) + "\n"
