"""Files and command lines of the evaluation and benchmark layers: every input and output is
checked before the first trial, a run with trials that could not run says so and exits
non-zero, a killed run leaves no worker behind, and the tables never keep a stale or an
unretried result."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks import all_protocol_split, sequence_video, tables, training_seeds
from benchmarks import selection as selection_cli
from benchmarks.compare import cli as compare_cli
from benchmarks.tables import harness
from modex_policies.core.interface import Policy
from modex_policies.core.registry import Method, get_method, register_method
from modex_policies.evaluation import cli as evaluate
from modex_policies.evaluation import runners, sequences
from modex_policies.evaluation.protocol import MAX_EPISODE_SEED, EvalConfig, trial_specs
from modex_policies.evaluation.trial import seed_everything
from seqgrasp_env.bank import (
    InitStateBank,
    check_bank_file,
    default_bank_path,
    default_eval_bank_path,
)
from seqgrasp_env.outputs import OutputLock
from seqgrasp_env.spaces import ACTION_DIM

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "checkpoints" / "modex_bc_cpu.safetensors"
#: One stage-1 trial of the expert, in this process.
EVAL = ["--method", "expert", "--seeds", "0", "--stages", "1", "--oppositions", "f1"]
EVAL += ["--trials", "1", "--workers", "1", "--no-progress"]
SWEEP = ["--tables", "1", "--seeds", "0", "--stages", "1", "--oppositions", "f1", "--trials", "1"]
SWEEP += ["--workers", "1", "--no-progress"]


class RaisingPolicy(Policy):
    """Every trial raises at its first step: a trial that could not run."""

    def reset(self, env_ids=None):
        pass

    def act_batch(self, obs_batch):
        raise RuntimeError("this policy always fails")


#: While True, TransientPolicy raises (a cause that passes: the next run works).
TRANSIENT = {"fail": True}


class TransientPolicy(Policy):
    def reset(self, env_ids=None):
        pass

    def act_batch(self, obs_batch):
        if TRANSIENT["fail"]:
            raise RuntimeError("a passing failure")
        n = len(next(iter(obs_batch.values())))
        return np.zeros((n, ACTION_DIM), np.float32)


for _name, _cls, _title in (
    ("test-inputs-raises", "RaisingPolicy", "Raises"),
    ("test-inputs-transient", "TransientPolicy", "Transient"),
):
    register_method(
        Method(_name, f"test_eval_inputs:{_cls}", display_name=_title, needs_checkpoint=False),
        replace=True,
    )


@pytest.fixture
def no_trials(monkeypatch):
    """Any trial (stage or full sequence), rollout or selection plan fails the test."""

    def ran(*a, **k):
        raise AssertionError("a trial ran although an input was bad")

    monkeypatch.setattr(runners.EvalRunner, "run_specs", ran)
    monkeypatch.setattr(sequences, "map_on_workers", ran)
    monkeypatch.setattr(selection_cli.ObjectEstimator, "fit_from_env", ran)
    monkeypatch.setattr(sequence_video, "load_policy", ran)
    from benchmarks.compare import rollouts

    monkeypatch.setattr(rollouts, "paired_rollouts", ran)


def _status(main, argv) -> int:
    """``main(argv)``'s exit status, whether returned or raised (tyro's usage errors)."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def _cases(tmp: Path) -> dict:
    """Per CLI that writes: an argv whose output cannot be written, and what the error says."""
    a_file = tmp / "a_file"
    a_file.write_text("x")
    a_dir = tmp / "a_dir"
    a_dir.mkdir()
    absent = str(tmp / "absent")
    return {
        "evaluate": (evaluate.main, ["--out", str(a_file), *EVAL], "is an existing file"),
        "tables": (
            tables.main,
            ["--methods", "expert", "--out", str(a_file), *SWEEP],
            "is an existing file",
        ),
        "compare trials": (
            compare_cli.main,
            ["trials", absent, absent, "--out", str(a_dir)],
            "is an existing folder",
        ),
        "compare rollouts": (
            compare_cli.main,
            ["rollouts", "--init", str(CHECKPOINT), "--iterations", "0", "1"]
            + ["--out", str(a_file / "r.json")],
            "is a file, not a folder",
        ),
        "all_protocol_split": (
            all_protocol_split.main,
            [absent, "--out", str(a_file / "x.md")],
            "is a file, not a folder",
        ),
        "training_seeds": (training_seeds.main, [absent, "--out", str(a_dir)], "existing folder"),
        "selection": (selection_cli.main, ["--out", str(a_file)], "is an existing file"),
        "sequence_video": (sequence_video.main, ["--out", str(a_file)], "is an existing file"),
    }


