"""Success on the ``all`` protocol split by whether the commanded OS can still be done.

The ``all`` protocol (``seqgrasp_env.protocol``) starts stage 2/3 from any banked state whose
history lacks the commanded OS, so many of its commands cannot be completed with this hand (f3
after f4 needs the ring twice; f2 after f1 and f3 finds index and middle busy). A policy that
obeys the command fails those trials; one that ignores it (the w/o OS conditioning ablation)
can still lift the object with the fingers that are free. This script says which is which:
per report folder of an ``all`` run, success and OS respected on the trials whose (history,
OS) is one of the protocol's feasible sequences and on the others.

Each row's ``start_history`` is the history the env drew (the trial asks for none). Reports
written before that column existed get it recomputed: the start state is a pure function of the
trial's env seed and options, so a reset of an evaluation env with the same seed, stage and OS
draws the same state (checked against the report's bank hash).

    python -m benchmarks.all_protocol_split runs/tables_56d/reports/modex-bc_all \\
        runs/tables_56d/reports/modex-bc-no-os_all --out runs/all_protocol_split.md
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import tyro

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
from modex_policies.evaluation.guards import check_writable
from modex_policies.evaluation.results import read_episodes, read_provenance
from seqgrasp_env.data.episode_files import parse_sequence
from seqgrasp_env.data.manifest import sha256_file
from seqgrasp_env.npzio import atomic_write_bytes
from seqgrasp_env.protocol import FEASIBLE_STAGE2, FEASIBLE_STAGE3

#: Every (history..., OS) sequence a trial can complete (the protocol's fixed lists).
FEASIBLE_SEQUENCES = frozenset(FEASIBLE_STAGE2) | frozenset(FEASIBLE_STAGE3)


def is_feasible_command(history: Sequence[str], opposition: str) -> bool:
    """Whether ``opposition`` after ``history`` is one of the feasible sequences."""
    return (*history, opposition) in FEASIBLE_SEQUENCES


def read_all_report(folder: str | Path) -> tuple[list[dict[str, str]], dict]:
    """The rows and provenance of one report folder; it must be an ``all`` protocol run."""
    prov = read_provenance(folder)
    if prov.get("protocol") != "all":
        raise ValueError(
            f"{folder} is a {prov.get('protocol')!r} protocol run; the split is "
            "for 'all' runs (the feasible protocol commands feasible OSes only)"
        )
    return read_episodes(
        folder, ("stage", "env_seed", "opposition", "success", "os_respected")
    ), prov


def start_histories(
    trials: Iterable[tuple[int, int, str]],
    bank_path: str,
) -> dict[tuple[int, int, str], tuple[str, ...] | None]:
    """``(env_seed, stage, OS) -> history`` of each stage-2/3 trial, by resetting an evaluation
    env of that bank with the trial's seed and options (what the run's own reset drew); None
    where the env refuses the options (no banked start: the trial could not run)."""
    envs: dict[int, gymnasium.Env] = {}
    out = {}
    try:
        for env_seed, stage, os_ in sorted(set(trials)):
            if stage not in envs:
                envs[stage] = gymnasium.make("SeqGrasp-v0", stage=stage, init_state_bank=bank_path)
            try:
                _, info = envs[stage].reset(
                    seed=env_seed, options={"stage": stage, "opposition": os_}
                )
            except ValueError:
                out[(env_seed, stage, os_)] = None
                continue
            out[(env_seed, stage, os_)] = tuple(info["history"])
    finally:
        for env in envs.values():
            env.close()
    return out


def _true(value: Any) -> bool:
    """A row's boolean, as the harness holds it (bool) or as episodes.csv spells it ("True")."""
    return value is True or value == "True"


def row_start_history(
    row: Mapping[str, Any],
    recomputed: Mapping[tuple[int, int, str], tuple[str, ...] | None] | None = None,
) -> tuple[str, ...] | None:
    """The history a row's trial started from: its ``start_history`` column, else the
    recomputed one; None for a trial that could not run (it had no start state)."""
    if "start_history" in row:
        return tuple(parse_sequence(row["start_history"])) if _true(row["valid"]) else None
    return recomputed[(int(row["env_seed"]), int(row["stage"]), row["opposition"])]


