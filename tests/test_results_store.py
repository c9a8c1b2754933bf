"""The results folder: publishing a harness run's rows, rebuilding every table from them, the
training-seed statistics, the refusals, and the committed results/v1 against its rebuild."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.tables.publish import PublishCommand, publish
from benchmarks.tables.rebuild import rebuild
from benchmarks.tables.seed_stats import column_stats
from benchmarks.tables.store import (
    ROWS_FILE,
    RUN_FILE,
    ResultsError,
    load_results,
    published_training_commands,
    write_run,
)
from modex_policies.evaluation.cache import MethodResult

REPO = Path(__file__).resolve().parents[1]
OSES = ("f1", "f2", "f3", "f4")


def fake_rows(rate: dict[int, float], seeds=(0, 1), trials=5, rng_seed=0) -> list[dict]:
    """Stage rows whose success per (stage, seed) is drawn with probability ``rate[stage]``."""
    rng = np.random.default_rng(rng_seed)
    rows = []
    for seed in seeds:
        for stage, p in rate.items():
            for o in OSES:
                for t in range(trials):
                    ok = bool(rng.random() < p)
                    rows.append({
                        "seed": seed, "stage": stage, "opposition": o, "trial": t,
                        "env_seed": 1000 * seed + t, "history": "", "start_history": "",
                        "valid": True, "success": ok, "os_respected": ok, "steps": 150,
                        "error": "", "note": "", "target_dz": 0.15 if ok else 0.0,
                        "target_held": ok, "held_all": True, "hand_table_steps": 0,
                    })  # fmt: skip
    return rows


def fake_manifest(**over) -> dict:
    m = {
        "benchmark": "v1",
        "commit": "0" * 40,
        "profile": "paper",
        "split": "evaluation",
        "seeds": [0, 1],
        "stages": [1, 2],
        "oppositions": list(OSES),
        "trials_per_os": 5,
        "episode_specs_sha256": {"feasible": "a" * 64},
        "context": {"feasible": {"manifest": "56d12f1a4982", "row_code": "r" * 16}},
    }
    return {**m, **over}


def fake_run(
    folder: Path, rates: dict[str, dict[int, float]], rng_seed=0, table2=(), **over
) -> Path:
    cells = []
    for i, (name, rate) in enumerate(rates.items()):
        r = MethodResult(name, name.upper(), None, rows=fake_rows(rate, rng_seed=rng_seed + i))
        r.facts = {"checkpoint_sha256": f"{name}{rng_seed}".ljust(64, "0"),
                   "trained_on_manifest": "56d12f1a4982", "cameras": [], "action_steps": None,
                   "ran_on_manifest": "56d12f1a4982"}  # fmt: skip
        cells.append(("stage", "feasible", r))
    folder.mkdir(parents=True, exist_ok=True)
    tables = {"table1": [n for n in rates if n not in table2], "table2": list(table2)}
    write_run(folder, cells, fake_manifest(**over), tables)
    return folder


def test_two_training_seeds_give_the_mean_and_both_stds(tmp_path):
    into = tmp_path / "v1"
    rates = {"modex-bc": {1: 0.6, 2: 0.4}, "expert": {1: 1.0, 2: 0.9}}
    for seed in (0, 1):
        run = fake_run(tmp_path / f"run{seed}", rates, rng_seed=10 * seed)
        publish(
            PublishCommand(
                run,
                into,
                f"seed{seed}",
                training_seed=seed,
                training_command=f"SEED={seed} sh train.sh",
            )
        )
    _, columns, _ = load_results(into)
    col = columns[("stage", "feasible", "modex-bc")]
    assert {r["training_seed"] for r in col.rows} == {0, 1}
    st = column_stats(col.rows, 1, (0, 1))
    per_train = []
    for t in (0, 1):
        rows = [r for r in col.rows if r["training_seed"] == t and r["stage"] == 1]
        per_eval = [100 * np.mean([r["success"] for r in rows if r["seed"] == e]) for e in (0, 1)]
        per_train.append((np.mean(per_eval), np.std(per_eval)))
    assert st["mean"] == pytest.approx(np.mean([m for m, _ in per_train]))
    assert st["std"] == pytest.approx(np.mean([s for _, s in per_train]))
    assert st["std_train"] == pytest.approx(np.std([m for m, _ in per_train]))
    rebuild(into, tmp_path / "tables")
    table = (tmp_path / "tables" / "table1_feasible.md").read_text()
    assert "2 training seeds]" in table and "commit `000000000000`" in table
    csv = (tmp_path / "tables" / "table1_feasible.csv").read_text().splitlines()
    stage1 = [line for line in csv if line.startswith("Stage 1,modex-bc,")][0].split(",")
    assert float(stage1[12]) == pytest.approx(st["std_train"], abs=1e-4) and stage1[13] == "2"


def test_table2_pairs_its_ablations_with_the_reference_columns_seed_0(tmp_path):
    """Table 1 shows MoDex-BC over two training seeds; Table 2 pairs its one-seed ablation with
    MoDex-BC's seed-0 file alone (the same numbers as a seed-0-only folder)."""
    rates = {"modex-bc": {1: 0.6, 2: 0.4}, "modex-bc-no-history": {1: 0.5, 2: 0.3}}
    both, only0 = tmp_path / "both" / "v1", tmp_path / "only0" / "v1"  # the folder is the version
    t2 = ("modex-bc", "modex-bc-no-history")
    for into in (both, only0):
        run = fake_run(tmp_path / f"r0{into.parent.name}", rates, table2=t2)
        publish(PublishCommand(run, into, "s0"))
    seed1 = fake_run(tmp_path / "r1", {"modex-bc": {1: 0.9, 2: 0.8}}, rng_seed=7)
    publish(PublishCommand(seed1, both, "s1", training_seed=1, training_command="SEED=1 x"))
    rebuild(both, tmp_path / "t_both")
    rebuild(only0, tmp_path / "t_only0")
    table1 = (tmp_path / "t_both" / "table1_feasible.md").read_text()
    assert "2 training seeds]" in table1  # Table 1: the mean over both seeds
    for name in ("table2_feasible.csv", "table2_feasible.tex"):
        assert (tmp_path / "t_both" / name).read_text() == (tmp_path / "t_only0" / name).read_text()


