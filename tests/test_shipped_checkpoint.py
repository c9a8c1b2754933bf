"""The shipped MoDex-BC checkpoint stays loadable and acts on a real env observation."""

from pathlib import Path

import gymnasium as gym
import numpy as np

import torch  # noqa: E402

CKPT = Path(__file__).resolve().parents[1] / "checkpoints" / "modex_bc_cpu.safetensors"


def test_shipped_policy_acts_in_the_env():
    from modex_policies.core.checkpoint import load_policy

    from seqgrasp_env.pointcloud import PointCloudConfig

    policy = load_policy(CKPT)
    # the headline checkpoint is trained on the env's own (current default) cloud sensor
    assert policy.point_cloud_cameras == PointCloudConfig().cameras
    env = gym.make("SeqGrasp-v0")
    obs, _ = env.reset(seed=123, options={"opposition": "f3", "object": "sphere_m"})
    a1, a2 = seeded_actions(policy, obs, obs)
    assert a1.shape == (22,) and np.isfinite(a1).all()
    np.testing.assert_array_equal(a1, a2)
    # a trained policy starts near the expert's first target: the home pose, f3 fingers open
    home = env.unwrapped.task.ep.start_action
    assert np.linalg.norm(a1[:3] - home[:3]) < 0.05
    obs, *_ = env.step(a1)
    assert env.observation_space.contains(obs)


def test_shipped_ppo_policy_is_the_full_budget_run_and_acts():
    """The shipped PPO baseline: the 1 M-step run (its metadata says so), loaded without
    unpickling, deterministic, its action inside the env's box."""
    from modex_policies.core.checkpoint import checkpoint_metadata, load_policy

    path = CKPT.parent / "ppo_cpu.safetensors"
    assert int(checkpoint_metadata(path)["env_steps"]) >= 1_000_000
    policy = load_policy(path, method="ppo")
    env = gym.make("SeqGrasp-v0")
    obs, _ = env.reset(seed=7, options={"opposition": "f1", "object": "box_m"})
    a1, a2 = policy.act(obs), policy.act(obs)
    np.testing.assert_array_equal(a1, a2)
    box = env.action_space
    assert a1.shape == box.shape and np.all(a1 >= box.low - 1e-6) and np.all(a1 <= box.high + 1e-6)
    env.close()


def seeded_actions(policy, *observations) -> list[np.ndarray]:
    """The policy's first action on each observation, from a fresh reset and the same seed, so
    two of them differ only through the observation."""
    acts = []
    for o in observations:
        torch.manual_seed(0)
        policy.reset()
        acts.append(policy.act(o))
    return acts


def full_budget_ablation_on_a_stage2_start(filename: str):
    """A shipped Table 2 ablation (checked to be the full 16000-step run) and a stage-2 start
    (f1 after f2) to probe it on: ``(policy, env, obs)``."""
    from modex_policies.core.checkpoint import checkpoint_metadata, load_policy

    path = CKPT.parent / filename
    assert checkpoint_metadata(path)["train_step"] == "16000"
    env = gym.make("SeqGrasp-v0", stage=2)
    obs, _ = env.reset(seed=5, options={"opposition": "f1", "history": ["f2"]})
    return load_policy(path, method="modex-bc"), env, obs


def test_shipped_no_history_ablation_ignores_the_history():
    """Table 2's w/o grasp history checkpoint: MoDex-BC without h_{i-1}, trained to the full
    budget; its chunk does not change when only the history observation does."""
    policy, env, obs = full_budget_ablation_on_a_stage2_start("modex_bc_no_history_cpu.safetensors")
    assert not policy.config.use_history and policy.config.use_os_conditioning
    other = dict(obs, history=np.zeros_like(obs["history"]))
    np.testing.assert_array_equal(*seeded_actions(policy, obs, other))
    env.close()


def test_shipped_no_os_conditioning_ablation_ignores_the_opposition():
    """Table 2's w/o OS conditioning checkpoint (ours): MoDex-BC without f_i in the U-Net's
    condition, trained to the full budget; its chunk does not change when only the commanded
    OS does, while the shipped MoDex-BC's does."""
    from modex_policies.core.checkpoint import load_policy

    ablated, env, obs = full_budget_ablation_on_a_stage2_start(
        "modex_bc_no_os_conditioning_cpu.safetensors")
    assert not ablated.config.use_os_conditioning and ablated.config.use_history
    other = dict(obs, opposition=np.roll(obs["opposition"], 1, axis=-1))
    assert not np.array_equal(other["opposition"], obs["opposition"])
    for policy, same in ((ablated, True), (load_policy(CKPT), False)):
        assert np.array_equal(*seeded_actions(policy, obs, other)) == same
    env.close()


def shipped_modex_bc_files() -> list[Path]:
    """The shipped MoDex-BC checkpoints: the current one and those of earlier manifests that
    shipped results still name (checkpoints/legacy/)."""
    return [CKPT, *sorted((CKPT.parent / "legacy").glob("modex_bc_cpu_*.safetensors"))]


def test_shipped_modex_is_dppo_of_a_shipped_modex_bc_and_acts():
    """The shipped MoDex: a DPPO fine-tune (60 iterations) of exactly one of the shipped
    MoDex-BC files (its init hash), on that file's cloud sensor, stored in float16; it loads as
    MoDex, acts deterministically, and its first action differs from its MoDex-BC's on the same
    start and seed (fine-tuning moved it)."""
    from modex_policies.core.checkpoint import checkpoint_lineage, checkpoint_metadata, load_policy

    path = CKPT.parent / "modex_cpu.safetensors"
    meta = checkpoint_metadata(path)
    assert meta["method"] == "modex" and meta["dppo_iteration"] == "60"
    # the init by hash, or a shipped file re-saved from it (a T_a set after training)
    inits = [f for f in shipped_modex_bc_files() if meta["init_sha256"] in checkpoint_lineage(f)]
    assert len(inits) == 1 and meta["parameter_dtype"] == "float16"
    init = load_policy(inits[0], method="modex-bc")
    modex = load_policy(path, method="modex")
    assert modex.point_cloud_cameras == init.point_cloud_cameras
    assert modex.config.ddim_eta == 0.0  # evaluated with MoDex-BC's deterministic sampler
    env = gym.make("SeqGrasp-v0")
    obs, _ = env.reset(seed=11, options={"opposition": "f2", "object": "cylinder_m"})
    a1, a2 = seeded_actions(modex, obs, obs)
    np.testing.assert_array_equal(a1, a2)
    (b,) = seeded_actions(init, obs)
    assert np.isfinite(a1).all() and not np.array_equal(a1, b)
    env.close()
