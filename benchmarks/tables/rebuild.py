"""Every results table rebuilt from a results folder's committed rows, nothing run:
``python -m benchmarks.tables --from-results results/v1`` (into ``results/v1/tables``).

The same writers as a live harness run, so a published table and a live one read alike; each
Markdown file ends with where its numbers come from (the runs, their commits and training
seeds, the manifest, the checkpoints' sha256), and ``sources.md`` lists every run and cell.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from benchmarks.selection import ARMS, selection_report
from benchmarks.tables.extra_tables import (
    UNSEEN_CAPTION,
    write_full_sequence,
    write_robustness,
)
from benchmarks.tables.failures import write_commands, write_failures
from benchmarks.tables.headline import write_headline
from benchmarks.tables.methods import (
    DEFAULT_METHODS,
    PAPER_TABLE2,
    TABLE2,
    VARIANTS,
    variant_base_name,
)
from benchmarks.tables.outputs import evaluated_columns
from benchmarks.tables.plots import write_plots
from benchmarks.tables.store import load_results
from benchmarks.tables.table_writers import write_table1
from modex_policies.evaluation.cache import MethodResult, shown_path
from seqgrasp_env.npzio import atomic_write_bytes

PROTOCOL_ORDER = ("feasible", "all")
VARIANT_TITLES = {v.name: v.title for v in TABLE2}
#: Each table's columns in their canonical order (a user's columns follow, as seen).
TABLE_ORDER = {
    "table1": DEFAULT_METHODS,
    "table2": tuple(v.name for v in TABLE2),
    "variants": tuple(n for v in VARIANTS for n in (variant_base_name(v), v.name)),
}
COMMAND = "python -m benchmarks.tables --from-results"


def _names(columns: dict[tuple, MethodResult], kind: str, protocol: str) -> list[str]:
    return [n for k, p, n in columns if k == kind and p == protocol]


def canonical(names: list[str], order) -> list[str]:
    """``names`` in ``order`` (the paper's columns), then the others (a user's method) as seen."""
    first = [n for n in order if n in names]
    return first + [n for n in dict.fromkeys(names) if n not in first]


def table_names(records: dict[str, dict], table: str) -> list[str]:
    """A table's columns over the published runs (each run lists its own)."""
    names = [n for rec in records.values() for n in (rec.get("tables") or {}).get(table, [])]
    return canonical(names, TABLE_ORDER[table])


def column_seeds(r: MethodResult) -> list:
    """The training seeds of a column's files (a column read from a results folder)."""
    return [c["training_seed"] for c in r.facts.get("checkpoints", [])]


def paired_seeds(cols: list[MethodResult]) -> list[MethodResult]:
    """Table 2's columns on the training seeds they all have: an ablation of one seed (seed 0)
    is paired against its reference column's seed-0 file, not against the reference's mean
    over the seeds Table 1 shows (issue 39: "paired against MoDex-BC / MoDex seed 0")."""
    ok = [r for r in cols if r.status == "ok" and column_seeds(r)]
    if not ok:
        return cols
    common = set(column_seeds(ok[0])).intersection(*(column_seeds(r) for r in ok[1:]))
    out = []
    for r in cols:
        if all(r is not x for x in ok) or set(column_seeds(r)) <= common:
            out.append(r)
            continue
        facts = {
            **r.facts,
            "checkpoints": [c for c in r.facts["checkpoints"] if c["training_seed"] in common],
        }
        rows = [row for row in r.rows if row.get("training_seed") in common]
        out.append(replace(r, rows=rows, facts=facts))  # fmt: skip
    return out


def _pick(columns, kind: str, protocol: str, names: list[str]) -> list[MethodResult]:
    return [columns[(kind, protocol, n)] for n in names if (kind, protocol, n) in columns]


