"""The expert (Algorithm 1) grasps with every OS at stage 1 and chains a stage-2 grasp."""

import gymnasium as gym
import numpy as np
import pytest

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
from seqgrasp_env.expert import ExecutorConfig, run_expert_episode


@pytest.fixture(scope="module")
def env():
    e = gym.make("SeqGrasp-v0", point_cloud=False)
    yield e
    e.close()


def test_executor_fits_horizon():
    assert ExecutorConfig().total_steps <= 140


@pytest.mark.parametrize(
    "os_name, obj",
    [
        ("f1", "box_m"),
        ("f2", "cylinder_m"),
        ("f3", "sphere_l"),
        ("f4", "box_m"),
    ],
)
def test_stage1_success_per_os(env, os_name, obj):
    r = run_expert_episode(env, seed=1, options={"opposition": os_name, "object": obj})
    assert r["success"], r["info"]
    assert r["info"]["target_dz"] >= 0.10
    assert r["info"]["action_clipped_total"] == 0


def test_stage2_f4_then_f1(env):
    r1 = run_expert_episode(env, seed=1, options={"opposition": "f4", "object": "box_m"})
    assert r1["success"]
    state = env.unwrapped.stage_state()
    assert state.history == ["f4"]
    r2 = run_expert_episode(
        env, seed=2, options={"init_state": state, "opposition": "f1", "object": "cylinder_m"}
    )
    assert r2["success"], r2["info"]
    assert r2["info"]["held"].all()
    assert r2["info"]["history"] == ["f4"]


def test_reused_os_is_refused(env):
    run_expert_episode(env, seed=1, options={"opposition": "f1", "object": "box_m"})
    state = env.unwrapped.stage_state()
    with pytest.raises(ValueError):
        env.reset(seed=2, options={"init_state": state, "opposition": "f1"})


def test_stage3_f2_f1_f3(env):
    """f2 clamp, thumb pinch against the busy straight index, one-sided f3 clamp on the middle."""
    state = None
    for k, (os_name, obj) in enumerate([("f2", "sphere_s"), ("f1", "cylinder_m"), ("f3", "box_l")]):
        opts = {"opposition": os_name, "object": obj}
        if state is not None:
            opts["init_state"] = state
        r = run_expert_episode(env, seed=k, options=opts)
        assert r["success"], (os_name, r["info"])
        if k < 2:
            state = env.unwrapped.stage_state()
    assert r["info"]["held"].all()
    assert r["info"]["history"] == ["f2", "f1"]


def test_hold_predicate_and_acceptance_match_env_success(env):
    from seqgrasp_env.expert import hold, trial_succeeded

    r = run_expert_episode(
        env, seed=1, options={"opposition": "f1", "object": "box_m"}, record=True
    )
    infos = r["trajectory"]["infos"]
    assert hold(infos) and trial_succeeded(infos) == r["success"] is True
    dropped = [dict(infos[-1], held=np.array([True, False]))]
    assert not hold(dropped) and not trial_succeeded(dropped)
    low = [dict(infos[-1], target_dz=0.05)]
    assert not trial_succeeded(low)
