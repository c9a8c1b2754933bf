"""A run folder is never destroyed by a second run: a fresh run into a folder that holds a run
is refused (naming --resume and --overwrite) and leaves the first run's files untouched;
``--overwrite`` deletes them first, saying so; ``--resume`` continues. For every trainer CLI
(MoDex-BC, DPPO, BC-RNN, SeqDiffuser; the PPO one in test_ppo_baseline)."""

import csv
import sys
from pathlib import Path

import pytest
import torch

from modex_policies.core.state_io import load_state
from modex_policies.core.training import STATE_FILE

torch.set_num_threads(1)

BC_FLAGS = ["--profile", "test", "--synthetic", "--batch-size", "4", "--log-every", "3"]
BC_FLAGS += ["--checkpoint-every", "3", "--num-threads", "1", "--no-progress"]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_a_second_bc_run_into_the_same_folder_is_refused_and_keeps_the_first(tmp_path, capsys):
    from modex_policies.modex.train import main

    run = tmp_path / "run"
    assert main([*BC_FLAGS, "--steps", "6", "--out", str(run)]) == 0
    before = snapshot(run)
    # Other flags, no --resume: refused, nothing of the first run touched.
    assert main([*BC_FLAGS, "--steps", "3", "--seed", "1", "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--overwrite" in err and "already holds a run" in err
    assert snapshot(run) == before
    assert load_state(run / STATE_FILE)["extra"]["step"] == 6
    # --resume and --overwrite contradict each other.
    assert main([*BC_FLAGS, "--steps", "3", "--out", str(run), "--resume", "--overwrite"]) == 2
    assert snapshot(run) == before
    # --overwrite: the old run's files go first, and the new run is alone in its log.
    assert main([*BC_FLAGS, "--steps", "3", "--seed", "1", "--out", str(run), "--overwrite"]) == 0
    assert "--overwrite: deleting" in capsys.readouterr().out
    assert load_state(run / STATE_FILE)["extra"]["step"] == 3
    with (run / "log.csv").open() as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["3"]


def test_a_resume_without_a_state_starts_afresh_without_the_stale_log(tmp_path):
    from modex_policies.modex.train import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "log.csv").write_text("step,loss,lr,ema_decay,samples_per_s,elapsed_s\n9,1,1,0,1,1\n")
    assert main([*BC_FLAGS, "--steps", "3", "--out", str(run), "--resume"]) == 0
    with (run / "log.csv").open() as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["3"]


@pytest.mark.parametrize("planted", ["train_state.safetensors", "train_state.pt", "log.csv"])
def test_bc_rnn_and_seqdiffuser_refuse_a_fresh_run_over_a_run(tmp_path, capsys, planted):
    """Refused before any data is read (SeqDiffuser's grasps are extracted after the claim)."""
    from baselines.bc_rnn.train import main as bc_rnn
    from baselines.seqdiffuser.train import main as seqdiffuser

    run = tmp_path / "run"
    run.mkdir()
    (run / planted).write_bytes(b"the first run")
    assert bc_rnn(["--profile", "test", "--synthetic", "--out", str(run), "--no-progress"]) == 2
    assert "--resume" in capsys.readouterr().err
    missing = str(tmp_path / "no_such_dataset")
    assert seqdiffuser(["--profile", "test", "--dataset", missing, "--out", str(run)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert (run / planted).read_bytes() == b"the first run"
    assert sorted(p.name for p in run.iterdir()) == [planted]


def test_a_second_finetune_into_the_same_folder_is_refused(tmp_path, capsys):
    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import save_tiny_modex_bc

    from modex_policies.modex.dppo_trainer import STATE_FILE as DPPO_STATE
    from modex_policies.modex.finetune import main

    init = save_tiny_modex_bc(tmp_path / "bc.safetensors")
    run = tmp_path / "run"
    flags = ["--init", str(init), "--profile", "test", "--iterations", "1", "--no-progress"]
    assert main([*flags, "--out", str(run)]) == 0
    before = snapshot(run)
    assert main([*flags, "--seed", "3", "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--overwrite" in err
    assert snapshot(run) == before
    assert load_state(run / DPPO_STATE)["extra"]["iteration"] == 1


@pytest.mark.parametrize(
    "other", ["finetune_state.safetensors", "ppo_state.safetensors", "policy.safetensors"]
)
def test_a_resume_into_a_folder_of_another_run_is_refused_and_touches_nothing(
    tmp_path, capsys, other
):
    """The scripts always pass --resume: a wrong --out must not turn it into a fresh run that
    drops another run's log and overwrites its policy."""
    from modex_policies.modex.train import main

    run = tmp_path / "run"
    (run / "tb").mkdir(parents=True)
    (run / other).write_bytes(b"another run")
    (run / "log.csv").write_text("iteration,env_steps\n3,300\n")
    (run / "config.json").write_text("{}")
    before = snapshot(run)
    assert main([*BC_FLAGS, "--steps", "3", "--out", str(run), "--resume"]) == 2
    assert "holds another run" in capsys.readouterr().err
    assert snapshot(run) == before and (run / "tb").is_dir()


def test_a_run_folder_inside_the_installed_package_is_refused(capsys):
    import seqgrasp_env
    from modex_policies.modex.train import main

    inside = Path(seqgrasp_env.__file__).parent / "assets" / "run"
    assert main([*BC_FLAGS, "--steps", "3", "--out", str(inside)]) == 2
    assert "inside the installed package" in capsys.readouterr().err
    assert not inside.exists()


class Killed(Exception):
    pass


def test_a_kill_while_checkpointing_never_leaves_a_policy_behind_its_state(tmp_path, monkeypatch):
    """The policy is written before the state (the resume point): a kill between the two
    resumes from the previous state and writes the final policy again."""
    from modex_policies.core import training
    from modex_policies.modex.train import main

    run = tmp_path / "run"
    real = training.save_policy

    def die_at_the_last_step(policy, path, **kw):
        if kw["extra_metadata"]["train_step"] == "6":
            raise Killed
        real(policy, path, **kw)

    monkeypatch.setattr(training, "save_policy", die_at_the_last_step)
    with pytest.raises(Killed):
        main([*BC_FLAGS, "--steps", "6", "--out", str(run)])
    monkeypatch.setattr(training, "save_policy", real)
    assert main([*BC_FLAGS, "--steps", "6", "--out", str(run), "--resume"]) == 0
    from safetensors import safe_open

    with safe_open(str(run / "policy.safetensors"), "pt") as f:
        assert f.metadata()["train_step"] == "6"
    assert load_state(run / STATE_FILE)["extra"]["step"] == 6
