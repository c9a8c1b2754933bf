"""Table 1 and Table 2 (``table<n>_<protocol>.{md,csv,tex}``): per-stage success of every column,
the paper's number beside ours, the best method on the policy observation in bold."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.tables.methods import (
    PAPER_TABLE1,
    PAPER_TABLE1_AVERAGE,
    PRIVILEGED,
    PRIVILEGED_INPUTS,
)
from benchmarks.tables.seed_stats import cell_text, column_stats
from modex_policies.core.sensor import checkpoint_sensor
from modex_policies.evaluation.cache import (
    MethodResult,
    checkpoint_trained_on,
)
from modex_policies.evaluation.results import write_rows
from modex_policies.evaluation.stats import os_respected_pct
from seqgrasp_env.data.manifest import manifest_id
from seqgrasp_env.npzio import atomic_write_bytes


def _cell(st: dict[str, float]) -> str:
    return cell_text(st)


def paper_cell(name: str, stage: int | None, stages=(1, 2, 3), paper=None) -> str:
    """The paper's cell; for the Average row only where the paper prints one (Table 1 over
    all three stages: its own mean and std), never an average we would compute for it."""
    ref = (PAPER_TABLE1 if paper is None else paper).get(name)
    if ref is None:
        return ""
    if stage is None:
        table2 = paper is not None and paper is not PAPER_TABLE1
        if table2 or tuple(stages) != (1, 2, 3) or name not in PAPER_TABLE1_AVERAGE:
            return ""
        mean, std = PAPER_TABLE1_AVERAGE[name]
    else:
        mean, std = ref[stage]
    return f"{mean:.2f}" + ("" if std is None else f" ± {std:.2f}")


def table1(results: list[MethodResult], stages, seeds) -> dict[str, Any]:
    """Rows ``stage -> method -> stats`` plus, per row, the set of best methods on the policy
    observation (every column tied at the best mean; none when the best is 0 %)."""
    keys = list(stages) + [None]
    stats = {
        k: {r.name: column_stats(r.rows, k, seeds) for r in results if r.status == "ok"}
        for k in keys
    }
    privileged = {r.name for r in results if r.method in PRIVILEGED | PRIVILEGED_INPUTS}
    best = {}
    for k in keys:
        learned = {m: s["mean"] for m, s in stats[k].items() if m not in privileged}
        top = max(learned.values(), default=0.0)
        best[k] = {m for m, v in learned.items() if v == top} if top > 0 else set()
    return {"stats": stats, "best": best, "keys": keys}


def result_cameras(r: MethodResult) -> tuple[str, ...]:
    """The cameras of the clouds a result's policy reads; () for methods that read the
    simulator or full object clouds instead (the expert, SeqDiffuser)."""
    if r.method in PRIVILEGED | PRIVILEGED_INPUTS:
        return ()
    if "cameras" in r.facts:
        return tuple(r.facts["cameras"])
    return checkpoint_sensor(r.checkpoint) or ()


def row_label(k: int | None) -> str:
    return "Average" if k is None else f"Stage {k}"


#: The heading of each table the writer makes.
TABLE_TITLES = {
    "table1": "Table 1",
    "table2": "Table 2 (ablations)",
    "variants": "Labelled variants (beyond the paper: a method's own file with one test-time "
    "setting changed, beside the method's column)",
}


def write_table1(
    out: Path,
    protocol: str,
    results: list[MethodResult],
    stages,
    seeds,
    table: str = "table1",
    paper: dict | None = None,
) -> None:
    """``OUT/<table>_<protocol>.{md,csv,tex}``: one column per result (Table 1: methods;
    Table 2: variants), one row per stage and the average."""
    if paper is None:  # the variants have no paper number: their caption says so
        paper = {} if table == "variants" else PAPER_TABLE1
    t = table1(results, stages, seeds)
    what = TABLE_TITLES.get(table, table)
    stem = out / f"{table}_{protocol}"
    md = _markdown_lines(t, results, what, protocol, stages, seeds, paper)
    atomic_write_bytes(stem.with_suffix(".md"), ("\n".join(md) + "\n").encode())
    rows = [
        [row_label(k), r.name, r.method, r.status]
        + _csv_stats(t["stats"][k].get(r.name), r, k)
        + [paper_cell(r.name, k, stages, paper), r.name in t["best"][k]]
        + _train_spread(t["stats"][k].get(r.name))
        for k in t["keys"]
        for r in results
    ]
    write_rows(stem.with_suffix(".csv"), [TABLE_CSV_HEADER, *rows])
    tex = "\n".join(_tex_lines(t, results)) + "\n"
    atomic_write_bytes(stem.with_suffix(".tex"), tex.encode())


TABLE_CSV_HEADER = (
    "row", "name", "method", "status", "mean_pct", "std_pct", "wilson_lo_pct", "wilson_hi_pct",
    "n", "os_respected_pct", "paper", "best_learned", "std_train_pct", "n_training_seeds",
)  # fmt: skip


def _train_spread(st: dict[str, float] | None) -> list:
    if not st:
        return ["", ""]
    std_train = st.get("std_train")
    return ["" if std_train is None else f"{std_train:.4f}", st.get("n_train", 1)]


def _csv_stats(st: dict[str, float] | None, r: MethodResult, k: int | None) -> list:
    if not st:
        return ["", "", "", "", "", ""]
    return [
        f"{st['mean']:.4f}",
        f"{st['std']:.4f}",
        f"{st['wilson_lo']:.4f}",
        f"{st['wilson_hi']:.4f}",
        st["n"],
        f"{os_respected_pct(r.rows, k):.4f}",
    ]


def _markdown_lines(t, cols, what, protocol, stages, seeds, paper) -> list[str]:
    """The Markdown table: ours (paper) per cell, failed / unavailable columns say so; then the
    Wilson intervals, OS respected, sensors, manifests, action steps and the notes."""
    lines = [
        f"{what}, protocol `{protocol}`: success % (mean ± population std over "
        f"{len(seeds)} evaluation seed(s), as the paper; a column with several training "
        "seeds gives the mean over them, the std over evaluation seeds averaged over them, "
        "and in brackets the std over training seeds); "
        + ("paper's number in brackets; " if paper else "the paper has none; ")
        + "best method on the policy observation in bold (the "
        "expert reads the simulator, SeqDiffuser the full object clouds).",
        "",
        "| | " + " | ".join(r.title for r in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for k in t["keys"]:
        cells = []
        for r in cols:
            if r.status != "ok":
                cells.append(f"{r.status}")
                continue
            text = _cell(t["stats"][k][r.name])
            if r.name in t["best"][k]:
                text = f"**{text}**"
            ref = paper_cell(r.name, k, stages, paper)
            cells.append(text + (f" ({ref})" if ref else ""))
        lines.append(f"| {row_label(k)} | " + " | ".join(cells) + " |")
    ok = [r for r in cols if r.status == "ok"]
    lines += _ok_table(
        "Wilson 95 % intervals (pooled trials):", t["keys"], ok,
        lambda r, k: f"{t['stats'][k][r.name]['wilson_lo']:.1f}-"
        f"{t['stats'][k][r.name]['wilson_hi']:.1f}",
    )  # fmt: skip
    lines += _ok_table(
        "OS respected % (the final grasp touches the target with every part of the "
        "commanded OS and no other finger; pooled trials, one that could not run counts "
        "as not respected):", t["keys"], ok,
        lambda r, k: f"{os_respected_pct(r.rows, k):.1f}",
    )  # fmt: skip
    lines += sensor_lines(ok) + training_manifest_lines(cols) + action_steps_lines(cols)
    notes = [f"- {r.title}: {r.status}: {r.error}" for r in cols if r.status != "ok"]
    return lines + (["", *notes] if notes else [])


def _ok_table(caption: str, keys, ok: list[MethodResult], cell) -> list[str]:
    """A caption and a table of ``cell(result, stage)`` over the columns with rows."""
    lines = ["", caption, "", "| | " + " | ".join(r.title for r in ok) + " |"]
    lines.append("|---|" + "---|" * len(ok))
    lines += [f"| {row_label(k)} | " + " | ".join(cell(r, k) for r in ok) + " |" for k in keys]
    return lines


def sensor_lines(ok: list[MethodResult]) -> list[str]:
    """A sentence naming each cloud-reading column's cameras."""
    cams = {r.name: result_cameras(r) for r in ok}
    sensors = [f"{r.title}: {' + '.join(cams[r.name])}" for r in ok if cams.get(r.name)]
    if not sensors:
        return []
    return [
        "",
        "Point-cloud cameras each policy was trained and is evaluated with (a "
        "checkpoint from before the second camera has `depth_front` only): "
        + "; ".join(sensors)
        + ".",
    ]


