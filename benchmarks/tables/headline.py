"""``table1_headline.md``: Table 1 of both protocols in one table, the README's headline.

One column per method, one row per stage and the average; each cell gives ours under
``feasible`` and under ``all`` (mean ± std over evaluation seeds; with several training seeds
also the std over them, in brackets) and the paper's number, which was measured under the
paper's own stage-2/3 draw (not known exactly; the two variants bracket it).
"""

from __future__ import annotations

from pathlib import Path

from benchmarks.tables.seed_stats import cell_text, column_stats
from benchmarks.tables.table_writers import paper_cell, row_label
from modex_policies.evaluation.cache import MethodResult
from seqgrasp_env.npzio import atomic_write_bytes

HEADLINE = "table1_headline.md"


def _cell(by_protocol: dict[str, MethodResult], k: int | None, stages, seeds) -> str:
    parts = [
        r.status if r.status != "ok" else cell_text(column_stats(r.rows, k, seeds))
        for r in by_protocol.values()
    ]
    name = next(iter(by_protocol.values())).name
    ref = paper_cell(name, k, stages)
    return " / ".join(parts) + (f" ({ref})" if ref else "")


def write_headline(out: Path, results: dict[str, list[MethodResult]], stages, seeds) -> None:
    """``OUT/table1_headline.md`` from Table 1's columns of each protocol (same methods)."""
    protocols = list(results)
    names = list(dict.fromkeys(r.name for rs in results.values() for r in rs))
    cols = {n: {p: r for p in protocols for r in results[p] if r.name == n} for n in names}
    cols = {n: c for n, c in cols.items() if len(c) == len(protocols)}
    if not cols:
        return
    titles = [next(iter(c.values())).title for c in cols.values()]
    lines = [
        f"Success % per stage, protocol {' / '.join(f'`{p}`' for p in protocols)} in each cell "
        f"(mean ± population std over {len(seeds)} evaluation seeds; with several training "
        "seeds their mean, and the std over training seeds in brackets); the paper's number, "
        "measured under its own stage-2/3 draw, in parentheses.",
        "",
        "| | " + " | ".join(titles) + " |",
        "|---|" + "---|" * len(titles),
    ]
    for k in [*stages, None]:
        cells = [_cell(c, k, stages, seeds) for c in cols.values()]
        lines.append(f"| {row_label(k)} | " + " | ".join(cells) + " |")
    atomic_write_bytes(out / HEADLINE, ("\n".join(lines) + "\n").encode())
