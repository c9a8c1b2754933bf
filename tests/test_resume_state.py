"""scripts/resume_state.sh: an unfinished run's resume files travel in git to a new machine
(save, restore where the run is missing, drop), its snapshots and TensorBoard folder stay
behind, and a state too large to commit is refused."""

import shutil
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "resume_state.sh"


def _run(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["sh", str(SCRIPT), *args], cwd=cwd, capture_output=True, text=True)


def test_save_restore_drop(tmp_path):
    run = tmp_path / "runs" / "r"
    (run / "tb").mkdir(parents=True)
    (run / "finetune_state.safetensors").write_bytes(b"state")
    (run / "log.csv").write_text("iteration\n1\n")
    (run / "policy_itr5.safetensors").write_bytes(b"snapshot")
    (run / "tb" / "events").write_bytes(b"tb")
    res = _run(tmp_path, "save", "runs/r")
    assert res.returncode == 0, res.stderr
    kept = tmp_path / "resume_state" / "r"
    assert sorted(p.name for p in kept.iterdir()) == ["finetune_state.safetensors", "log.csv"]
    assert "nothing restored" in _run(tmp_path, "restore", "runs/r").stdout  # the run is here
    shutil.rmtree(run)  # a new machine: no runs/r
    assert _run(tmp_path, "restore", "runs/r").returncode == 0
    assert (run / "finetune_state.safetensors").read_bytes() == b"state"
    assert _run(tmp_path, "drop", "runs/r").returncode == 0 and not kept.exists()
    res = _run(tmp_path, "restore", "runs/none")
    assert res.returncode == 2 and "neither" in res.stderr


def test_a_finished_run_carries_its_policy_not_its_trainer_state(tmp_path):
    run = tmp_path / "runs" / "done"
    run.mkdir(parents=True)
    for name in (".complete", "finetune_state.safetensors", "policy.safetensors", "log.csv"):
        (run / name).write_bytes(b"x")
    assert _run(tmp_path, "save", "runs/done").returncode == 0
    kept = sorted(p.name for p in (tmp_path / "resume_state" / "done").iterdir())
    assert kept == [".complete", "log.csv", "policy.safetensors"]


def test_a_state_too_large_to_commit_is_refused(tmp_path):
    run = tmp_path / "runs" / "big"
    run.mkdir(parents=True)
    (run / "train_state.safetensors").write_bytes(b"\1" * (51 * 2**20))
    res = _run(tmp_path, "save", "runs/big")
    assert res.returncode == 2 and "too large to commit" in res.stderr
    assert not (tmp_path / "resume_state" / "big").exists()
    assert _run(tmp_path, "save", "runs/none").returncode == 2
    assert _run(tmp_path, "nonsense", "runs/big").returncode == 2
