"""What a user of Gymnasium's MuJoCo envs expects of SeqGrasp-v0: model/data, one horizon,
resets that fail cleanly, reward parts that add up, a guarded stage hand-over, headless
rendering and pinned registered defaults."""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from seqgrasp_env import rewards as R
from seqgrasp_env.expert import run_expert_episode

ROOT = Path(__file__).resolve().parents[1]


def test_model_and_data_are_exposed_as_in_mujoco_env(env):
    base = env.unwrapped
    assert isinstance(base.model, mujoco.MjModel) and isinstance(base.data, mujoco.MjData)
    assert base.model is base.physics.model and base.data is base.physics.data


# ---- one horizon --------------------------------------------------------------------------------


def _steps_until_truncated(env, limit=400):
    env.reset(seed=0, options={"opposition": "f2", "object": "box_m"})
    hold = env.unwrapped.task.ep.start_action.astype(np.float32)
    for k in range(1, limit + 1):
        *_, terminated, truncated, _ = env.step(hold)
        assert not terminated
        if truncated:
            return k
    return None


def test_the_horizon_is_max_episode_steps_and_truncates_once():
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    assert env.spec.max_episode_steps == env.unwrapped.DEFAULT_HORIZON == 150
    assert _steps_until_truncated(env) == 150
    short = gym.make("SeqGrasp-v0", point_cloud=False, max_episode_steps=7)
    assert short.spec.max_episode_steps == 7 and _steps_until_truncated(short) == 7
    longer = gym.make("SeqGrasp-v0", point_cloud=False, max_episode_steps=160)
    assert _steps_until_truncated(longer) == 160  # no second, silent limit inside the env
    with pytest.raises(ValueError, match="max_episode_steps"):
        gym.make("SeqGrasp-v0", horizon=100)


# ---- a refused reset changes nothing ------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        {"opposition": "f9"},
        {"object": "teapot"},
        {"stage": 5},
        {"colour": "red"},
        {"stage": 3, "opposition": "f1", "init_state": {"version": 1}},
    ],
)
def test_a_refused_first_reset_leaves_the_checked_env_usable(bad):
    env = gym.make("SeqGrasp-v0", point_cloud=False)  # the default checker stack of gym.make
    with pytest.raises(ValueError):
        env.reset(seed=0, options=bad)
    obs, info = env.reset(seed=0, options={"opposition": "f1", "object": "sphere_m"})
    for _ in range(3):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and np.isfinite(r)


def test_a_refused_reset_mid_episode_keeps_the_episode(env):
    env.reset(seed=0, options={"opposition": "f1", "object": "sphere_m"})
    hold = env.unwrapped.task.ep.start_action.astype(np.float32)
    env.step(hold)
    before = env.unwrapped.data.qpos.copy()
    with pytest.raises(ValueError, match="already in the grasp history"):
        env.reset(
            options={"opposition": "f1", "stage": 2, "init_state": _state_with_history(["f1"])}
        )
    np.testing.assert_array_equal(env.unwrapped.data.qpos, before)
    assert env.unwrapped.task.ep.objects == ["sphere_m"]
    env.step(hold)  # the episode goes on


def _state_with_history(history):
    from seqgrasp_env.bank import InitStateBank

    bank = InitStateBank.load()
    return next(s for s in bank.states if s.history == history)


# ---- reward parts -------------------------------------------------------------------------------


def _check_parts(info, reward):
    parts = {p: info[f"reward_{p}"] for p in R.PARTS}
    assert sum(parts.values()) == pytest.approx(reward, abs=1e-9)
    raw = {t: info[f"reward_raw_{t}"] for t in R.TERMS}
    if info["is_success"]:
        assert parts["grasp"] == parts["maintain"] == parts["avoid"] == parts["clip"] == 0.0
        assert parts["succ"] == raw["succ"] and parts["ina"] == pytest.approx(-0.5 * raw["ina"])
    else:
        assert parts["succ"] == 0.0 and parts["ina"] == 0.0
        assert parts["grasp"] == raw["grasp"] and parts["avoid"] == -raw["avoid"]
    return parts


def test_reward_parts_add_up_over_random_steps():
    env = gym.make("SeqGrasp-v0", point_cloud=False, stage=2)
    env.reset(seed=4)
    env.action_space.seed(4)
    for _ in range(40):
        _, r, _, _, info = env.step(env.action_space.sample())
        _check_parts(info, r)


def test_reward_parts_add_up_over_expert_episodes(env):
    """Stage 1 then stage 2 (the demo's f2 -> f1): success steps, and pre-success steps where
    grasp + maintain exceed r_max, so the clip residual is exercised."""
    seen = {"success": 0, "other": 0, "clipped": 0}

    def check(k, a, obs, r, info):
        parts = _check_parts(info, r)
        seen["success" if info["is_success"] else "other"] += 1
        seen["clipped"] += parts["clip"] != 0.0

    res = run_expert_episode(
        env, seed=0, options={"opposition": "f2", "object": "sphere_s"}, on_step=check
    )
    assert res["success"]
    res = run_expert_episode(
        env,
        seed=1,
        on_step=check,
        options={
            "opposition": "f1",
            "object": "cylinder_m",
            "init_state": env.unwrapped.stage_state(),
        },
    )
    assert res["success"] and seen["success"] > 0 and seen["other"] > 0 and seen["clipped"] > 0


def test_contributions_is_a_pure_function_that_sums_to_combine():
    cfg = R.RewardConfig()
    terms = {"succ": 5.0, "ina": 0.2, "grasp": 0.9, "maintain": 0.3, "avoid": 0.05}
    for solved in (True, False):
        parts = R.contributions(terms, solved, cfg)
        assert set(parts) == set(R.PARTS)
        assert sum(parts.values()) == pytest.approx(R.combine(terms, solved, cfg))
    assert R.contributions(terms, False, cfg)["clip"] == pytest.approx(1.0 - 1.15)


