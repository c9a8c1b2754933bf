"""BC trainer: loss goes down, one trajectory is reproduced, resume is exact (also after
SIGKILL)."""

import csv
import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from modex_policies.core.checkpoint import load_policy
from modex_policies.core.state_io import load_state
from modex_policies.core.training import STATE_FILE, batch_indices, warmup_cosine
from modex_policies.core.training import BCTrainer as Trainer
from modex_policies.modex.config import get_profile
from modex_policies.modex.train import load_training_episodes, main
from seqgrasp_env.data.episodes import StepWindows, synthetic_episodes

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


def tiny(steps=20, **train_changes):
    prof = get_profile("test")
    train = dataclasses.replace(
        prof.train,
        steps=steps,
        batch_size=8,
        lr=1e-3,
        warmup_steps=3,
        checkpoint_every=10,
        log_every=1,
        **train_changes,
    )
    return prof.policy.replace(horizon=8, n_action_steps=4), train


def read_log(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_a_few_seconds_of_training_lower_the_loss(tmp_path):
    episodes = synthetic_episodes(n_episodes=4, length=20, n_points=16)
    policy_cfg, train_cfg = tiny(steps=120)
    policy_cfg = policy_cfg.replace(down_dims=(64,))  # epsilon prediction, the default
    train_cfg = dataclasses.replace(train_cfg, lr=3e-3, batch_size=16)
    Trainer(policy_cfg, train_cfg, episodes, tmp_path, show_progress=False).run()
    losses = [float(r["loss"]) for r in read_log(tmp_path / "log.csv")]
    assert len(losses) == 120
    assert np.mean(losses[-20:]) < 0.9 * np.mean(losses[:20])


def test_policy_trained_on_one_trajectory_reproduces_it(tmp_path):
    # Sample prediction (DP3's default) fits one trajectory in ~2 s; epsilon prediction needs
    # far more steps to do so (docs/methods/modex_bc.md).
    episodes = synthetic_episodes(n_episodes=1, length=16, n_points=16)
    prof = get_profile("test")
    policy_cfg = prof.policy.replace(
        down_dims=(64,), horizon=8, n_action_steps=4, prediction_type="sample"
    )
    train_cfg = dataclasses.replace(
        prof.train,
        steps=200,
        lr=3e-3,
        warmup_steps=10,
        batch_size=16,
        checkpoint_every=10**6,
        log_every=10**6,
        use_ema=False,
    )
    trainer = Trainer(policy_cfg, train_cfg, episodes, tmp_path, show_progress=False)
    trainer.run()
    policy = trainer.export_policy.eval()
    batch = StepWindows(episodes, 2, 8).batch(np.arange(16))
    pred = policy.predict_chunk(batch["obs"], generator=torch.Generator().manual_seed(0))
    err = np.abs(pred - batch["action"]) / policy.action_normalizer.half_range.numpy()
    assert err.mean() < 0.05, err.mean()
    # Rolled out step by step through act(), the executed actions follow the demonstration.
    policy.reset()
    obs = episodes[0].observations
    acted = np.stack([policy.act({k: v[t] for k, v in obs.items()}) for t in range(16)])
    assert np.abs(acted - episodes[0].actions)[:, :3].max() < 0.03  # hand position, metres


def test_sampling_order_is_a_pure_function_of_seed_and_step():
    a = batch_indices(3, 7, 10, 25)
    np.testing.assert_array_equal(a, batch_indices(3, 7, 10, 25))
    assert not np.array_equal(a, batch_indices(4, 7, 10, 25))
    epoch = np.concatenate([batch_indices(0, s, 5, 25) for s in range(5)])
    assert sorted(epoch.tolist()) == list(range(25))  # one epoch visits every sample once
    assert warmup_cosine(0, 10, 100) == 0 and warmup_cosine(10, 10, 100) == 1
    assert warmup_cosine(100, 10, 100) == pytest.approx(0)


def assert_same_training_state(dir_a, dir_b):
    a, b = load_state(dir_a / STATE_FILE), load_state(dir_b / STATE_FILE)
    assert a["extra"]["step"] == b["extra"]["step"]
    a, b = a["attributes"], b["attributes"]
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    for k in a["ema"]["model"]:
        assert torch.equal(a["ema"]["model"][k], b["ema"]["model"][k]), k
    pa, pb = load_policy(dir_a / "policy.safetensors"), load_policy(dir_b / "policy.safetensors")
    for (k, x), (_, y) in zip(pa.state_dict().items(), pb.state_dict().items(), strict=True):
        assert torch.equal(x, y), k


def test_resume_equals_an_uninterrupted_run(tmp_path):
    episodes = synthetic_episodes(n_episodes=2, length=12, n_points=16)
    policy_cfg, train_cfg = tiny(steps=20)
    Trainer(policy_cfg, train_cfg, episodes, tmp_path / "straight", show_progress=False).run()
    # "Crash" at step 13: the checkpoint of step 10 survives, log rows 11-13 are stale.
    Trainer(policy_cfg, train_cfg, episodes, tmp_path / "crash", show_progress=False).run(
        stop_at=13
    )
    torch.manual_seed(123)
    np.random.seed(123)  # disturb the global RNGs: the checkpoint must restore them
    resumed = Trainer(
        policy_cfg, train_cfg, episodes, tmp_path / "crash", resume=True, show_progress=False
    )
    assert resumed.step == 10
    resumed.run()
    assert_same_training_state(tmp_path / "straight", tmp_path / "crash")
    rows_a, rows_b = (
        read_log(tmp_path / "straight" / "log.csv"),
        read_log(tmp_path / "crash" / "log.csv"),
    )
    assert [r["step"] for r in rows_b] == [str(s) for s in range(1, 21)]
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]
    # elapsed_s counts the whole run: the resumed segment continues from step 10's row.
    elapsed = [float(r["elapsed_s"]) for r in rows_b]
    assert (
        all(b >= a for a, b in zip(elapsed, elapsed[1:], strict=False))
        and elapsed[10] >= elapsed[9]
    )


def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    args = [
        "--profile",
        "test",
        "--synthetic",
        "--steps",
        "80",
        "--batch-size",
        "8",
        "--checkpoint-every",
        "10",
        "--log-every",
        "10",
        "--num-threads",
        "1",
        "--no-progress",
    ]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "modex_policies.train", *args, "--out", str(killed)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 60
    while not (killed / STATE_FILE).exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    killed_at = load_state(killed / STATE_FILE)["extra"]["step"]
    assert 0 < killed_at < 80  # really interrupted mid-run
    assert main([*args, "--out", str(killed), "--resume"]) == 0
    assert main([*args, "--out", str(tmp_path / "straight")]) == 0
    assert_same_training_state(tmp_path / "straight", killed)


def test_dataset_source_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="exactly one"):
        load_training_episodes(None, False)
    missing = str(tmp_path / "no_such_dataset")
    assert main(["--profile", "test", "--out", str(tmp_path / "run"), "--dataset", missing]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "no_such_dataset" in err
