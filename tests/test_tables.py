"""The benchmark harness (benchmarks/tables/): a tiny sweep writes every file, the cache
resumes after a kill (torn last line included) without re-running finished trials, a change of
the key re-evaluates, and a method that raises is reported as failed while the others complete."""

import json
from dataclasses import replace

import numpy as np
import pytest

from benchmarks import tables
from benchmarks.tables import failures, harness, methods, table_writers
from modex_policies.core.interface import Policy
from modex_policies.core.registry import Method, register_method
from modex_policies.evaluation import cache, protocol


class RaisingPolicy(Policy):
    """A method whose act fails: the harness must list it as failed, not crash."""

    def reset(self, env_ids=None):
        pass

    def act_batch(self, obs_batch):
        raise RuntimeError("this policy always fails")


register_method(
    Method(
        "test-raises", "test_tables:RaisingPolicy", display_name="Raises", needs_checkpoint=False
    ),
    replace=True,
)
register_method(
    Method(
        "test-missing-class",
        "no_such_module:Nothing",
        display_name="Missing",
        needs_checkpoint=False,
    ),
    replace=True,
)

SWEEP = ["--stages", "1", "--oppositions", "f1", "--trials", "2", "--workers", "1", "--no-progress"]


def test_tiny_sweep_files_cache_and_failures(tmp_path, capsys, monkeypatch):
    out = tmp_path / "t"
    # A shipped checkpoint that is missing makes its column "not available" (an explicit
    # --checkpoint that is missing is refused instead: test_eval_inputs).
    monkeypatch.setitem(methods.SHIPPED, "modex", "checkpoints/no_such_file.safetensors")
    assert (
        tables.main(
            [
                "--methods",
                "expert",
                "test-raises",
                "test-missing-class",
                "modex",
                "--tables",
                "1",
                "--out",
                str(out),
                *SWEEP,
            ]
        )
        == 1  # every column done, then non-zero: a column has trials that could not run
    )
    assert "trials could not run in Raises (feasible): 2 of 2" in capsys.readouterr().err
    for name in (
        "table1_feasible.md",
        "table1_feasible.csv",
        "table1_feasible.tex",
        "failures_feasible.md",
        "heatmap_feasible.png",
        "bars_feasible.png",
        "episodes.csv",
        "manifest.json",
    ):
        assert (out / name).stat().st_size > 0, name
    md = (out / "table1_feasible.md").read_text()
    assert "Expert (privileged)" in md and "| Stage 1 |" in md and "| Average |" in md
    # A policy that raises mid-episode: each trial is a listed failure (not a lost column)...
    assert "Raises" in md and "Raises: failed" not in md
    failures = (out / "failures_feasible.md").read_text()
    assert "Trials that could not run: 2." in failures
    assert failures.count("RuntimeError at step 0: this policy always fails") == 2
    assert "Missing: failed:" in md  # ...one that cannot even load is a failed column
    assert "MoDex: not available" in md  # its checkpoint does not exist
    assert "OS respected %" in md
    assert not (out / "table2_feasible.md").exists()
    rows = (out / "table1_feasible.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 4  # header + (stage 1, average) x 4 methods
    episodes = (out / "episodes.csv").read_text().splitlines()
    assert len(episodes) == 1 + 2 + 2  # two expert trials, two that raised
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["context"]["feasible"]["manifest"] and manifest["trials_per_os"] == 2
    assert len(manifest["episode_specs"]["feasible"]) == 2
    assert manifest["frozen_manifest"]["env"]["model_digest"]  # env defaults, data and banks
    # Re-running evaluates nothing: every trial comes from the cache.
    capsys.readouterr()
    assert tables.main(["--methods", "expert", "--tables", "1", "--out", str(out), *SWEEP]) == 0
    assert "2 of 2 trials cached, 0 to run" in capsys.readouterr().out
    # Strict (the paper profile's rule): the method with trials that could not run gets no
    # rate, the others are reported as before.
    assert (
        tables.main(
            [
                "--methods",
                "expert",
                "test-raises",
                "--tables",
                "1",
                "--strict",
                "--allow-invalid",
                "--out",
                str(out),
                *SWEEP,
            ]
        )
        == 0
    )
    md = (out / "table1_feasible.md").read_text()
    assert "Raises: refused: 2 of 2 trials could not run" in md
    assert "| refused |" in md and "100.00" in md  # the expert's stage 1 is still there
    assert methods.PROFILES["paper"].strict and not methods.PROFILES["quick"].strict


def test_column_report_is_the_standalone_evaluation_report(tmp_path, monkeypatch):
    """Each harness column is also written as the report ``modex_policies.evaluate`` writes, and
    it is that report: same summary and metrics for the same trials, so a checkpoint's
    ``*.eval.md`` can come from a harness run."""
    from modex_policies.evaluation import cli as evaluate

    monkeypatch.setitem(methods.SHIPPED, "modex", "checkpoints/no_such_file.safetensors")
    out = tmp_path / "t"
    assert (
        tables.main(
            [
                "--methods",
                "expert",
                "modex",
                "--tables",
                "1",
                "--out",
                str(out),
                *SWEEP,
            ]
        )
        == 0
    )
    alone = tmp_path / "alone"
    assert (
        evaluate.main(
            [
                "--method",
                "expert",
                "--seeds",
                "0",
                "--stages",
                "1",
                "--oppositions",
                "f1",
                "--trials",
                "2",
                "--workers",
                "1",
                "--no-progress",
                "--out",
                str(alone),
            ]
        )
        == 0
    )
    report = out / "reports" / "expert_feasible"
    assert (report / "summary.md").read_text() == (alone / "summary.md").read_text()
    assert json.loads((report / "metrics.json").read_text()) == json.loads(
        (alone / "metrics.json").read_text()
    )
    assert not (out / "reports" / "modex_feasible").exists()  # not available: no rows, no report


def test_table2_columns_are_the_papers_ablations(tmp_path, monkeypatch):
    """Table 2: MoDex-BC from its checkpoint, every variant without a checkpoint listed as not
    available, the paper's ablation numbers beside ours."""
    out = tmp_path / "t2"
    unshipped = tuple(
        v if v.name == "modex-bc" else replace(v, checkpoint="checkpoints/no_such.safetensors")
        for v in methods.TABLE2
    )  # as if only MoDex-BC were shipped (an explicit missing --checkpoint is refused)
    monkeypatch.setattr(methods, "TABLE2", unshipped)
    missing = []
    assert (
        tables.main(
            [
                "--tables",
                "2",
                "--out",
                str(out),
                *missing,
                "--stages",
                "1",
                "--oppositions",
                "f1",
                "--trials",
                "1",
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    md = (out / "table2_feasible.md").read_text()
    assert "Table 2 (ablations)" in md and "(57.08 ± 2.57)" in md  # the paper's MoDex-BC
    for v in methods.TABLE2[1:]:
        assert f"- {v.title}: not available" in md
    assert not (out / "table1_feasible.md").exists()
    rows = (out / "table2_feasible.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * len(methods.TABLE2)
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["name"] for e in manifest["table2"]["feasible"]] == [v.name for v in methods.TABLE2]
    # each column names the manifest its checkpoint was trained under (the shipped MoDex-BC:
    # today's); a missing checkpoint has none
    from seqgrasp_env.data.manifest import manifest_id

    trained = {e["name"]: e["trained_on_manifest"] for e in manifest["table2"]["feasible"]}
    assert trained["modex-bc"] == manifest_id()
    assert all(trained[v.name] is None for v in methods.TABLE2 if v.name != "modex-bc")
    # ... and the Markdown says it too, beside the manifest the trials ran on
    assert f"Trials ran on manifest `{manifest_id()}`" in md
    assert f"MoDex-BC: `{manifest_id()}`." in md


def test_table_markdown_flags_a_checkpoint_trained_on_other_data(tmp_path):
    """A column whose checkpoint was trained under another manifest (or before the key) is
    marked in the table text, not only in manifest.json."""
    from safetensors.torch import load_file, save_file

    from modex_policies.core.checkpoint import checkpoint_metadata
    from seqgrasp_env.data.manifest import manifest_id

    shipped = "checkpoints/modex_bc_cpu.safetensors"
    meta, weights = checkpoint_metadata(shipped), load_file(shipped)
    other, legacy = tmp_path / "other.safetensors", tmp_path / "legacy.safetensors"
    save_file(weights, other, metadata={**meta, "trained_on_manifest": "a858a4d7166e"})
    save_file(
        weights, legacy, metadata={k: v for k, v in meta.items() if k != "trained_on_manifest"}
    )
    cols = [
        cache.MethodResult("modex-bc", "Today", shipped),
        cache.MethodResult("modex-bc", "Other", str(other), name="o"),
        cache.MethodResult("modex-bc", "Legacy", str(legacy), name="l"),
        cache.MethodResult(
            "modex-bc", "Gone", str(tmp_path / "none"), name="g", status="not available"
        ),
        cache.MethodResult("expert", "Expert", None, name="e"),
    ]
    text = "\n".join(table_writers.training_manifest_lines(cols))
    assert f"Trials ran on manifest `{manifest_id()}`" in text
    assert f"Today: `{manifest_id()}`;" in text
    assert "Other: `a858a4d7166e` (**not** this table's manifest)" in text
    assert "Legacy: not recorded" in text
    assert "Gone" not in text and "Expert" not in text  # no rate, or no checkpoint
    assert table_writers.training_manifest_lines([cols[-1]]) == []


def test_ray_backend_gives_the_local_rows(tmp_path):
    """The same specs as Ray tasks (a local ray.init) give the rows of local workers."""
    pytest.importorskip("ray", reason="the bench extra (ray) is not installed")
    from modex_policies.evaluation.protocol import EvalConfig

    cfg = EvalConfig(
        stages=(1,),
        oppositions=("f1", "f3"),
        trials_per_os=1,
        seeds=(0,),
        workers=1,
        show_progress=False,
    )
    local = harness.evaluate_method("expert", None, cfg, tmp_path / "local")
    remote = harness.evaluate_method(
        "expert", None, replace(cfg, backend="ray", workers=2), tmp_path / "ray"
    )
    assert local.status == remote.status == "ok", (local.error, remote.error)
    key = protocol.spec_id
    assert sorted(local.rows, key=key) == sorted(remote.rows, key=key)


def test_resume_after_a_kill_runs_only_the_missing_trials(tmp_path, capsys):
    from modex_policies.evaluation.protocol import EvalConfig

    cfg = EvalConfig(
        stages=(1,),
        oppositions=("f2",),
        trials_per_os=3,
        seeds=(0,),
        workers=1,
        show_progress=False,
    )
    full = harness.evaluate_method("expert", None, cfg, tmp_path / "a")
    assert full.status == "ok" and len(full.rows) == 3
    (path,) = (tmp_path / "a").glob("expert-*.jsonl")
    lines = path.read_text().splitlines()
    # A kill after the first trial, in the middle of writing the second.
    path.write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    capsys.readouterr()
    resumed = harness.evaluate_method("expert", None, cfg, tmp_path / "a")
    assert "1 of 3 trials cached, 2 to run" in capsys.readouterr().out
    key = lambda r: protocol.spec_id(r)  # noqa: E731
    assert sorted(map(key, resumed.rows)) == sorted(map(key, full.rows))
    for a, b in zip(sorted(resumed.rows, key=key), sorted(full.rows, key=key), strict=True):
        assert a["success"] == b["success"] and np.isclose(a["target_dz"], b["target_dz"])
    assert (
        failures.failure_kind(
            {"success": False, "valid": True, "note": "", "held_all": True, "target_dz": None}
        )
        == "target not lifted"
    )
    assert len(cache.read_cache(path)) == 3
    # Another protocol is another key: a new cache file, not mixed rows.
    other = harness.evaluate_method(
        "expert", None, cfg.__class__(**{**cfg.__dict__, "protocol": "all"}), tmp_path / "a"
    )
    assert other.status == "ok" and len(list((tmp_path / "a").glob("expert-*.jsonl"))) == 2


def test_failure_kinds_and_bad_arguments(tmp_path):
    base = {"success": False, "valid": True, "note": "", "held_all": True, "target_dz": 0.0}
    assert failures.failure_kind({**base, "success": True}) is None
    assert failures.failure_kind({**base, "valid": False}) == "could not run"
    assert failures.failure_kind({**base, "note": "planner_failure: x"}) == "planner failure"
    assert failures.failure_kind({**base, "held_all": False}) == "held object dropped"
    assert failures.failure_kind(base) == "target not lifted"
    assert failures.failure_kind({**base, "hand_table_steps": 3}) == "hand-table collision"
    assert (
        failures.failure_kind({**base, "target_held": True, "os_respected": False})
        == "wrong fingers"
    )
    assert (
        failures.failure_kind({**base, "target_held": True, "os_respected": True})
        == "target not lifted"
    )
    lifted = {**base, "target_dz": 0.05, "hand_table_steps": 3, "target_held": True}
    assert failures.failure_kind(lifted).startswith("timeout")
    assert tables.main(["--checkpoint", "modex-bc", "--out", str(tmp_path)]) == 2
    with pytest.raises(ValueError, match="unknown method"):
        methods.checkpoints_for(["no-such-method"], [])


def test_full_sequence_table(tmp_path, capsys):
    """--sequences: every Table 1 method through whole 3-object episodes, cached, tabulated."""
    from modex_policies.evaluation.sequences import sequence_specs

    specs = sequence_specs((0, 1), 12)
    assert specs[10].sequence == specs[0].sequence == "f2>f1>f3"  # the ten sequences in turn
    assert len({s.env_seed for s in specs}) == 24 and min(s.env_seed for s in specs) >= 300_000
    out = tmp_path / "seq"
    args = [
        "--methods",
        "expert",
        "test-raises",
        "--tables",
        "1",
        "--stages",
        "1",
        "--oppositions",
        "f1",
        "--trials",
        "1",
        "--sequences",
        "2",
        "--workers",
        "1",
        "--no-progress",
        "--allow-invalid",  # Raises' trials could not run, on purpose
        "--out",
        str(out),
    ]
    assert tables.main(args) == 0
    md = (out / "full_sequence.md").read_text()
    assert "| >= 3 held |" in md and "Raises: failed" not in md
    assert (
        md.count("could not run (counted as 0 held): RuntimeError: this policy always fails") == 2
    )
    rows = (out / "full_sequence.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 2
    expert = [r for r in rows if r.startswith("expert,ok,1,")]
    assert expert and float(expert[0].split(",")[3]) > 0  # the expert grasps at least one
    capsys.readouterr()
    assert tables.main(args) == 0
    assert "2 of 2 trials cached, 0 to run" in capsys.readouterr().out
    # --clutter: the same trials with all three objects on the table, a cache file of its own;
    # a method that reads the partial cloud is not evaluated there
    assert tables.main(args + ["--clutter", "--methods", "expert", "modex-bc"]) == 0
    out_text = capsys.readouterr().out
    assert "Expert (privileged) (full sequence (clutter)): 0 of 2 trials cached" in out_text
    md = (out / "full_sequence_clutter.md").read_text()
    assert "clutter scene" in md and "MoDex-BC: not evaluated" in md
    clutter_rows = (out / "full_sequence_clutter.csv").read_text().splitlines()
    assert any(r.startswith("expert,ok,1,") for r in clutter_rows)
    assert any(r.startswith("modex-bc,not evaluated,1,") for r in clutter_rows)


def test_robust_and_unseen_profiles_report_the_drop(tmp_path):
    out = tmp_path / "rob"
    assert (
        tables.main(
            [
                "--methods",
                "expert",
                "--tables",
                "1",
                "--robust",
                "--unseen",
                "--stages",
                "1",
                "2",
                "--oppositions",
                "f1",
                "--trials",
                "2",
                "--workers",
                "1",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    md = (out / "robustness_feasible.md").read_text()
    assert "SeqGrasp-Robust-v0" in md and "nominal" in md and "drop" in md
    rows = (out / "robustness_feasible.csv").read_text().splitlines()
    assert len(rows) == 1 + 3  # stages 1, 2 and average, one method
    assert "held-out set" in (out / "unseen_feasible.md").read_text()
    assert len((out / "unseen_feasible.csv").read_text().splitlines()) == 1 + 3
    # the variant trials are their own cache entries (env id / env options in the key): nominal,
    # robust, training objects on the mesh model, unseen objects
    assert len(list((out / "cache").glob("expert-*.jsonl"))) == 4
    episodes = [
        json.loads(x)
        for f in (out / "cache").glob("expert-*.jsonl")
        for x in f.read_text().splitlines()
    ]
    assert all(e["valid"] for e in episodes)  # stage-2 starts from the bank with unseen targets


def test_bold_goes_to_the_best_method_on_the_policy_observation():
    """Neither the expert (simulator) nor SeqDiffuser (full object clouds) can be the bold one."""

    def result(method, rate):
        rows = [{"seed": 0, "stage": 1, "success": i < rate} for i in range(10)]
        return cache.MethodResult(method, method, None, rows=rows)

    t = table_writers.table1(
        [
            result("expert", 10),
            result("seqdiffuser", 9),
            result("modex-bc", 7),
            result("bc-rnn", 3),
        ],
        stages=(1,),
        seeds=(0,),
    )
    assert t["best"][1] == {"modex-bc"} and t["stats"][1]["seqdiffuser"]["mean"] == 90.0
    # A tie bolds every tied column; a row where the best is 0 % bolds nothing.
    tie = table_writers.table1(
        [result("modex-bc", 7), result("bc-rnn", 7), result("ppo", 2)], stages=(1,), seeds=(0,)
    )
    assert tie["best"][1] == {"modex-bc", "bc-rnn"}
    zero = table_writers.table1(
        [result("modex-bc", 0), result("bc-rnn", 0)], stages=(1,), seeds=(0,)
    )
    assert zero["best"][1] == set()


def test_paper_cells_are_the_papers_own_numbers():
    """The Average row quotes the paper's printed mean and std (Table 1 only, all three
    stages); Table 2 and a stage subset get no invented paper average."""
    assert table_writers.paper_cell("modex-bc", None) == "49.72 ± 0.71"
    assert table_writers.paper_cell("modex-bc", None, paper=methods.PAPER_TABLE1) == "49.72 ± 0.71"
    assert table_writers.paper_cell("seqdiffuser", None) == "0.56"
    assert table_writers.paper_cell("modex-bc", None, stages=(1,)) == ""
    assert table_writers.paper_cell("modex-bc", None, paper=methods.PAPER_TABLE2) == ""
    assert (
        table_writers.paper_cell("modex-no-grasp", 2, paper=methods.PAPER_TABLE2) == "47.50 ± 2.04"
    )
    assert table_writers.paper_cell("expert", 1) == ""


def test_clutter_without_sequences_is_refused(tmp_path, capsys):
    assert tables.main(["--clutter", "--out", str(tmp_path)]) == 2  # quick profile plays none
    assert "--clutter plays full sequences" in capsys.readouterr().err


def test_row_code_digest_follows_the_import_graph_not_docs(tmp_path):
    """The cache key's code digest covers exactly the files the root modules import (at the top
    or inside a function, absolute or relative, and their packages' data), so it changes with
    any byte of them (even uncommitted) and not with docs, byte-code or a file nothing imports."""
    pkg = tmp_path / "seqgrasp_env"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "assets").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "law.py").write_text("GAIN = 150\n")
    (pkg / "assets" / "bank.npz").write_bytes(b"bank")
    (pkg / "runner.py").write_text(
        "from .sub import law\n\ndef run():\n    from seqgrasp_env import lazy  # noqa\n"
    )
    (pkg / "lazy.py").write_text("import numpy\n")
    (pkg / "train.py").write_text("from seqgrasp_env import runner\nEPOCHS = 1\n")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "table.md").write_text("| a |\n")
    roots = ("seqgrasp_env.runner",)
    files = {str(f.relative_to(tmp_path)) for f in cache.row_code_files(tmp_path, roots)}
    assert files == {
        "seqgrasp_env/__init__.py",
        "seqgrasp_env/assets/bank.npz",
        "seqgrasp_env/runner.py",
        "seqgrasp_env/lazy.py",
        "seqgrasp_env/sub/__init__.py",
        "seqgrasp_env/sub/law.py",
    }
    first = cache.row_code_digest(tmp_path, roots)
    (tmp_path / "docs" / "table.md").write_text("| b |\n")
    (pkg / "train.py").write_text("from seqgrasp_env import runner\nEPOCHS = 2\n")
    (pkg / "sub" / "__pycache__").mkdir()
    (pkg / "sub" / "__pycache__" / "law.cpython-311.pyc").write_bytes(b"\0")
    assert cache.row_code_digest(tmp_path, roots) == first
    (pkg / "sub" / "law.py").write_text("GAIN = 151\n")
    changed = cache.row_code_digest(tmp_path, roots)
    assert changed != first
    (pkg / "lazy.py").write_text("import numpy as np\n")  # a lazily imported module counts
    assert cache.row_code_digest(tmp_path, roots) not in (first, changed)
    with pytest.raises(FileNotFoundError, match="row code"):
        cache.row_code_digest(tmp_path, ("seqgrasp_env.missing",))
    assert "row_code" in cache.package_context() and "commit" not in cache.package_context()


def test_the_repository_row_code_is_the_env_and_policies_not_the_trainers():
    """The repository's computed row code holds the env, the trial runners, every registered
    method's policy module and its data, and none of the trainers, tables or comparison tools
    (an edit to those keeps every cached row)."""
    from modex_policies.core.registry import methods

    files = {str(f.relative_to(cache.REPO)) for f in cache.row_code_files()}
    for needed in (
        "seqgrasp_env/env.py",
        "seqgrasp_env/physics.py",
        "seqgrasp_env/rewards.py",
        "seqgrasp_env/assets/eval_states.npz",
        "seqgrasp_env/native/osc_plugin.c",
        "modex_policies/evaluation/runners.py",
        "modex_policies/evaluation/trial.py",
        "modex_policies/evaluation/vector.py",
        "modex_policies/core/checkpoint.py",
        "modex_policies/modex/policy.py",
        "modex_policies/privileged_expert.py",
        "baselines/bc_rnn/policy.py",
        "baselines/ppo/policy.py",
        "baselines/seqdiffuser/policy.py",
        "modex_policies/evaluation/sequences.py",
    ):
        assert needed in files, needed
    for method in methods().values():
        path = cache.module_file(method.policy_class.partition(":")[0])
        if path is not None:  # a test's own methods live outside the project
            assert str(path.relative_to(cache.REPO)) in files, method
    for trainer in (
        "modex_policies/core/training.py",
        "modex_policies/modex/finetune.py",
        "modex_policies/modex/dppo.py",
        "modex_policies/modex/train.py",
        "baselines/bc_rnn/train.py",
        "baselines/ppo/train.py",
        "baselines/seqdiffuser/train.py",
        "modex_policies/evaluation/cli.py",
        "benchmarks/tables/cli.py",
        "benchmarks/tables/table_writers.py",
    ):
        assert (cache.REPO / trainer).is_file(), trainer
        assert trainer not in files, trainer
    assert not any(f.startswith(("tests/", "docs/")) for f in files)


def test_table_markdown_gives_each_chunked_columns_executed_action_steps(tmp_path):
    """The T_a / T_p of every chunked checkpoint is in the table text, and a table whose chunked
    columns execute different T_a says so (MoDex-BC at 16 beside a MoDex fine-tuned at 8)."""
    from modex_policies.core.checkpoint import convert_policy

    shipped = "checkpoints/modex_bc_cpu.safetensors"
    ta = table_writers.checkpoint_action_steps(shipped)
    assert ta is not None and ta[0] <= ta[1]
    other = tmp_path / "ta4.safetensors"
    convert_policy(shipped, other, None, n_action_steps=4)
    same = [
        cache.MethodResult("modex-bc", "A", shipped),
        cache.MethodResult("modex-bc", "B", shipped, name="b"),
        cache.MethodResult("expert", "Expert", None, name="e"),
    ]
    text = "\n".join(table_writers.action_steps_lines(same))
    assert f"A {ta[0]} / {ta[1]}; B {ta[0]} / {ta[1]}." in text and "different" not in text
    assert "Expert" not in text
    mixed = same[:1] + [cache.MethodResult("modex-bc", "Short", str(other), name="s")]
    text = "\n".join(table_writers.action_steps_lines(mixed))
    assert f"Short 4 / {ta[1]}" in text and "execute different T_a" in text
    assert table_writers.action_steps_lines(same[-1:]) == []
    assert table_writers.checkpoint_action_steps(tmp_path / "missing.safetensors") is None


def test_table2_refuses_a_checkpoint_that_is_not_its_columns_ablation(tmp_path):
    """A ``--checkpoint`` override of the wrong kind is refused before any evaluation, naming
    the key: MoDex-BC (with history) in the w/o history column, a DPPO file that records
    another reward ablation in w/o r_grasp; a file that does not record the key passes."""
    import json

    from safetensors.torch import load_file, save_file

    from modex_policies.core.checkpoint import checkpoint_metadata

    shipped = "checkpoints/modex_bc_cpu.safetensors"
    with pytest.raises(
        ValueError, match=r"not a 'w/o grasp history' checkpoint: use_history = True"
    ):
        methods.table2_checkpoints([f"modex-bc-no-history={shipped}"])
    dppo = "checkpoints/modex_no_grasp_cpu.safetensors"
    meta, weights = checkpoint_metadata(dppo), load_file(dppo)
    assert meta["reward_without"] == "grasp"  # the shipped file records its ablation
    assert dict(methods.table2_checkpoints([f"modex-no-grasp={dppo}"]))
    unrecorded = tmp_path / "unrecorded.safetensors"  # a file from before the key: not checked
    save_file(
        weights, unrecorded, metadata={k: v for k, v in meta.items() if k != "reward_without"}
    )
    assert dict(methods.table2_checkpoints([f"modex-no-grasp={unrecorded}"]))
    other = tmp_path / "maintain.safetensors"
    save_file(weights, other, metadata={**meta, "reward_without": "maintain"})
    with pytest.raises(
        ValueError, match=r"reward_without = 'maintain' \(the column needs 'grasp'\)"
    ):
        methods.table2_checkpoints([f"modex-no-grasp={other}"])
    no_os = tmp_path / "no_os.safetensors"
    config = {**json.loads(meta["config"]), "use_os_conditioning": False}
    save_file(weights, no_os, metadata={**meta, "config": json.dumps(config)})
    with pytest.raises(ValueError, match="use_os_conditioning = False"):
        methods.table2_checkpoints([f"modex={no_os}"])
    assert (
        tables.main(
            ["--tables", "2", "--checkpoint", f"modex-bc={no_os}", "--out", str(tmp_path / "out")]
        )
        == 2
    )  # a clear CLI error, no run


def test_all_protocol_writes_the_feasible_infeasible_command_split(tmp_path):
    """On ``all`` the harness splits stages 2-3 by whether the command can still be done after
    the start's history (each row's ``start_history``); the counts cover every trial."""
    import re

    out = tmp_path / "t"
    assert (
        tables.main(
            [
                "--methods",
                "expert",
                "--tables",
                "1",
                "--protocols",
                "all",
                "--stages",
                "2",
                "--oppositions",
                "f3",
                "f4",
                "--trials",
                "3",
                "--workers",
                "1",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = (out / "commands_all.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| Expert"))
    counts = [int(n) for n in re.findall(r"\((\d+)\)", row)]
    assert sum(counts[:2]) == 2 * 3 and counts[2:] == [0, 0]  # stage 2 only
    episodes = (out / "episodes.csv").read_text().splitlines()
    assert "start_history" in episodes[0]
    assert not (out / "commands_feasible.md").exists()


def test_labelled_variants_run_their_methods_file_beside_its_column(tmp_path, capsys):
    """--variants: the variant's column is its method's file with the test-time setting (its
    own cache file, its setting in run.json), beside the method's column; the rebuilt table
    equals the live one."""
    from benchmarks.tables.publish import PublishCommand, publish
    from benchmarks.tables.rebuild import rebuild
    from benchmarks.tables.store import RUN_FILE

    out = tmp_path / "v"
    args = ["--tables", "1", "--methods", "bc-rnn", "--variants", "bc-rnn-window"]
    args += ["--out", str(out), *SWEEP]
    assert tables.main(args) == 0
    md = (out / "variants_feasible.md").read_text()
    assert md.startswith("Labelled variants") and "BC-RNN, LSTM over the last 10 steps" in md
    assert len(list((out / "cache").glob("bc-rnn-*.jsonl"))) == 2  # its own key
    record = json.loads((out / RUN_FILE).read_text())
    # the method's column beside the variant is a cell of its own (the same file, as trained)
    assert record["tables"]["variants"] == ["bc-rnn-window-base", "bc-rnn-window"]
    facts = {c["name"]: c["facts"] for c in record["cells"]}
    assert facts["bc-rnn-window"]["test_time"] == {"rollout": "window"}
    assert "test_time" not in facts["bc-rnn-window-base"] and "test_time" not in facts["bc-rnn"]
    assert facts["bc-rnn-window-base"] == facts["bc-rnn"]
    provenance = json.loads(
        (out / "reports" / "bc-rnn-window_feasible" / "provenance.json").read_text()
    )
    assert provenance["test_time"] == {"rollout": "window"}
    episodes = (out / "episodes.csv").read_text().splitlines()[1:]
    assert sum(",bc-rnn-window," in line for line in episodes) == 2  # 2 trials, f1, stage 1
    publish(PublishCommand(out, tmp_path / "v1", "run", training_seed=0))
    rebuild(tmp_path / "v1", tmp_path / "t")
    rebuilt = (tmp_path / "t" / "variants_feasible.md").read_text().rstrip("\n").split("\n\n")
    assert "\n\n".join(rebuilt[:-1]) + "\n" == md
    # the variant's own name takes an override; a missing file is refused before any trial,
    # as is an unknown variant
    assert tables.main([*args, "--checkpoint", "bc-rnn-window=no_such.safetensors"]) == 2
    assert tables.main([*args[:5], "no-such-variant", *args[6:]]) == 2
    assert "name labelled variants" in capsys.readouterr().err
    assert tables.main([*args[:5], *args[6:]]) == 2  # --variants naming none
    assert "(none given)" in capsys.readouterr().err
    # an override of a variant that is not run is no column of this run
    other = ["--checkpoint", "seqdiffuser-first=checkpoints/seqdiffuser_cpu.safetensors"]
    assert tables.main([*args, *other]) == 2
    assert "no column of this run" in capsys.readouterr().err
    assert tables.main(["--tables", "--selection", "--out", str(tmp_path / "s")]) == 2
    assert tables.main(["--tables", "--selection", "expert", "--split", "development",
                        "--out", str(tmp_path / "s")]) == 2  # fmt: skip
    assert "no development split" in capsys.readouterr().err
