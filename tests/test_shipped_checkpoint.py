"""The shipped MoDex-BC checkpoint stays loadable and acts on a real env observation."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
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
    """A shipped Table 2 BC ablation (checked to be the full 16000-step run) and a stage-2 start
    (f1 after f2) to probe it on: ``(policy, env, obs)``."""
    from modex_policies.core.checkpoint import checkpoint_metadata, load_policy

    path = CKPT.parent / filename
    assert checkpoint_metadata(path)["train_step"] == "16000"
    env = gym.make("SeqGrasp-v0", stage=2)
    obs, _ = env.reset(seed=5, options={"opposition": "f1", "history": ["f2"]})
    return load_policy(path, method="modex-bc"), env, obs


#: The Table 2 BC ablations, retrained on the shipped MoDex-BC's manifest.
LIKE_FOR_LIKE_BC_ABLATIONS = (
    "modex_bc_no_history_cpu.safetensors",
    "modex_bc_no_os_conditioning_cpu.safetensors",
)


@pytest.mark.parametrize("filename", LIKE_FOR_LIKE_BC_ABLATIONS)
def test_shipped_bc_ablation_is_like_for_like_with_modex_bc(filename):
    """The ablation differs from the shipped MoDex-BC by its removed input alone: the same
    manifest's data, cloud cameras, execution T_a and training step count, stored in float16."""
    from modex_policies.core.checkpoint import (
        NOT_RECORDED,
        checkpoint_metadata,
        load_policy,
        trained_on_manifest,
    )

    path = CKPT.parent / filename
    meta, reference_meta = checkpoint_metadata(path), checkpoint_metadata(CKPT)
    assert (
        meta["train_step"] == reference_meta["train_step"] and meta["parameter_dtype"] == "float16"
    )
    assert trained_on_manifest(path) == trained_on_manifest(CKPT) != NOT_RECORDED
    policy, reference = load_policy(path, method="modex-bc"), load_policy(CKPT)
    assert policy.point_cloud_cameras == reference.point_cloud_cameras
    assert policy.config.n_action_steps == reference.config.n_action_steps
    assert (policy.config.use_history, policy.config.use_os_conditioning) != (True, True)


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
        "modex_bc_no_os_conditioning_cpu.safetensors"
    )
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


#: The shipped DPPO fine-tunes and the reward terms each was fine-tuned without (empty: the
#: paper's r_base), read from Table 2's columns (benchmarks/tables.py), the one place that says
#: which file is which ablation: MoDex and the two reward ablations, each the same cpu64 recipe
#: from the same MoDex-BC.
from benchmarks.tables.methods import TABLE2  # noqa: E402
from modex_policies.core.shipped import SHIPPED_FILES  # noqa: E402

DPPO_REWARD_WITHOUT = {
    SHIPPED_FILES[v.checkpoint]: dict(v.requires)["reward_without"]
    for v in TABLE2
    if v.method == "modex"
}
DPPO_FILES = tuple(DPPO_REWARD_WITHOUT)


@pytest.mark.parametrize("filename", DPPO_FILES)
def test_shipped_dppo_file_is_the_cpu64_recipe(filename):
    """Every shipped DPPO file is the ``cpu64`` profile as it stands (``python -m
    modex_policies.finetune`` reproduces it) with only its reward ablation and the thread count
    set: a file of another minibatch, seed or iteration count fails here, not in a table."""
    import json

    from modex_policies.core.checkpoint import checkpoint_metadata
    from modex_policies.modex.dppo import get_dppo_profile

    meta = checkpoint_metadata(CKPT.parent / filename)
    saved = json.loads(meta["dppo_config"])
    profile = json.loads(get_dppo_profile("cpu64").to_json())
    differs = {k for k in profile if saved.get(k) != profile[k]} - {"reward_without", "num_threads"}
    assert not differs, {k: (saved.get(k), profile[k]) for k in differs}
    assert (
        ",".join(saved["reward_without"]) == meta["reward_without"] == DPPO_REWARD_WITHOUT[filename]
    )


@pytest.mark.parametrize("filename", DPPO_FILES)
def test_shipped_modex_is_dppo_of_a_shipped_modex_bc_and_acts(filename):
    """A shipped DPPO checkpoint: a fine-tune (60 iterations) of exactly one of the shipped
    MoDex-BC files (its init hash), on that file's cloud sensor, stored in float16; it loads as
    MoDex, acts deterministically, and its first action differs from its MoDex-BC's on the same
    start and seed (fine-tuning moved it)."""
    from modex_policies.core.checkpoint import checkpoint_lineage, checkpoint_metadata, load_policy

    path = CKPT.parent / filename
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


