"""``python -m modex_policies.selection.fit``: the selector's success rates from the expert
collections (training-side data only: the Algorithm-1 collections the policies train on, never
the evaluation bank or an evaluation seed).

    python -m modex_policies.selection.fit --dataset data/demos    # writes the shipped file

Every finished job of every stage counts once, successful or not (a job whose planner found no
grasp is a failure: the grasp was not achieved). Writes
``modex_policies/selection/expert_rates.json`` (or ``--out``) atomically.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from modex_policies.core.cli import parse
from modex_policies.selection.selector import DEFAULT_RATES_PATH, SuccessRates
from seqgrasp_env.data.episode_files import parse_sequence, read_header, stage_files
from seqgrasp_env.spaces import MAX_STAGES


def collection_records(root: str | Path) -> Iterator[tuple[list[str], str, str, bool]]:
    """``(history, opposition, object, success)`` of every job file under ``root/stage<i>/``."""

    found = False
    for stage in range(1, MAX_STAGES + 1):
        for f in stage_files(root, stage):
            h = read_header(f)
            found = True
            yield (
                parse_sequence(h["history"]) if "history" in h else [],
                str(h["opposition"]),
                str(h["object"]),
                bool(h["success"]),
            )
    if not found:
        raise FileNotFoundError(
            f"no episode files under {root}/stage1..{MAX_STAGES}; collect them "
            "with python -m seqgrasp_env.data.collect"
        )


def fit_rates(root: str | Path) -> SuccessRates:
    return SuccessRates.from_records(collection_records(root), source=f"expert collections {root}")


@dataclass
class FitArgs:
    """``python -m modex_policies.selection.fit``: the selector's success rates."""

    dataset: Path = Path("data/demos")
    """Expert collection folder (``stage<i>/`` job files)."""
    out: Path = DEFAULT_RATES_PATH
    """Rates file to write (the shipped one by default)."""


def main(argv: list[str] | None = None) -> int:
    args = parse(FitArgs, argv, "python -m modex_policies.selection.fit", __doc__)
    rates = fit_rates(args.dataset)
    rates.save(args.out)
    n = sum(v[1] for k, v in rates.counts.items() if "|" not in k)
    best = rates.best_fixed_sequence()
    print(
        f"{n} jobs -> {args.out}; best fixed sequence {'->'.join(best)} "
        f"(estimated {100 * rates.sequence_rate(best):.1f} % for all three)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
