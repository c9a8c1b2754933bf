"""The cloud sensor travels with the data and the policy: episode files and Minari exports name
the cameras their clouds were rendered with, a BC checkpoint records its dataset's, DPPO keeps
its init's, and every evaluation env renders clouds with the policy's own cameras (a legacy
checkpoint without the record gets the one-camera sensor it was trained on)."""

import dataclasses

import numpy as np
import pytest
import torch

from modex_policies.core.checkpoint import (
    checkpoint_cameras,
    checkpoint_metadata,
    load_policy,
    save_policy,
)
from modex_policies.evaluation.protocol import EvalConfig, with_policy_sensor
from modex_policies.evaluation.results import eval_cameras, provenance
from modex_policies.evaluation.runners import EvalRunner
from seqgrasp_env.data import collect
from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.data.dataset import dataset_cameras, load_episodes
from seqgrasp_env.data.episodes import synthetic_episodes
from seqgrasp_env.pointcloud import PointCloudConfig

torch.set_num_threads(1)
TWO = ("depth_front", "depth_side")


def test_default_sensor_fuses_front_and_side_cameras():
    # during the f4 side grasp the hand hides the object from depth_front alone
    assert PointCloudConfig().cameras == TWO
    assert ef.LEGACY_CAMERAS == ("depth_front",)


def _raw_hits_of_expert_episode(cameras, seed=3):
    import gymnasium as gym

    from seqgrasp_env.expert import execute, plan_for_env, scripted_actions

    env = gym.make("SeqGrasp-v0", point_cloud_config=PointCloudConfig(cameras=cameras))
    env.reset(seed=seed, options={"opposition": "f4", "object": "box_m"})
    plan, start = plan_for_env(env)
    hits = []
    execute(
        env,
        scripted_actions(plan, start),
        lambda k, a, obs, r, info: hits.append(info["point_cloud_raw_points"]),
    )
    return np.array(hits)


