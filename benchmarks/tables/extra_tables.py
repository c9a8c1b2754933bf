"""The tables beside Table 1: robustness and unseen objects (the drop from nominal) and the
full sequences (% of episodes with at least k objects grasped)."""

from __future__ import annotations

from pathlib import Path

from benchmarks.tables.harness import (
    invalid_rows,
)
from benchmarks.tables.seed_stats import column_held_stats, column_stats
from modex_policies.evaluation.cache import (
    MethodResult,
)
from modex_policies.evaluation.results import write_rows
from modex_policies.evaluation.sequences import sequence_spec_id
from seqgrasp_env.npzio import atomic_write_bytes

ROBUST_CAPTION = (
    "Robustness, protocol `{protocol}`: success % on SeqGrasp-Robust-v0 (2 mm depth "
    "noise, 10 % dropout, 2 cm / 2 deg camera error, +-30 % mass and friction, one "
    "step of action latency; the same trials) vs nominal"
)
UNSEEN_CAPTION = (
    "Unseen objects, protocol `{protocol}`: success % with the target drawn from the "
    "held-out set (seqgrasp_env.unseen: capsule, ellipsoid, cone, hexagonal and "
    "triangular prisms; the same trial specs and start states) vs the training "
    "objects on the same model (with the meshes, so the same collider)"
)


def write_robustness(
    out: Path,
    protocol: str,
    nominal: list[MethodResult],
    robust: list[MethodResult],
    stages,
    seeds,
    kind: str = "robustness",
    caption: str = ROBUST_CAPTION,
) -> None:
    """``OUT/<kind>_<protocol>.{md,csv}``: each method's success under a variant env (the
    robustness profile, the unseen objects; same trial specs) beside its nominal Table 1
    success, and the drop in points."""
    keys = list(stages) + [None]
    label = lambda k: "Average" if k is None else f"Stage {k}"  # noqa: E731
    by_name = {r.name: r for r in nominal}
    lines = [
        caption.format(protocol=protocol) + f"; drop in points (mean over {len(seeds)} seed(s)).",
        "",
        "| | " + " | ".join(r.title for r in robust) + " |",
        "|---|" + "---|" * len(robust),
    ]
    rows_csv = []
    for k in keys:
        cells = []
        for r in robust:
            n = by_name.get(r.name)
            if r.status != "ok" or n is None or n.status != "ok":
                cells.append(r.status if r.status != "ok" else "no nominal row")
                continue
            rs, ns = column_stats(r.rows, k, seeds), column_stats(n.rows, k, seeds)
            drop = ns["mean"] - rs["mean"]
            cells.append(f"{rs['mean']:.1f} (nominal {ns['mean']:.1f}, drop {drop:+.1f})")
            rows_csv.append(
                [label(k), r.name, f"{ns['mean']:.4f}", f"{rs['mean']:.4f}", f"{drop:.4f}", rs["n"]]
            )
        lines.append(f"| {label(k)} | " + " | ".join(cells) + " |")
    notes = [f"- {r.title}: {r.status}: {r.error}" for r in robust if r.status != "ok"]
    _write_md(out / f"{kind}_{protocol}.md", lines + ([""] + notes if notes else []))
    header = ["row", "method", "nominal_pct", f"{kind}_pct", "drop_points", "n"]
    write_rows(out / f"{kind}_{protocol}.csv", [header, *rows_csv])


def _write_md(path: Path, lines: list[str]) -> None:
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def write_full_sequence(
    out: Path, results: list[MethodResult], seeds, scene: str = "sequential"
) -> None:
    """``OUT/full_sequence.{md,csv}`` (``full_sequence_clutter.*`` for the clutter scene): % of
    sequences with >= 1, 2, 3 objects grasped."""

    ok = [r for r in results if r.status == "ok"]
    stem = "full_sequence" if scene == "sequential" else f"full_sequence_{scene}"
    mode = (
        ""
        if scene == "sequential"
        else ", clutter scene: all three objects on the table from the start"
    )
    lines = [
        f"Full sequence (SeqGrasp-Sequence-v0{mode}, stages 1 -> 2 -> 3 in one episode, the ten "
        "feasible sequences in turn): % of episodes ending with at least k objects grasped "
        f"and handed over (mean ± std over {len(seeds)} seed(s); Wilson 95 % pooled).",
        "",
        "| | " + " | ".join(r.title for r in results) + " |",
        "|---|" + "---|" * len(results),
    ]
    for k in (1, 2, 3):
        cells = []
        for r in results:
            if r.status != "ok":
                cells.append(r.status)
                continue
            st = column_held_stats(r.rows, seeds, k)
            cells.append(
                f"{st['mean']:.1f} ± {st['std']:.1f} [{st['wilson_lo']:.0f}-{st['wilson_hi']:.0f}]"
            )
        lines.append(f"| >= {k} held | " + " | ".join(cells) + " |")
    if ok:
        lines.append(
            "| episodes | "
            + " | ".join(str(len(r.rows)) if r.status == "ok" else "" for r in results)
            + " |"
        )
    notes = [f"- {r.title}: {r.status}: {r.error}" for r in results if r.status != "ok"]

    listed = [(r, x) for r in results if r.status in ("ok", "refused") for x in invalid_rows(r)]
    notes += [
        f"- {r.title}: sequence {sequence_spec_id(x)} could not run (counted as 0 held): "
        f"{x.get('error', '')}"
        for r, x in listed
    ]
    _write_md(out / f"{stem}.md", lines + ([""] + notes if notes else []))
    write_rows(out / f"{stem}.csv", [FULL_SEQUENCE_CSV_HEADER, *_held_rows(results, seeds)])


FULL_SEQUENCE_CSV_HEADER = (
    "method", "status", "k_held", "mean_pct", "std_pct", "wilson_lo_pct", "wilson_hi_pct", "n",
)  # fmt: skip


def _held_rows(results: list[MethodResult], seeds) -> list[list]:
    rows = []
    for r in results:
        for k in (1, 2, 3):
            st = column_held_stats(r.rows, seeds, k) if r.status == "ok" else None
            stats = ["", "", "", "", ""]
            if st:
                stats = [
                    f"{st['mean']:.4f}",
                    f"{st['std']:.4f}",
                    f"{st['wilson_lo']:.4f}",
                    f"{st['wilson_hi']:.4f}",
                    st["n"],
                ]
            rows.append([r.method, r.status, k, *stats])
    return rows