def test_shipped_dppo_ablations_are_separate_runs_from_the_same_start():
    """Table 2's DPPO columns are real runs of their own, not a copy of MoDex: the files name one
    init and one manifest, and every pair differs in its weights."""
    from safetensors.numpy import load_file

    from modex_policies.core.checkpoint import checkpoint_metadata

    files = DPPO_FILES
    metas = [checkpoint_metadata(CKPT.parent / f) for f in files]
    assert len({m["init_sha256"] for m in metas}) == 1
    assert len({m["trained_on_manifest"] for m in metas}) == 1
    weights = [load_file(CKPT.parent / f) for f in files]
    assert all(w.keys() == weights[0].keys() for w in weights)
    for i in range(len(files)):
        for j in range(i + 1, len(files)):
            moved = [k for k in weights[i] if not np.array_equal(weights[i][k], weights[j][k])]
            assert moved, f"{files[i]} and {files[j]} hold the same weights"


def chain_copy(tmp_path, script_text: str) -> Path:
    """``script_text`` as ``scripts/retrain_on_manifest.sh`` of the scratch tree ``tmp_path``
    (with the real ``_env.sh``, which makes that tree the repository root); its path."""
    script = tmp_path / "scripts" / "retrain_on_manifest.sh"
    script.parent.mkdir(exist_ok=True)
    script.write_text(script_text)
    (script.parent / "_env.sh").write_text((CKPT.parents[1] / "scripts" / "_env.sh").read_text())
    return script


def retrain_list(tmp_path, script_text: str) -> dict[str, str]:
    """``retrain_on_manifest.sh --list`` run on a copy of the script (in a scratch tree that
    links the real checkpoints/): each step's state."""
    import os
    import re
    import subprocess
    import sys

    script = chain_copy(tmp_path, script_text)
    if not (tmp_path / "checkpoints").exists():
        (tmp_path / "checkpoints").symlink_to(CKPT.parents[1] / "checkpoints")
    out = subprocess.run(
        ["sh", str(script), "--list"],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHON": sys.executable},
    ).stdout
    states = [re.match(r"(\S+)\s+(done|started|to do)\s", line) for line in out.splitlines()]
    assert all(states), out
    return dict(m.groups() for m in states)


def test_retrain_chain_counts_a_shipped_dppo_run_as_done_only_with_its_recipe(tmp_path):
    """The retrain chain skips a step whose shipped checkpoint was trained on this manifest
    *and* holds the step's recipe (T_a 16, 60 iterations, minibatch 2048 for the DPPO rows); the
    same file under another recipe (a T_a-8 fine-tune, or the old minibatch 4096) is not done,
    nor (through the check's ``dppo.batch_size``) a file that does not record its minibatch."""
    text = (CKPT.parents[1] / "scripts" / "retrain_on_manifest.sh").read_text()
    states = retrain_list(tmp_path, text)
    for step in ("modex-seed0", "modex-wo-grasp", "modex-wo-maintain"):
        assert states[step] == "done", (step, states)
    assert states["modex-seed1"] == "to do"  # no shipped file, no run here
    batch = text.replace(
        "modex_cpu.safetensors|n_action_steps=16,dppo_iteration=60,dppo.batch_size=2048",
        "modex_cpu.safetensors|n_action_steps=16,dppo_iteration=60,dppo.batch_size=4096",
    )
    assert batch != text
    assert retrain_list(tmp_path, batch)["modex-seed0"] == "to do"
    other = text.replace(
        "modex_cpu.safetensors|n_action_steps=16", "modex_cpu.safetensors|n_action_steps=8"
    )
    assert other != text
    assert retrain_list(tmp_path, other)["modex-seed0"] == "to do"


def test_retrain_chain_runs_each_step_with_its_own_recipe_only(tmp_path):
    """The chain's own ``STEPS`` (and a ``PROFILE`` or ``SEED`` left in the caller's shell)
    never reaches a step's command: ``train_bc_rnn.sh`` reads ``STEPS`` as its optimiser
    steps, so ``STEPS=bc-rnn sh scripts/retrain_on_manifest.sh`` once handed it ``--steps
    bc-rnn``. A finished step leaves its ``.complete``."""
    import os
    import re
    import subprocess
    import sys

    text = (CKPT.parents[1] / "scripts" / "retrain_on_manifest.sh").read_text()
    probe = (
        'probe|runs/probe|echo "STEPS=${STEPS:-} PROFILE=${PROFILE:-} SEED=${SEED:-}" > seen.txt|\n'
    )
    text, n = re.subn(
        r"STEP_TABLE='\n.*?'\n", lambda m: "STEP_TABLE='\n" + probe + "'\n", text, flags=re.S
    )
    assert n == 1
    script = chain_copy(tmp_path, text)
    fake = tmp_path / "python"  # the data check passes; everything else is the real interpreter
    fake.write_text(
        f'#!/bin/sh\n[ "$1 $2" = "-m seqgrasp_env.data.manifest" ] && exit 0\n'
        f'exec {sys.executable} "$@"\n'
    )
    fake.chmod(0o755)
    subprocess.run(
        ["sh", str(script)],
        check=True,
        capture_output=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHON": str(fake), "STEPS": "probe", "PROFILE": "paper", "SEED": "7"},
    )
    assert (tmp_path / "seen.txt").read_text().strip() == "STEPS= PROFILE= SEED="
    assert (tmp_path / "runs" / "probe" / ".complete").is_file()
