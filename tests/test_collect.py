"""Collection (Algorithm 1): files per job, resume without loss or duplicates, loader."""

import numpy as np
import pytest

from seqgrasp_env.data import collect
from seqgrasp_env.data.dataset import load_dataset, load_episode_file, load_episodes
from seqgrasp_env.data.episode_files import format_sequence, parse_sequence
from seqgrasp_env.data.episodes import StepWindows


def _jobs(tmp_path, stage=1):
    return [
        j
        for j in collect.plan_jobs(stage, 1, 0, tmp_path)
        if j[2] in ("sphere_m", "box_s") and j[3] in ("f1", "f2")
    ]


def test_collect_resume_and_load(tmp_path):
    (tmp_path / "stage1").mkdir()
    jobs = _jobs(tmp_path)
    assert len(jobs) == 4
    # an interrupted run: two jobs finished, one left a stray temporary file behind
    for job in jobs[:2]:
        collect.run_job(job)
    (tmp_path / "stage1" / "junk.tmp").write_bytes(b"partial")
    remaining = _jobs(tmp_path)
    assert [j[2:5] for j in remaining] == [j[2:5] for j in jobs[2:]]  # nothing lost or repeated
    for job in remaining:
        collect.run_job(job)
    assert _jobs(tmp_path) == []
    episodes = load_episodes(tmp_path / "stage1", successful_only=False)
    assert len(episodes) == 4
    ep = episodes[0]
    assert ep.observations["point_cloud"].shape[1:] == (512, 3)
    assert ep.actions.shape == (ep.length, 22) and ep.metadata["stage"] == 1
    windows = StepWindows(episodes, n_obs_steps=2, horizon=16)
    assert len(windows) == sum(e.length for e in episodes)
    # stage 2 plans from the stage-1 successes and skips OSes already in their history
    (tmp_path / "stage2").mkdir()
    for job in collect.plan_jobs(2, 1, 0, tmp_path):
        assert job[3] not in job[6]["history"]


def test_recorded_actions_replay_to_the_same_state(tmp_path):
    import gymnasium as gym

    (tmp_path / "stage1").mkdir()
    job = _jobs(tmp_path)[0]
    name, _ = collect.run_job(job)
    ep = load_episode_file(tmp_path / "stage1" / f"{name}.npz")
    env = gym.make("SeqGrasp-v0")
    obs, _ = env.reset(
        seed=int(ep.metadata["seed"]), options={"opposition": job[3], "object": job[2]}
    )
    np.testing.assert_array_equal(obs["qpos"], ep.observations["qpos"][0])
    for a in ep.actions:
        obs, *_ = env.step(a)
    np.testing.assert_allclose(obs["qpos"], ep.observations["qpos"][-1], atol=1e-5)


def test_bad_episode_files_raise(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="corrupt or truncated"):
        load_episode_file(bad)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(2))
    with pytest.raises(ValueError, match="not a SeqGrasp episode file"):
        load_episode_file(foreign)
    with pytest.raises(ValueError, match="does not exist") as err:
        load_episodes(tmp_path / "nothing")
    assert "{root}" not in str(err.value) and str(tmp_path / "nothing") in str(err.value)
    with pytest.raises(ValueError, match="cannot load dataset .*not a dataset id"):
        load_dataset(tmp_path / "nothing")


@pytest.mark.parametrize("seq", [[], ["f1"], ["f4", "f2"], ["f1", "f3", "f2"]])
def test_sequence_format_round_trip(seq):
    assert parse_sequence(format_sequence(seq)) == seq
    assert format_sequence(seq) == "->".join(seq)