def _tex_lines(t, cols: list[MethodResult]) -> list[str]:
    tex = [
        "\\begin{tabular}{l" + "c" * len(cols) + "}",
        "\\toprule",
        "\\textbf{Method} & " + " & ".join(f"\\textbf{{{r.title}}}" for r in cols) + " \\\\",
        "\\midrule",
    ]
    for k in t["keys"]:
        if k is None:
            tex.append("\\midrule")
        cells = []
        for r in cols:
            if r.status != "ok":
                cells.append(r.status)
                continue
            st = t["stats"][k][r.name]
            body = f"{st['mean']:.2f} {{\\scriptstyle \\pm {st['std']:.2f}}}"
            cells.append(f"$\\mathbf{{{body}}}$" if r.name in t["best"][k] else f"${body}$")
        tex.append(f"{row_label(k)} & " + " & ".join(cells) + " \\\\")
    return tex + ["\\bottomrule", "\\end{tabular}"]


def training_manifest_lines(cols: list[MethodResult]) -> list[str]:
    """A sentence naming the manifest each checkpoint was trained under, beside the one the
    table ran on, so that a column trained on other data (an older collection) is visible in
    the table itself and not only in manifest.json."""
    from modex_policies.core.checkpoint import NOT_RECORDED  # imports torch: only when used

    ran_on = next((r.facts["ran_on_manifest"] for r in cols if "ran_on_manifest" in r.facts), None)
    if ran_on is None:
        try:
            ran_on = manifest_id()
        except (FileNotFoundError, ValueError):
            ran_on = None
    trained = {
        r.title: (
            r.facts["trained_on_manifest"]
            if "trained_on_manifest" in r.facts
            else checkpoint_trained_on(Path(r.checkpoint))
        )
        for r in cols
        if r.status == "ok" and r.checkpoint
    }
    if not trained:
        return []
    parts = []
    for title, m in trained.items():
        if m is None:
            parts.append(f"{title}: unreadable")
        elif m == NOT_RECORDED:
            parts.append(f"{title}: not recorded (a file older than the key)")
        elif m == ran_on:
            parts.append(f"{title}: `{m}`")
        else:
            parts.append(f"{title}: `{m}` (**not** this table's manifest)")
    return [
        "",
        f"Trials ran on manifest `{ran_on}`. Manifest each checkpoint was trained "
        "under: " + "; ".join(parts) + ".",
    ]