def split_rates(
    rows: Iterable[Mapping[str, Any]],
    recomputed: Mapping[tuple[int, int, str], tuple[str, ...] | None] | None = None,
) -> dict:
    """``{(stage, feasible): (trials, success %, OS respected %)}`` over the stage-2/3 rows;
    ``feasible`` is None for the trials that could not run (no start state, so no command to
    judge), which every rate of the tables counts as failures."""
    counts: dict[tuple[int, bool | None], list[int]] = {}
    for r in rows:
        stage = int(r["stage"])
        if stage == 1:
            continue
        history = row_start_history(r, recomputed)
        feasible = None if history is None else is_feasible_command(history, r["opposition"])
        c = counts.setdefault((stage, feasible), [0, 0, 0])
        c[0] += 1
        c[1] += _true(r["success"])
        c[2] += _true(r["os_respected"])
    return {k: (n, 100.0 * s / n, 100.0 * o / n) for k, (n, s, o) in counts.items()}


def split_table(names: Sequence[str], rates: Sequence[dict], first: str = "report") -> str:
    """Markdown: one row per report (``first`` heads that column), per stage success / OS
    respected on feasible and infeasible commands, with the trial counts."""
    head = [first]
    for stage in (2, 3):
        for feasible in (True, False):
            head.append(
                f"stage {stage}, {'feasible' if feasible else 'infeasible'} OS: "
                "success / OS respected % (trials)"
            )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in zip(names, rates, strict=True):
        cells = [name]
        for stage in (2, 3):
            for feasible in (True, False):
                n, s, o = r.get((stage, feasible), (0, 0.0, 0.0))
                cells.append(f"{s:.1f} / {o:.1f} ({n})" if n else "- (0)")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


@dataclass
class SplitCommand:
    """Success on the ``all`` protocol split by whether the commanded OS can still be done."""

    reports: tyro.conf.Positional[tuple[Path, ...]]
    """Report folders of 'all' protocol runs."""
    out: Path | None = None
    """Also write the table to this markdown file."""


def recomputed_histories(reports: list[tuple[list[dict[str, str]], dict]]) -> dict:
    """The start histories of the reports written before the ``start_history`` column,
    recomputed on the very bank they ran on ({} when every report records its own).

    Raises:
        ValueError: the old reports ran on different banks, or their bank is gone or changed.
    """
    old = [(rows, prov) for rows, prov in reports if rows and "start_history" not in rows[0]]
    if not old:
        return {}
    banks = {(prov["bank_path"], prov["bank_sha256"]) for _, prov in old}
    if len(banks) != 1:
        raise ValueError(f"the reports ran on different banks {sorted(banks)}")
    ((bank_path, bank_sha256),) = banks
    if not Path(bank_path).is_file() or sha256_file(bank_path) != bank_sha256:
        raise ValueError(
            f"bank {bank_path} is missing or not the one the runs used "
            f"(sha256 {bank_sha256[:12]}...)"
        )
    trials = {
        (int(r["env_seed"]), int(r["stage"]), r["opposition"])
        for rows, _ in old
        for r in rows
        if int(r["stage"]) > 1
    }
    return start_histories(trials, bank_path)


def render(names: list[str], reports: list[tuple[list[dict[str, str]], dict]]) -> str:
    """The split table of the reports, and the count of trials that could not run."""
    histories = recomputed_histories(reports)
    rates = [split_rates(rows, histories) for rows, _ in reports]
    table = split_table(names, rates)
    not_run = {
        n: sum(r.get((st, None), (0,))[0] for st in (2, 3))
        for n, r in zip(names, rates, strict=True)
    }
    if any(not_run.values()):
        table += (
            "\nTrials that could not run (no start state; failures in every rate, in "
            "neither half): " + ", ".join(f"{n} {k}" for n, k in not_run.items()) + "\n"
        )
    return table


def main(argv: Sequence[str] | None = None) -> int:
    cmd = tyro.cli(SplitCommand, args=argv, prog="python -m benchmarks.all_protocol_split")
    try:
        if cmd.out:
            check_writable(cmd.out, "file", "--out")
        reports = [read_all_report(f) for f in cmd.reports]
        table = render([Path(f).name for f in cmd.reports], reports)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table, end="")
    if cmd.out:
        atomic_write_bytes(cmd.out, table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