def test_one_training_seed_keeps_the_single_file_numbers(tmp_path):
    run = fake_run(tmp_path / "run", {"modex-bc": {1: 0.5, 2: 0.3}})
    publish(PublishCommand(run, tmp_path / "v1", "only", training_seed=0))
    rebuild(tmp_path / "v1", tmp_path / "t")
    text = (tmp_path / "t" / "table1_feasible.md").read_text()
    assert "training seeds]" not in text and "| Stage 1 |" in text


def test_publish_refuses_what_would_mix_or_repeat(tmp_path):
    run = fake_run(tmp_path / "run", {"modex-bc": {1: 0.5}})
    publish(PublishCommand(run, tmp_path / "v1", "a", training_seed=0))
    with pytest.raises(ResultsError, match="every cell is published already"):
        publish(PublishCommand(run, tmp_path / "v1", "b", training_seed=0))
    other = fake_run(tmp_path / "other", {"modex-bc": {1: 0.5}, "new": {1: 0.2}}, rng_seed=5)
    with pytest.raises(ResultsError, match="already published for this training seed"):
        publish(PublishCommand(other, tmp_path / "v1", "b", training_seed=0))
    with pytest.raises(ResultsError, match="give --training-command"):
        publish(PublishCommand(run, tmp_path / "v1", "c", training_seed=1))
    with pytest.raises(ResultsError, match="exists"):
        publish(PublishCommand(run, tmp_path / "v1", "a", training_seed=1, training_command="x"))
    with pytest.raises(ResultsError, match="holds 'v2' results"):
        publish(PublishCommand(run, tmp_path / "v2", "a"))
    with pytest.raises(ResultsError, match="letters, digits"):
        publish(PublishCommand(run, tmp_path / "v1", "../x", training_seed=1, training_command="x"))
    dev = fake_run(tmp_path / "dev", {"modex-bc": {1: 0.5}}, split="development")
    with pytest.raises(ResultsError, match="development"):
        publish(PublishCommand(dev, tmp_path / "v1", "dev", training_seed=1, training_command="x"))


def test_a_reference_cell_published_before_is_left_out(tmp_path):
    """Table 2's MoDex-BC column is Table 1's cell: a second run holding it publishes only its
    new cells."""
    first = fake_run(tmp_path / "t1", {"modex-bc": {1: 0.5}})
    publish(PublishCommand(first, tmp_path / "v1", "t1"))
    both = tmp_path / "t2"
    both.mkdir()
    (both / RUN_FILE).write_bytes((first / RUN_FILE).read_bytes())
    (both / ROWS_FILE).write_bytes((first / ROWS_FILE).read_bytes())
    fake_run(tmp_path / "extra", {"modex-bc-no-history": {1: 0.3}})
    extra_rec = json.loads((tmp_path / "extra" / RUN_FILE).read_text())
    rec = json.loads((first / RUN_FILE).read_text())
    rec["cells"] += extra_rec["cells"]
    (both / RUN_FILE).write_text(json.dumps(rec))
    rows = gzip.decompress((first / ROWS_FILE).read_bytes())
    rows += gzip.decompress((tmp_path / "extra" / ROWS_FILE).read_bytes())
    (both / ROWS_FILE).write_bytes(gzip.compress(rows))
    dest = publish(PublishCommand(both, tmp_path / "v1", "t2"), log=lambda _: None)
    published = json.loads((dest / RUN_FILE).read_text())["cells"]
    assert [c["name"] for c in published] == ["modex-bc-no-history"]
    _, columns, _ = load_results(tmp_path / "v1")
    assert len(columns[("stage", "feasible", "modex-bc")].rows) == 40


def test_runs_on_other_trials_are_not_combined(tmp_path):
    into = tmp_path / "v1"
    publish(PublishCommand(fake_run(tmp_path / "r0", {"x": {1: 0.5}}), into, "s0"))
    other = fake_run(tmp_path / "r1", {"x": {1: 0.5}}, seeds=[0, 1, 2])
    publish(PublishCommand(other, into, "s1", training_seed=1, training_command="x"))
    with pytest.raises(ResultsError, match="differ in seeds"):
        load_results(into)