CLIS = ["evaluate", "tables", "compare trials", "compare rollouts", "all_protocol_split"]
CLIS += ["training_seeds", "selection", "sequence_video"]


@pytest.mark.parametrize("cli", CLIS)
def test_every_cli_refuses_an_unwritable_output_before_its_first_trial(
    cli, tmp_path, capsys, no_trials
):
    main, argv, says = _cases(tmp_path)[cli]
    t0 = time.perf_counter()
    assert _status(main, argv) == 2
    assert time.perf_counter() - t0 < 2.0
    err = capsys.readouterr().err
    assert "--out" in err and says in err, err


def test_a_run_with_trials_that_could_not_run_says_so_first_and_exits_non_zero(tmp_path, capsys):
    argv = [*EVAL[2:], "--method", "test-inputs-raises"]
    assert evaluate.main([*argv, "--out", str(tmp_path / "a")]) == 1
    captured = capsys.readouterr()
    assert captured.out.splitlines()[0].startswith("**1 of 1 trials could not run**")
    assert "this policy always fails" in captured.out.splitlines()[0]
    assert "--allow-invalid" in captured.err
    assert (tmp_path / "a" / "episodes.csv").exists()  # the report is kept
    assert evaluate.main([*argv, "--allow-invalid", "--out", str(tmp_path / "b")]) == 0
    # A run without such trials has no such line.
    assert evaluate.main([*EVAL, "--out", str(tmp_path / "c")]) == 0
    assert "could not run" not in (tmp_path / "c" / "summary.md").read_text()


def test_the_tables_finish_every_column_then_exit_non_zero_naming_the_bad_ones(tmp_path, capsys):
    out = tmp_path / "t"
    argv = ["--methods", "test-inputs-raises", "expert", "--out", str(out), *SWEEP]
    assert tables.main(argv) == 1
    err = capsys.readouterr().err
    assert "trials could not run in Raises (feasible): 1 of 1" in err and "Expert" not in err
    md = (out / "table1_feasible.md").read_text()
    assert "Expert (privileged)" in md and "100.00" in md  # the column after it ran too
    assert tables.main([*argv, "--allow-invalid"]) == 0


def test_a_file_that_is_not_a_bank_is_refused_naming_it(tmp_path, capsys, no_trials):
    with pytest.raises(ValueError, match=f"{CHECKPOINT} is not an init-state bank"):
        check_bank_file(CHECKPOINT)
    with pytest.raises(ValueError, match="is not an init-state bank"):
        InitStateBank.load(CHECKPOINT)
    with pytest.raises(ValueError, match="is not an init-state bank"):
        EvalConfig(stages=(2,), bank=str(CHECKPOINT))
    argv = ["--out", str(tmp_path), "--bank", str(CHECKPOINT), *EVAL]
    argv[argv.index("--stages") + 1] = "2"
    assert evaluate.main(argv) == 2
    assert f"{CHECKPOINT} is not an init-state bank" in capsys.readouterr().err
    check_bank_file(default_eval_bank_path())  # the real banks pass
    check_bank_file(default_bank_path())