# ---- the stage hand-over ------------------------------------------------------------------------


def test_stage_state_refuses_an_unsolved_stage(env):
    with pytest.raises(ValueError, match="running episode"):
        gym.make("SeqGrasp-v0", point_cloud=False).unwrapped.stage_state()
    env.reset(seed=0, options={"opposition": "f1", "object": "sphere_m"})
    with pytest.raises(ValueError, match="not solved.*sphere_m"):
        env.unwrapped.stage_state()
    res = run_expert_episode(env, seed=1, options={"opposition": "f1", "object": "sphere_s"})
    assert res["success"] and env.unwrapped.stage_state().history == ["f1"]


# ---- rendering without a display ----------------------------------------------------------------


def _run_headless(code: str) -> subprocess.CompletedProcess:
    environ = {
        k: v
        for k, v in os.environ.items()
        if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")
    }
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=environ,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_rgb_rendering_works_without_a_display_or_mujoco_gl():
    proc = _run_headless(
        "import gymnasium as gym, os, seqgrasp_env\n"
        "e = gym.make('SeqGrasp-v0', render_mode='rgb_array', width=64, height=48)\n"
        "e.reset(seed=0); f = e.render()\n"
        "print(os.environ['MUJOCO_GL'], f.shape, int(f.std() > 5))\n"
    )
    assert proc.returncode == 0, proc.stderr
    backend, *rest = proc.stdout.split()
    assert backend in ("egl", "osmesa") and " ".join(rest) == "(48, 64, 3) 1"


def test_human_rendering_says_clearly_when_there_is_no_display():
    proc = _run_headless(
        "import gymnasium as gym, seqgrasp_env\ngym.make('SeqGrasp-v0', render_mode='human')\n"
    )
    assert proc.returncode != 0
    assert "RuntimeError" in proc.stderr and "needs a display" in proc.stderr


# ---- the registered defaults are pinned ---------------------------------------------------------


def test_registered_defaults_are_pinned():
    """SeqGrasp-v0's defaults. Changing one changes what the id means: make it a deliberate,
    documented decision (README), and once the defaults are frozen, a new version id."""
    env = gym.make("SeqGrasp-v0")
    base = env.unwrapped
    opt = base.model.opt
    pinned = {
        "max_episode_steps": env.spec.max_episode_steps,
        "frame_skip": base.frame_skip,
        "timestep": opt.timestep,
        "dt": base.dt,
        "integrator": int(opt.integrator),
        "solver": int(opt.solver),
        "iterations": int(opt.iterations),
        "cone": int(opt.cone),
        "impratio": opt.impratio,
        "n_points": base.observation_space["point_cloud"].shape[0],
        "osc": dataclasses.asdict(base.controller.config),
        "reward": dataclasses.asdict(base.reward_config),
        "placement": {k: float(v) for k, v in dataclasses.asdict(base.task.placement).items()},
    }
    assert pinned == {
        "max_episode_steps": 150,
        "frame_skip": 25,
        "timestep": 0.002,
        "dt": pytest.approx(0.05),
        "integrator": int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST),
        "solver": int(mujoco.mjtSolver.mjSOL_NEWTON),
        "iterations": 50,
        "cone": int(mujoco.mjtCone.mjCONE_ELLIPTIC),
        "impratio": 10.0,
        "n_points": 512,
        "osc": {
            "kp_pos": 150.0,
            "kp_ori": 150.0,
            "damping_ratio": 1.0,
            "kp_null": 10.0,
            "max_pos_error": 0.15,
            "max_ori_error": 0.8,
            "update_every": 1,
        },
        "reward": {
            "use_succ": True,
            "use_ina": True,
            "use_grasp": True,
            "use_maintain": True,
            "use_avoid": True,
            "r_succ": 5.0,
            "lambda_ina": 0.5,
            "r_min": -1.0,
            "r_max": 1.0,
            "lift_height": 0.10,
            "reach_scale": 0.05,
            "w_reach": 0.3,
            "w_contact": 0.3,
            "w_lift": 0.4,
            "w_maintain": 0.3,
            "maintain_scale": 0.02,
            "w_table": 0.5,
            "w_near": 0.2,
            "near_distance": 0.01,
            "w_off_os": 0.3,
        },
        "placement": {
            "xy_range": 0.10,
            "yaw_range": pytest.approx(np.pi / 4),
            "clearance": 0.02,
            "max_tries": 100.0,
        },
    }
    hand_and_objects = np.concatenate(
        [base.physics.hand_geoms, np.flatnonzero(base.physics.geom_slot >= 0)]
    )
    assert set(base.model.geom_condim[hand_and_objects].tolist()) == {4}


def test_a_refused_draw_leaves_the_rng_as_it_was():
    from seqgrasp_env.bank import InitStateBank

    env = gym.make("SeqGrasp-v0", point_cloud=False).unwrapped
    env.reset(seed=5)
    state = env.np_random.bit_generator.state
    only_f1 = InitStateBank([s for s in InitStateBank.load().states if s.history == ["f1"]])
    env._bank = only_f1  # a bank with no start state for f1
    with pytest.raises(ValueError, match="no stage-2 state"):
        env.reset(seed=9, options={"stage": 2, "opposition": "f1"})
    with pytest.raises(ValueError, match="no stage-2 state"):
        env.reset(options={"stage": 2, "opposition": "f1"})
    assert env.np_random.bit_generator.state == state
    env.reset(seed=9, options={"stage": 2, "opposition": "f2"})
    assert env.np_random_seed == 9