def test_side_camera_sees_the_object_the_front_camera_loses_in_a_side_grasp():
    """The f4 expert's grasp and lift: the front camera alone keeps (almost) nothing of the
    target, the fused sensor a real cloud (medians 1 vs ~200 over the collection's f4 episodes;
    script: ``git show 16a51ba:benchmarks/cloud_visibility.py``).
    The physics is the same in both envs; only the sensor differs."""
    front = _raw_hits_of_expert_episode(("depth_front",))
    both = _raw_hits_of_expert_episode(TWO)
    assert len(front) == len(both) > 60
    late = slice(len(front) // 2, None)  # the hand is at the object from mid-episode on
    assert np.median(front[late]) < 20
    assert np.median(both[late]) >= 100


def test_episode_files_and_loader_name_the_cameras(tmp_path):
    (tmp_path / "stage1").mkdir()
    job = [j for j in collect.plan_jobs(1, 1, 0, tmp_path) if j[2] == "box_s" and j[3] == "f1"][0]
    collect.run_job(job)
    path = ef.stage_files(tmp_path, 1)[0]
    assert ef.episode_cameras(ef.read_header(path)) == TWO
    episodes = load_episodes(tmp_path, successful_only=False)
    assert episodes[0].metadata["point_cloud_cameras"] == TWO
    assert dataset_cameras(episodes) == TWO
    # a version-2 file (no record) was rendered by the one-camera sensor
    data = ef.read_episode(path)
    del data["point_cloud_cameras"]
    data["format"] = np.array(2)
    old = ef.write_episode(tmp_path, 1, "old", data)
    assert ef.episode_cameras(ef.read_header(old)) == ("depth_front",)
    # one dataset, one sensor
    with pytest.raises(ValueError, match="mixes point clouds of different cameras"):
        dataset_cameras(load_episodes(tmp_path, successful_only=False))
    assert dataset_cameras(synthetic_episodes(1, 10, 16)) is None


def _trained_checkpoint(tmp_path, cameras):
    from modex_policies.core.training import BCTrainer
    from modex_policies.modex.config import get_profile

    episodes = synthetic_episodes(n_episodes=2, length=12, n_points=16)
    for e in episodes:
        if cameras is not None:
            e.metadata["point_cloud_cameras"] = cameras
    prof = get_profile("test")
    train = dataclasses.replace(prof.train, steps=2, checkpoint_every=2, log_every=1)
    trainer = BCTrainer(prof.policy, train, episodes, tmp_path, show_progress=False)
    trainer.run()
    return tmp_path / "policy.safetensors"


def test_bc_checkpoint_records_its_dataset_sensor_and_evaluation_uses_it(tmp_path):
    path = _trained_checkpoint(tmp_path / "a", ("depth_side",))
    assert checkpoint_metadata(path)["point_cloud_cameras"] == "depth_side"
    policy = load_policy(path)
    assert policy.point_cloud_cameras == ("depth_side",)
    cfg = with_policy_sensor(
        EvalConfig(stages=(1,), trials_per_os=1, seeds=(0,), workers=1), policy.point_cloud_cameras
    )
    assert eval_cameras(cfg) == ("depth_side",)
    assert provenance(cfg)["point_cloud_cameras"] == ["depth_side"]
    env = EvalRunner(cfg).env_factory(1)
    assert env.unwrapped.point_cloud_cameras == ("depth_side",)
    # an explicit sensor in env_kwargs wins over the policy's
    mine = EvalConfig(env_kwargs={"point_cloud_config": PointCloudConfig(cameras=TWO)})
    assert eval_cameras(with_policy_sensor(mine, ("depth_side",))) == TWO
    # no checkpoint (the expert): the env default
    assert eval_cameras(with_policy_sensor(EvalConfig(), None)) == TWO


def test_checkpoint_without_the_record_is_the_legacy_one_camera_policy(tmp_path):
    path = _trained_checkpoint(tmp_path, None)  # synthetic data: no sensor known
    assert "point_cloud_cameras" not in checkpoint_metadata(path)
    assert load_policy(path).point_cloud_cameras == ("depth_front",)
    assert checkpoint_cameras({}) == ("depth_front",)
    # the record survives a float16 conversion
    from modex_policies.core.checkpoint import convert_policy

    policy = load_policy(path)
    save_policy(
        policy, tmp_path / "two.safetensors", extra_metadata={"point_cloud_cameras": ",".join(TWO)}
    )
    convert_policy(tmp_path / "two.safetensors", tmp_path / "half.safetensors", "float16")
    assert load_policy(tmp_path / "half.safetensors").point_cloud_cameras == TWO


def test_minari_export_keeps_the_cameras(tmp_path):
    from seqgrasp_env.data.dataset import export_minari, load_minari_episodes

    (tmp_path / "stage1").mkdir()
    job = [j for j in collect.plan_jobs(1, 1, 0, tmp_path) if j[2] == "box_s" and j[3] == "f2"][0]
    collect.run_job(job)
    export_minari(tmp_path, 1, tmp_path / "minari", successful_only=False)
    episodes = load_minari_episodes(1, tmp_path / "minari")
    assert dataset_cameras(episodes) == TWO


def test_dppo_rolls_out_with_and_keeps_the_init_policys_sensor(tmp_path):
    from conftest import save_tiny_modex_bc

    from modex_policies.modex.dppo import get_dppo_profile
    from modex_policies.modex.finetune import DPPOTrainer

    init = save_tiny_modex_bc(
        tmp_path / "bc.safetensors", extra_metadata={"point_cloud_cameras": "depth_side"}
    )
    tr = DPPOTrainer(
        get_dppo_profile("test"),
        init,
        tmp_path / "run",
        show_progress=False,
        env_kwargs={"point_cloud": False},
    )
    try:
        assert {e.point_cloud_cameras for e in tr.env.envs} == {("depth_side",)}
        tr.save_checkpoint()
    finally:
        tr.close()
    assert load_policy(tmp_path / "run" / "policy.safetensors").point_cloud_cameras == (
        "depth_side",
    )


def test_tables_name_each_policys_cameras(tmp_path):
    from benchmarks.tables.table_writers import result_cameras
    from modex_policies.evaluation.cache import MethodResult

    legacy = _trained_checkpoint(tmp_path / "legacy", None)
    two = _trained_checkpoint(tmp_path / "two", TWO)
    assert result_cameras(MethodResult("modex-bc", "MoDex-BC", str(legacy))) == ("depth_front",)
    assert result_cameras(MethodResult("modex-bc", "MoDex-BC", str(two))) == TWO
    # the expert reads the simulator, SeqDiffuser full object clouds: no sensor to name
    assert result_cameras(MethodResult("expert", "Expert", None)) == ()
    assert result_cameras(MethodResult("seqdiffuser", "SeqDiffuser", str(two))) == ()