def test_duplicate_seeds_stages_and_oppositions_are_refused(tmp_path, capsys, no_trials):
    for flag, values, field in (
        ("--seeds", ["0", "0"], "seeds"),
        ("--stages", ["1", "1"], "stages"),
        ("--oppositions", ["f1", "f1"], "oppositions"),
    ):
        with pytest.raises(ValueError, match=f"EvalConfig.{field} .* more than once"):
            EvalConfig(**{field: tuple(int(v) if v.isdigit() else v for v in values)})
        argv = list(EVAL)
        i = argv.index(flag)
        argv[i + 1 : i + 2] = values
        assert evaluate.main(["--out", str(tmp_path), *argv]) == 2
        assert f"{flag}) lists {values[0]} more than once" in capsys.readouterr().err
        argv = list(SWEEP)
        i = argv.index(flag)
        argv[i + 1 : i + 2] = values
        status = _status(tables.main, ["--methods", "expert", "--out", str(tmp_path), *argv])
        assert status == 2 and "more than once" in capsys.readouterr().err


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    """Running (a zombie, dead but not yet reaped, counts as dead)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_workers_exit_within_10_s_of_a_kill_9_of_evaluate(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    log = tmp_path / "stderr.txt"
    argv = [sys.executable, "-m", "modex_policies.evaluate", "--method", "expert", "--seeds", "0"]
    argv += ["--stages", "1", "--trials", "20", "--workers", "2", "--out", str(tmp_path / "o")]
    with open(log, "w") as err:
        parent = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)
    try:
        # Until both workers exist and a first trial is done (the workers are past start-up).
        deadline = time.time() + 120
        workers: list[int] = []
        while time.time() < deadline and parent.poll() is None:
            workers = _children(parent.pid)
            if len(workers) >= 2 and re.search(r"\b[1-9]\d*/80\b", log.read_text()):
                break
            time.sleep(0.2)
        assert parent.poll() is None and len(workers) >= 2, log.read_text()[-2000:]
    finally:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
    deadline = time.time() + 10
    while any(map(_alive, workers)) and time.time() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)], "workers outlived their killed parent by 10 s"


def test_a_failed_rerun_replaces_the_columns_earlier_report(tmp_path, capsys):
    name = "test-inputs-flaky"
    expert = get_method("expert").policy_class
    register_method(
        Method(name, expert, display_name="Flaky", needs_checkpoint=False), replace=True
    )
    out = tmp_path / "t"
    argv = ["--methods", name, "--out", str(out), *SWEEP]
    assert tables.main(argv) == 0
    report = out / "reports" / f"{name}_feasible"
    assert "100.00" in (report / "summary.md").read_text()
    register_method(
        Method(name, "no_such_module:Nothing", "Flaky", needs_checkpoint=False), replace=True
    )
    assert tables.main(argv) == 0
    assert "Flaky: failed" in (out / "table1_feasible.md").read_text()
    assert sorted(p.name for p in report.iterdir()) == ["summary.md"]
    text = (report / "summary.md").read_text()
    assert text.startswith("**Flaky (feasible): failed**") and "100.00" not in text
    assert not list((out / "reports").glob(".*stale*"))


def test_outputs_inside_the_package_and_a_busy_folder_are_refused(tmp_path, capsys, no_trials):
    manifest = ROOT / "seqgrasp_env" / "assets" / "manifest.json"
    before = manifest.read_bytes()
    # A folder inside the package's assets (were the check missing, a run would write there,
    # never over the manifest itself).
    inside = ROOT / "seqgrasp_env" / "assets" / "test_eval_inputs_out"
    assets = str(inside)
    assert tables.main(["--methods", "expert", "--out", assets, *SWEEP]) == 2
    assert "inside the installed package" in capsys.readouterr().err
    assert evaluate.main(["--out", assets, *EVAL]) == 2
    assert "inside the installed package" in capsys.readouterr().err
    assert manifest.read_bytes() == before and not inside.exists()
    out = tmp_path / "busy"
    with OutputLock(out):  # another run is writing there
        assert evaluate.main(["--out", str(out), *EVAL]) == 2
        assert "being written by another run" in capsys.readouterr().err
        assert tables.main(["--methods", "expert", "--out", str(out), *SWEEP]) == 2
        assert "being written by another run" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [".lock"]


def test_a_trial_that_could_not_run_is_run_again_on_the_next_run(tmp_path, capsys):
    cfg = EvalConfig(stages=(1,), oppositions=("f1",), trials_per_os=1, seeds=(0,), horizon=3,
                     workers=1, show_progress=False)  # fmt: skip
    TRANSIENT["fail"] = True
    try:
        first = harness.evaluate_method("test-inputs-transient", None, cfg, tmp_path)
    finally:
        TRANSIENT["fail"] = False
    assert [r["valid"] for r in first.rows] == [False]
    capsys.readouterr()
    again = harness.evaluate_method("test-inputs-transient", None, cfg, tmp_path)
    assert "0 of 1 trials cached, 1 to run (1 that could not run last time)" in (
        capsys.readouterr().out
    )
    assert [r["valid"] for r in again.rows] == [True] and again.rows[0]["steps"] == 3
    harness.evaluate_method("test-inputs-transient", None, cfg, tmp_path)
    assert "1 of 1 trials cached, 0 to run" in capsys.readouterr().out  # a valid row is kept


def test_tables_refuse_fewer_than_one_trial(tmp_path, capsys, no_trials):
    assert _status(tables.main, ["--trials", "0", "--out", str(tmp_path)]) == 2
    assert "--trials must be >= 1" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--trials must be >= 1"):
        tables.TablesCommand(trials=-3)


def test_tables_refuse_a_negative_sequence_count(tmp_path, capsys, no_trials):
    assert _status(tables.main, ["--sequences", "-1", "--out", str(tmp_path)]) == 2
    assert "--sequences must be >= 0" in capsys.readouterr().err


def test_an_explicit_checkpoint_that_is_missing_or_names_no_column_is_refused(
    tmp_path, capsys, no_trials
):
    missing = tmp_path / "none.safetensors"
    base = ["--methods", "expert", "modex-bc", "--out", str(tmp_path / "t"), *SWEEP]
    assert tables.main([*base, f"--checkpoint=modex-bc={missing}"]) == 2
    assert f"--checkpoint modex-bc={missing}: {missing} does not exist" in (capsys.readouterr().err)
    assert tables.main([*base, f"--checkpoint=no-such-method={CHECKPOINT}"]) == 2
    assert "unknown method 'no-such-method'" in capsys.readouterr().err
    assert tables.main([*base, f"--checkpoint=modex={CHECKPOINT}"]) == 2  # modex: not a column
    assert "modex is no column of this run" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


def test_a_start_seed_whose_episode_seeds_overflow_is_refused(tmp_path, capsys, no_trials):
    with pytest.raises(ValueError, match=r"--start-seed\) must be in 0\.\.\d+"):
        EvalConfig(start_seed=2**64)
    assert evaluate.main(["--out", str(tmp_path), *EVAL, "--start-seed", str(2**64)]) == 2
    assert "--start-seed) must be in 0.." in capsys.readouterr().err
    highest = int(re.search(r"0\.\.(\d+)", _error(lambda: EvalConfig(start_seed=-1))).group(1))
    cfg = EvalConfig(start_seed=highest)  # the top of the range: every seed fits
    top = max(s.env_seed for s in trial_specs(cfg))
    assert top == MAX_EPISODE_SEED
    seed_everything(top)  # torch, numpy and python take it
    with pytest.raises(ValueError):
        EvalConfig(start_seed=highest + 1)


def _error(make) -> str:
    try:
        make()
    except ValueError as e:
        return str(e)
    raise AssertionError("no error")