class Rebuild:
    """One rebuild: the loaded columns and the files written, each with its sources."""

    def __init__(self, results_dir: Path, out: Path):
        self.results_dir, self.out = Path(results_dir), Path(out)
        self.shown = Path(shown_path(self.results_dir)).as_posix()  # no machine's folders
        self.shared, self.columns, self.records = load_results(self.results_dir)
        self.seeds, self.stages = self.shared["seeds"], self.shared["stages"]
        self.written: list[tuple[str, list[MethodResult]]] = []

    def _wrote(self, stem: str, cols: list[MethodResult]) -> None:
        if (self.out / f"{stem}.md").exists():
            self.written.append((stem, cols))

    def stage_tables(self, protocol: str) -> list[MethodResult]:
        t1 = _pick(self.columns, "stage", protocol, table_names(self.records, "table1"))
        t2 = paired_seeds(
            [  # a variant's title is Table 2's ("MoDex (full)"), its cell may be Table 1's
                replace(r, title=VARIANT_TITLES.get(r.name, r.title))
                for r in _pick(self.columns, "stage", protocol, table_names(self.records, "table2"))
            ]
        )
        if t1:
            write_table1(self.out, protocol, t1, self.stages, self.seeds)
            write_failures(self.out, protocol, t1, self.stages)
            write_plots(self.out, protocol, t1, self.stages, self.seeds)
            self._wrote(f"table1_{protocol}", t1)
            self._wrote(f"failures_{protocol}", t1)
        if t2:
            write_table1(
                self.out, protocol, t2, self.stages, self.seeds, table="table2", paper=PAPER_TABLE2
            )
            self._wrote(f"table2_{protocol}", t2)
        beside = _pick(self.columns, "stage", protocol, table_names(self.records, "variants"))
        if beside:
            write_table1(self.out, protocol, beside, self.stages, self.seeds, table="variants")
            self._wrote(f"variants_{protocol}", beside)
        # the variants, not their method columns again (those are Table 1's trials)
        bases = {variant_base_name(v) for v in VARIANTS}
        split = evaluated_columns(t1 + t2 + [r for r in beside if r.name not in bases])
        if protocol == "all" and split:
            write_commands(self.out, split)
            self._wrote("commands_all", split)
        return t1

    def variant_tables(self, protocol: str, nominal: list[MethodResult]) -> None:
        """Robustness (against Table 1's nominal cells) and unseen objects (against the
        nominal cells on the model with the meshes)."""
        robust = [self.columns[k] for k in self.columns if k[:2] == ("robust", protocol)]
        if robust:
            write_robustness(self.out, protocol, nominal, robust, self.stages, self.seeds)
            self._wrote(f"robustness_{protocol}", robust)
        unseen = [self.columns[k] for k in self.columns if k[:2] == ("unseen", protocol)]
        if unseen:
            with_meshes = [
                self.columns[k] for k in self.columns if k[:2] == ("unseen-nominal", protocol)
            ]
            write_robustness(
                self.out, protocol, with_meshes, unseen, self.stages, self.seeds,
                kind="unseen", caption=UNSEEN_CAPTION,
            )  # fmt: skip
            self._wrote(f"unseen_{protocol}", unseen)

    def sequence_tables(self) -> None:
        for kind, scene, stem in (
            ("sequence", "sequential", "full_sequence"),
            ("sequence-clutter", "clutter", "full_sequence_clutter"),
        ):
            names = canonical(_names(self.columns, kind, ""), DEFAULT_METHODS)
            cols = _pick(self.columns, kind, "", names)
            if cols:
                write_full_sequence(self.out, cols, self.seeds, scene=scene)
                self._wrote(stem, cols)

    def selection_tables(self) -> None:
        """``selection_<method>.md`` of every method with published selection arms."""
        names = canonical([n for k, _, n in self.columns if k == "selection"], DEFAULT_METHODS)
        for name in names:
            arms = {a: self.columns[("selection", a, name)] for a in ARMS
                    if ("selection", a, name) in self.columns}  # fmt: skip
            title = next(iter(arms.values())).title
            text = selection_report(title, arms, self.seeds)
            atomic_write_bytes(self.out / f"selection_{name}.md", text.encode())
            self._wrote(f"selection_{name}", list(arms.values()))

    def run(self) -> list[Path]:
        self.out.mkdir(parents=True, exist_ok=True)
        protocols = [p for p in PROTOCOL_ORDER if _names(self.columns, "stage", p)]
        table1 = {p: self.stage_tables(p) for p in protocols}
        for p in protocols:
            self.variant_tables(p, table1[p])
        write_headline(self.out, table1, self.stages, self.seeds)
        if protocols:
            self._wrote("table1_headline", table1[protocols[0]])
        self.sequence_tables()
        self.selection_tables()
        for stem, cols in self.written:
            path = self.out / f"{stem}.md"
            text = path.read_text().rstrip("\n") + "\n\n" + self.footer(cols) + "\n"
            atomic_write_bytes(path, text.encode())
        atomic_write_bytes(self.out / "sources.md", self.sources().encode())
        return sorted(self.out.iterdir())

    def footer(self, cols: list[MethodResult]) -> str:
        """Where a table's numbers come from: runs (commit, training seed), manifest, files."""
        runs = sorted({c["run"] for r in cols for c in r.facts.get("checkpoints", [])})
        run_text = "; ".join(
            f"`{run}` (commit `{_short(self.records[run].get('commit'))}`, training seed "
            f"{self.records[run].get('training_seed')})"
            for run in runs
        )
        files = "; ".join(dict.fromkeys(  # a column once (the selection arms share a file)
            f"{r.title}: " + (", ".join(
                f"`{_short(c['sha256'])}` (seed {c['training_seed']})"
                for c in r.facts.get("checkpoints", []) if c.get("sha256")
            ) or "none (reads the simulator)")
            for r in cols
        ))  # fmt: skip
        return (
            f"Rows: `{self.shown}` runs {run_text}; benchmark "
            f"{self.shared['benchmark']}, trials on manifest `{self.shared['frozen_manifest']}`. "
            f"Checkpoint sha256: {files}. Regenerate: `{COMMAND} {self.shown}`."
        )

    def sources(self) -> str:
        lines = [
            f"# Sources of `{self.shown}`",
            "",
            f"Benchmark {self.shared['benchmark']}, manifest `{self.shared['frozen_manifest']}`, "
            f"evaluation seeds {self.seeds}, stages {self.stages}, "
            f"{self.shared['trials_per_os']} trials per OS, stage and seed.",
            "",
            "| run | commit | row code | training seed | training command | profile | cells |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, rec in self.records.items():
            command = rec.get("training_command")
            # the shipped files (seed 0) name their commands in checkpoints/README.md
            command = f"`{command}`" if command else "checkpoints/README.md"
            lines.append(
                f"| `{name}` | `{rec.get('commit')}` | `{rec.get('row_code')}` | "
                f"{rec.get('training_seed')} | {command} | {rec.get('profile')} | "
                f"{len(rec['cells'])} |"
            )
        lines += ["", "| kind | protocol | column | status | rows | checkpoint sha256 (seed) |"]
        lines.append("|---|---|---|---|---|---|")
        for (kind, protocol, _), r in self.columns.items():
            ckpts = ", ".join(
                f"`{_short(c['sha256'])}` ({c['training_seed']})"
                for c in r.facts.get("checkpoints", [])
            )
            lines.append(
                f"| {kind} | {protocol or '-'} | {r.title} | {r.status} | {len(r.rows)} | {ckpts} |"
            )
        return "\n".join(lines) + "\n"


def _short(value: Any) -> str:
    return str(value)[:12] if value else "none"


def rebuild(results_dir: Path, out: Path | None = None) -> list[Path]:
    """Every table of ``results_dir`` into ``out`` (default ``results_dir/tables``)."""
    return Rebuild(results_dir, out or Path(results_dir) / "tables").run()