def test_corrupt_or_inconsistent_runs_are_named(tmp_path):
    run = fake_run(tmp_path / "run", {"x": {1: 0.5}})
    (run / ROWS_FILE).write_bytes(b"not gzip")
    with pytest.raises(ResultsError, match="corrupt rows file"):
        publish(PublishCommand(run, tmp_path / "v1", "a"))
    run = fake_run(tmp_path / "run2", {"x": {1: 0.5}})
    lines = gzip.decompress((run / ROWS_FILE).read_bytes()).decode().splitlines()
    (run / ROWS_FILE).write_bytes(gzip.compress(("\n".join(lines[:-1]) + "\n").encode()))
    with pytest.raises(ResultsError, match="lists 40 rows"):
        publish(PublishCommand(run, tmp_path / "v1", "a"))
    (run / RUN_FILE).write_text("{")
    with pytest.raises(ResultsError, match="corrupt JSON"):
        publish(PublishCommand(run, tmp_path / "v1", "a"))
    with pytest.raises(ResultsError, match="holds no published run"):
        load_results(tmp_path / "empty")


def test_rows_file_is_deterministic(tmp_path):
    a = fake_run(tmp_path / "a", {"x": {1: 0.5}})
    b = fake_run(tmp_path / "b", {"x": {1: 0.5}})
    assert (a / ROWS_FILE).read_bytes() == (b / ROWS_FILE).read_bytes()


def _tables_cli(*args: str, cwd=REPO) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(
        [sys.executable, "-m", "benchmarks.tables", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip


def test_live_tables_equal_the_tables_rebuilt_from_their_rows(tmp_path):
    """A small live harness run (the expert, stage 1, one trial per OS), published and rebuilt:
    every table file is the same, the rebuilt Markdown only adds its sources line."""
    live = tmp_path / "live"
    args = ["--methods", "expert", "--stages", "1", "--trials", "1", "--tables", "1"]
    res = _tables_cli(*args, "--out", str(live), "--no-progress")
    assert res.returncode == 0, res.stderr[-2000:]
    publish(PublishCommand(live, tmp_path / "v1", "live", training_seed=0))
    res = _tables_cli("--from-results", str(tmp_path / "v1"), "--out", str(tmp_path / "t"))
    assert res.returncode == 0, res.stderr[-2000:]
    for name in ("table1_feasible.md", "failures_feasible.md"):
        rebuilt = (tmp_path / "t" / name).read_text().rstrip("\n").split("\n\n")
        assert rebuilt[-1].startswith("Rows: ")
        assert "\n\n".join(rebuilt[:-1]) + "\n" == (live / name).read_text()
    for name in ("table1_feasible.csv", "table1_feasible.tex"):
        assert (tmp_path / "t" / name).read_bytes() == (live / name).read_bytes()


def test_committed_results_equal_their_rebuild(tmp_path):
    """results/v1/tables is exactly what its committed rows rebuild to (text files; the
    figures must exist on both sides)."""
    committed = REPO / "results" / "v1"
    assert (committed / "runs").is_dir(), "results/v1/runs is missing"
    rebuild(committed, tmp_path)
    want = {p.name for p in (committed / "tables").iterdir()}
    assert {p.name for p in tmp_path.iterdir()} == want
    for name in sorted(want):
        if name.endswith((".md", ".csv", ".tex")):
            assert (tmp_path / name).read_text() == (committed / "tables" / name).read_text(), (
                f"results/v1/tables/{name} differs from its rebuild: run "
                "python -m benchmarks.tables --from-results results/v1"
            )


def test_committed_results_name_their_provenance():
    for folder in sorted((REPO / "results" / "v1" / "runs").iterdir()):
        record = json.loads((folder / RUN_FILE).read_text())
        assert record["benchmark"] == "v1" and record["frozen_manifest"] == "56d12f1a4982"
        assert len(record["commit"]) >= 40 and record["split"] == "evaluation"
        assert isinstance(record["training_seed"], int)
        # a second seed's file stays out of git: its command is what reproduces it
        assert record["training_seed"] == 0 or record["training_command"]


def test_published_training_commands_are_what_a_retraining_skips(tmp_path):
    into = tmp_path / "v1"
    assert published_training_commands(into, "56d12f1a4982") == []
    run = fake_run(tmp_path / "run", {"modex-bc": {1: 0.5}})
    publish(PublishCommand(run, into, "s0"))
    publish(PublishCommand(run, into, "s1", training_seed=1, training_command="SEED=1 sh t.sh"))
    manifest = json.loads((into / "runs" / "s1" / RUN_FILE).read_text())["frozen_manifest"]
    assert published_training_commands(into, manifest) == ["SEED=1 sh t.sh"]
    assert published_training_commands(into, "another") == []
    rebuild(into, tmp_path / "t")
    sources = (tmp_path / "t" / "sources.md").read_text()
    assert "`SEED=1 sh t.sh`" in sources and "checkpoints/README.md" in sources
