"""Command names users knew and that moved: each old name exits with an error naming the new
command, and the new command exists."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MOVED = {
    ("-m", "benchmarks.paired_trials"): "benchmarks.compare",
    ("-m", "benchmarks.paired_runs"): "benchmarks.compare",
    ("benchmarks/env_speed.py",): "benchmarks.speed.env_speed",
    ("benchmarks/vector_speed.py",): "benchmarks.speed.vector_speed",
    ("benchmarks/policy_speed.py",): "benchmarks.speed.policy_speed",
    ("benchmarks/finetune_speed.py",): "benchmarks.speed.finetune_speed",
    ("benchmarks/collect_speed.py",): "benchmarks.speed.collect_speed",
    ("benchmarks/soak.py",): "benchmarks.studies.soak",
}


@pytest.mark.parametrize("old", MOVED, ids=lambda o: o[-1])
def test_an_old_command_name_names_its_new_command(old):
    proc = subprocess.run([sys.executable, *old], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode != 0
    assert f"python -m {MOVED[old]}" in proc.stderr
    new = ROOT / (MOVED[old].replace(".", "/") + ".py")
    assert new.exists() or (new.with_suffix("") / "__main__.py").exists()