def test_minari_round_trip_replay_and_errors(tmp_path):
    import gymnasium as gym
    import mujoco

    from seqgrasp_env.data.dataset import SIDECAR, export_minari, load_minari_episodes, open_minari

    (tmp_path / "stage1").mkdir()
    jobs = _jobs(tmp_path)[:2]
    for job in jobs:
        collect.run_job(job)
    folder = export_minari(tmp_path, 1, tmp_path / "minari")
    ds = open_minari(1, tmp_path / "minari")
    assert ds.total_episodes == 2
    recovered = ds.recover_environment()
    # the horizon the collector ran with (the registered max_episode_steps) comes back too
    assert recovered.spec.id == "SeqGrasp-v0" and recovered.spec.max_episode_steps == 150
    episodes = load_minari_episodes(1, tmp_path / "minari")
    ep = episodes[0]
    assert ep.observations["point_cloud"].shape == (ep.length + 1, 512, 3)
    assert ep.infos["mj_state"].shape[0] == ep.length + 1
    # replay the stored actions from the stored reset: the same final state
    env = gym.make("SeqGrasp-v0")
    env.reset(
        seed=int(ep.metadata["seed"]),
        options={"opposition": ep.metadata["os_sequence"][-1], "object": ep.metadata["object"]},
    )
    for a in ep.actions:
        obs, *_ = env.step(a)
    np.testing.assert_allclose(obs["qpos"], ep.observations["qpos"][-1], atol=1e-5)
    # a stored MuJoCo state restores its step exactly (in an env of the same arm actuation)
    meta = open_minari(1, tmp_path / "minari").storage.get_episode_metadata([0])
    assert next(iter(meta))["options"]["arm_actuation"] == env.unwrapped.physics.arm_actuation
    m, d = env.unwrapped.physics.model, env.unwrapped.physics.data
    mujoco.mj_setState(m, d, ep.infos["mj_state"][10], mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(
        env.unwrapped.physics.robot_qpos(), ep.observations["qpos"][10], atol=1e-6
    )
    # foreign and truncated datasets are refused with the folder named
    (folder / SIDECAR).unlink()
    with pytest.raises(ValueError, match="not a SeqGrasp dataset"):
        open_minari(1, tmp_path / "minari")
    with pytest.raises(ValueError, match="does not exist"):
        open_minari(2, tmp_path / "minari")


def test_load_dataset_by_folder_and_id(tmp_path, monkeypatch):
    """load_dataset: (a) a collection folder, (b) a stage id, (c) seqgrasp/expert-v0, (d) a root."""
    from seqgrasp_env.data.dataset import export_minari

    (tmp_path / "stage1").mkdir()
    collect.run_job(_jobs(tmp_path)[0])  # sphere_m with f1
    (tmp_path / "stage2").mkdir()
    collect.run_job(next(j for j in collect.plan_jobs(2, 1, 0, tmp_path) if j[3] == "f3"))
    folder = load_dataset(tmp_path, successful_only=False)  # (a)
    assert sorted(e.metadata["stage"] for e in folder) == [1, 2]
    assert [e.metadata["stage"] for e in load_dataset(tmp_path, stages=(1,))] == [1]
    root = tmp_path / "minari"
    for stage in (1, 2):
        export_minari(tmp_path, stage, root, successful_only=False)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    one = load_dataset("seqgrasp/expert-stage2-v0", successful_only=False)  # (b)
    assert len(one) == 1 and one[0].metadata["os_sequence"] == ["f1", "f3"]
    both = load_dataset("seqgrasp/expert-v0", stages=(1, 2), successful_only=False)  # (c)
    assert [e.metadata["stage"] for e in both] == [1, 2]
    for a, b in zip(sorted(folder, key=lambda e: e.metadata["stage"]), both):
        np.testing.assert_array_equal(a.actions, b.actions)
        assert a.metadata["os_sequence"] == b.metadata["os_sequence"]
    with pytest.raises(ValueError, match="expert-stage3-v0 does not exist"):
        load_dataset("seqgrasp/expert-v0")  # all three stages, stage 3 was never exported
    assert len(load_dataset(root, successful_only=False)) == 2  # (d) the root folder
    assert len(load_dataset(root / "seqgrasp" / "expert-stage1-v0", successful_only=False)) == 1
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    monkeypatch.chdir(tmp_path)  # the default root: data/minari, absent here
    with pytest.raises(ValueError, match="data/minari"):
        load_dataset("seqgrasp/expert-stage1-v0")


def test_collector_survives_sigkill(tmp_path):
    """Kill the CLI mid-run with SIGKILL, start it again: every job exactly once."""
    import os
    import signal
    import subprocess
    import sys
    import time

    cmd = [
        sys.executable,
        "-m",
        "seqgrasp_env.data.collect",
        "--stage",
        "1",
        "--trials",
        "1",
        "--workers",
        "1",
        "--out",
        str(tmp_path),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stage = tmp_path / "stage1"
    deadline = time.time() + 60
    while time.time() < deadline and len(list(stage.glob("*.npz"))) < 3:
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {p.name for p in stage.glob("*.npz")}
    assert 3 <= len(done_before) < 60, "the kill must land mid-collection"
    for f in done_before:  # every file on disk is complete and readable
        load_episode_file(stage / f)
    remaining = collect.plan_jobs(1, 1, 0, tmp_path)
    assert len(remaining) == 60 - len(done_before)
    assert not {collect.job_id(1, j[2], j[3], j[4]) + ".npz" for j in remaining} & done_before


def test_bank_from_dataset(tmp_path):
    from seqgrasp_env.bank import InitStateBank
    from seqgrasp_env.data.bank_builder import from_dataset

    (tmp_path / "stage1").mkdir()
    for job in _jobs(tmp_path):
        collect.run_job(job)
    bank = from_dataset(tmp_path, per_history=1, seed=0)
    assert sorted(tuple(s.history) for s in bank.states) == [("f1",), ("f2",)]
    bank.save(tmp_path / "bank.npz")
    assert len(InitStateBank.load(tmp_path / "bank.npz")) == 2


def test_minari_export_of_a_later_stage_keeps_its_start_state(tmp_path):
    from seqgrasp_env.data.dataset import export_minari, open_minari

    (tmp_path / "stage1").mkdir()
    collect.run_job(_jobs(tmp_path)[0])  # sphere_m with f1
    (tmp_path / "stage2").mkdir()
    job = next(j for j in collect.plan_jobs(2, 1, 0, tmp_path) if j[3] == "f3")
    collect.run_job(job)
    export_minari(tmp_path, 2, tmp_path / "minari", successful_only=False)
    ds = open_minari(2, tmp_path / "minari")
    meta = next(iter(ds.storage.get_episode_metadata([0])))
    init = meta["options"]["init_state"]
    assert [str(h) for h in init["history"]] == ["f1"]
    assert np.asarray(init["robot_qpos"]).shape == (23,)