def checkpoint_action_steps(path: str | Path | None) -> tuple[int, int] | None:
    """``(T_a, T_p)`` of a chunked policy's checkpoint, read from its header; ``None`` for a
    method without action chunks, no checkpoint, or a file that cannot be read."""
    from modex_policies.core.checkpoint import (  # imports torch: only when used
        CheckpointError,
        checkpoint_facts,
    )

    if not path:
        return None
    try:
        cfg = checkpoint_facts(path)
    except (CheckpointError, OSError, ValueError):
        return None
    if "n_action_steps" not in cfg or "horizon" not in cfg:
        return None
    return int(cfg["n_action_steps"]), int(cfg["horizon"])


def action_steps_lines(cols: list[MethodResult]) -> list[str]:
    """A sentence giving each chunked column's executed / predicted actions per decision: the
    DP3-family rows are compared at the T_a their checkpoints execute, which is not always the
    same (MoDex-BC executes 16 since its test-time selection; a MoDex fine-tuned at 8
    keeps 8), so a table that mixes them says so."""
    steps = {
        r.title: (
            r.facts["action_steps"]
            if "action_steps" in r.facts
            else checkpoint_action_steps(r.checkpoint)
        )
        for r in cols
        if r.status == "ok"
    }
    parts = [f"{title} {ta} / {tp}" for title, v in steps.items() if v for ta, tp in [v]]
    if not parts:
        return []
    mixed = len({v[0] for v in steps.values() if v}) > 1
    return [
        "",
        "Actions executed / predicted per policy decision (T_a / T_p, each checkpoint's "
        "own): "
        + "; ".join(parts)
        + "."
        + (" **The chunked columns execute different T_a.**" if mixed else ""),
    ]
