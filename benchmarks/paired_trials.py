"""Trial-by-trial comparison of two evaluations of the same protocol.

Two ``modex_policies.evaluate`` runs with the same protocol, seeds and bank play identical trials
(the same start state, object, pose and env seed), so their difference is best read pair by
pair: per stage, how many trials only A wins and only B wins, the success difference B - A with
Newcombe's paired 95 % interval, and McNemar's exact test. A rate difference of two unpaired
240-trial rates would have a ~4-point std; the paired test looks only at the discordant trials.

    python -m benchmarks.paired_trials runs/eval_modex_bc_feasible runs/eval_modex_feasible \\
        [--names MoDex-BC MoDex] [--out docs/some_table.md]

Each argument is an evaluation folder (its ``episodes.csv``) or the file itself. The two must hold
exactly the same trials; anything else is an error naming the first trial that differs.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from modex_policies.core.evaluate import paired_difference
from seqgrasp_env.npzio import atomic_write_bytes

#: The columns that identify a trial of the evaluation (what it starts from), not its outcome.
TRIAL_KEY = ("seed", "stage", "opposition", "trial", "env_seed", "history")


def read_result_csv(
    path: str | Path, file_name: str, what: str, required: tuple[str, ...]
) -> tuple[Path, list[dict[str, str]]]:
    """The rows of a run's result CSV: ``path`` is the file or the folder holding ``file_name``;
    a missing file, an empty one or one without the ``required`` columns is an error naming
    ``what`` it should have been."""
    path = Path(path)
    if path.is_dir():
        path = path / file_name
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist (expected {what})")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    missing = [c for c in required if rows and c not in rows[0]]
    if not rows or missing:
        raise ValueError(
            f"{path} is not {what} "
            f"({'no rows' if not rows else 'missing columns ' + ', '.join(missing)})"
        )
    return path, rows


def read_outcomes(path: str | Path) -> dict[tuple[str, ...], dict[str, bool]]:
    """``{trial key: {"success", "os_respected"}}`` from an evaluation's ``episodes.csv``."""
    path, rows = read_result_csv(
        path,
        "episodes.csv",
        "an evaluation's episodes.csv",
        (*TRIAL_KEY, "success", "os_respected"),
    )
    out = {}
    for r in rows:
        key = tuple(r[c] for c in TRIAL_KEY)
        if key in out:
            raise ValueError(f"{path} holds trial {dict(zip(TRIAL_KEY, key))} twice")
        out[key] = {"success": r["success"] == "True", "os_respected": r["os_respected"] == "True"}
    return out


def compare(a: dict, b: dict) -> dict[str, dict]:
    """Per stage (``"1"``, ``"2"``, ...) and ``"all"``: :func:`paired_difference` of success
    (B - A) plus both rates and both OS-respected rates, in percent."""
    if a.keys() != b.keys():
        first = sorted(a.keys() ^ b.keys())[0]
        raise ValueError(
            f"the evaluations hold different trials (e.g. "
            f"{dict(zip(TRIAL_KEY, first))} is in only one); compare runs of the same "
            "protocol, seeds and bank"
        )
    groups: dict[str, list] = {"all": sorted(a)}
    for key in sorted(a):
        groups.setdefault(key[TRIAL_KEY.index("stage")], []).append(key)
    out = {}
    for name in sorted(groups, key=lambda g: (g == "all", g)):
        keys = groups[name]
        n = len(keys)
        sa, sb = [a[k]["success"] for k in keys], [b[k]["success"] for k in keys]
        both = sum(x and y for x, y in zip(sa, sb))
        only_a = sum(x and not y for x, y in zip(sa, sb))
        only_b = sum(y and not x for x, y in zip(sa, sb))
        st = paired_difference(both, only_a, only_b, n - both - only_a - only_b)
        st.update(
            rate_a=100 * sum(sa) / n,
            rate_b=100 * sum(sb) / n,
            os_a=100 * sum(a[k]["os_respected"] for k in keys) / n,
            os_b=100 * sum(b[k]["os_respected"] for k in keys) / n,
        )
        out[name] = st
    return out


def markdown(stats: dict[str, dict], name_a: str, name_b: str) -> str:
    lines = [
        f"| stage | trials | {name_a} % | {name_b} % | only {name_a} | only {name_b} | "
        f"{name_b} - {name_a} (95 % paired) | McNemar p | OS respected % ({name_a} / {name_b}) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, st in stats.items():
        lo, hi = st["newcombe"]
        lines.append(
            f"| {name} | {st['n']} | {st['rate_a']:.2f} | {st['rate_b']:.2f} | "
            f"{st['only_a']} | {st['only_b']} | {100 * st['diff']:+.2f} "
            f"[{100 * lo:+.1f}, {100 * hi:+.1f}] | {st['p_mcnemar']:.3g} | "
            f"{st['os_a']:.1f} / {st['os_b']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("a", type=Path, help="evaluation folder (or episodes.csv) A")
    p.add_argument("b", type=Path, help="evaluation folder (or episodes.csv) B")
    p.add_argument("--names", nargs=2, default=("A", "B"), metavar=("A", "B"))
    p.add_argument("--out", type=Path, help="also write the table here (markdown)")
    args = p.parse_args(argv)
    try:
        table = markdown(compare(read_outcomes(args.a), read_outcomes(args.b)), *args.names)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table, end="")
    if args.out:
        atomic_write_bytes(args.out, table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
