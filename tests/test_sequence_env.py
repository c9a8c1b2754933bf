"""SeqGrasp-Sequence-v0: one episode runs stages 1 -> 2 -> 3; the privileged expert completes a
feasible sequence, a policy that does nothing times out at stage 1, seeds reproduce, bad options
raise."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import seqgrasp_env  # noqa: F401  (registers the envs)
from modex_policies.privileged_expert import PrivilegedExpert
from seqgrasp_env.protocol import FEASIBLE_STAGE3
from seqgrasp_env.sequence import SeqGraspSequenceEnv, run_sequence


class StandStill:
    """Holds each stage's start action (a zoo-interface policy that never grasps)."""

    requires_env = True

    def bind(self, env):
        self.env = env

    def reset(self, env_ids=None):
        pass

    def act(self, obs):
        return self.env.unwrapped.task.ep.start_action.astype(np.float32)


@pytest.fixture(scope="module")
def env():
    e = gym.make("SeqGrasp-Sequence-v0")
    yield e
    e.close()


def test_check_env():
    check_env(SeqGraspSequenceEnv(), skip_render_check=True)


def test_expert_completes_a_feasible_sequence_stage_by_stage(env):
    advanced = []
    result = run_sequence(
        env,
        PrivilegedExpert(),
        seed=0,
        options={"sequence": ["f2", "f1", "f3"]},
        on_step=lambda obs, info: advanced.append(
            (info["stage_advanced"], info["stage"], obs["history"].copy())
        ),
    )
    assert (
        result["success"] and result["stages_completed"] == 3 and result["end_reason"] == "success"
    )
    hand_overs = [(stage, hist) for adv, stage, hist in advanced if adv]
    assert [s for s, _ in hand_overs] == [2, 3]
    # the history observation gains each completed OS at the hand-over
    assert (hand_overs[0][1][4:] == -1).all() and not (hand_overs[1][1][4:] == -1).all()
    u = env.unwrapped
    assert u.task.ep.history == ["f2", "f1"] and u.stage_env.task.ep.stage == 3
    assert len(set(result["objects"])) >= 1 and None not in result["objects"]
    assert result["steps"] < 3 * u.stage_horizon
    # privileged methods read the current stage through the sequence env (SeqDiffuser)
    assert u.full_object_clouds()["held"].shape == (2, 1024, 3)


def test_standing_still_times_out_at_stage_one(env):
    result = run_sequence(env, StandStill(), seed=1)
    assert not result["success"] and result["end_reason"] == "timeout"
    assert result["stages_completed"] == 0 and result["steps"] == env.unwrapped.stage_horizon
    assert tuple(result["sequence"]) in FEASIBLE_STAGE3  # drawn among the feasible sequences
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())


def test_seeded_sequences_reproduce(env):
    a = run_sequence(env, PrivilegedExpert(), seed=7)
    b = run_sequence(env, PrivilegedExpert(), seed=7)
    assert a == b


def test_bad_options_raise():
    e = SeqGraspSequenceEnv()
    with pytest.raises(ValueError, match="OS"):
        e.reset(options={"sequence": ["f1", "f1", "f2"]})
    with pytest.raises(ValueError, match="3 OSes"):
        e.reset(options={"sequence": ["f1", "f2"]})
    with pytest.raises(ValueError, match="unknown reset options"):
        e.reset(options={"stage": 2})
    with pytest.raises(ValueError, match="unknown object|object"):
        e.reset(options={"objects": ["box_m", "teapot", "box_s"]})
    with pytest.raises(ValueError, match="per stage"):
        SeqGraspSequenceEnv(opposition="f1")
    with pytest.raises(ValueError, match="hold_steps"):
        SeqGraspSequenceEnv(hold_steps=0)
    e.close()


# ---------------------------------------------------------------------------- clutter scene
def test_clutter_reset_puts_all_three_objects_on_the_table_apart():
    e = SeqGraspSequenceEnv(scene="clutter")
    check_env(e, skip_render_check=True)
    for seed in range(5):
        obs, info = e.reset(seed=seed)
        p = e.physics
        assert info["scene"] == "clutter" and None not in info["objects"]
        assert info["waiting_objects"] == info["objects"][1:]
        pos = np.array([p.data.qpos[p.slot_qpos[s]][:3] for s in range(3)])
        specs = [p.object_spec(o) for o in info["objects"]]
        assert np.allclose(pos[:, 2], [sp.half_height for sp in specs])  # resting on the table
        for a in range(3):
            for b in range(a):
                assert (
                    np.linalg.norm(pos[a] - pos[b])
                    > specs[a].bounding_radius + specs[b].bounding_radius
                )
        # the mask marks exactly the points on the target
        m = obs["target_mask"] > 0
        d = np.linalg.norm(obs["point_cloud"] - pos[0], axis=1)
        assert 0 < m.sum() < len(m)
        assert (d[m] <= specs[0].bounding_radius + 1e-3).all()
        assert (d[~m] > specs[0].bounding_radius).all()


def test_expert_completes_a_clutter_sequence_and_targets_stay_where_they_lie():
    e = SeqGraspSequenceEnv(scene="clutter")
    trace = []

    def on_step(obs, info):
        p = e.physics
        trace.append(
            (
                info["stage_advanced"],
                info["stage"],
                np.array([p.data.qpos[p.slot_qpos[s]][:3] for s in range(3)]),
            )
        )

    r = run_sequence(
        e, PrivilegedExpert(), seed=2, options={"sequence": ["f2", "f1", "f3"]}, on_step=on_step
    )
    assert r["success"] and r["stages_completed"] == 3
    advances = [i for i, (adv, _, _) in enumerate(trace) if adv]
    assert [trace[i][1] for i in advances] == [2, 3]
    for i in advances:  # the new target and the one still waiting stay where they lay
        stage = trace[i][1]
        for slot in range(stage - 1, 3):
            assert np.allclose(trace[i][2][slot], trace[i - 1][2][slot], atol=2e-3), (stage, slot)


def test_target_mask_keeps_the_cloud_and_the_default_observation():
    from seqgrasp_env.env import SeqGraspEnv

    plain, masked = SeqGraspEnv(), SeqGraspEnv(target_mask=True)
    a, _ = plain.reset(seed=4, options={"stage": 1, "object": "box_m"})
    b, _ = masked.reset(seed=4, options={"stage": 1, "object": "box_m"})
    assert "target_mask" not in a and set(b) == set(a) | {"target_mask"}
    assert np.array_equal(a["point_cloud"], b["point_cloud"]) and (b["target_mask"] == 1).all()
    with pytest.raises(ValueError, match="room for 2 waiting"):
        masked.reset(options={"stage": 1, "waiting": ["box_m"] * 3})
    with pytest.raises(ValueError, match="name the target"):
        masked.reset(options={"stage": 1, "table_state": {"object_qpos": 0, "object_qvel": 0}})
    with pytest.raises(ValueError, match="object_qpos"):
        masked.reset(
            options={
                "stage": 1,
                "object": "box_m",
                "waiting": ["box_s"],
                "table_state": {"object_qpos": np.zeros((1, 7)), "object_qvel": np.zeros((1, 6))},
            }
        )
    with pytest.raises(ValueError, match="unknown scene"):
        SeqGraspSequenceEnv(scene="heap")
    # a refused table_state leaves the env as it was: the episode goes on
    masked.reset(seed=1, options={"stage": 1, "object": "box_m", "waiting": ["box_s"]})
    state = masked.np_random.bit_generator.state
    with pytest.raises(ValueError, match="table_state is of the objects"):
        masked.reset(
            options={
                "stage": 1,
                "object": "box_m",
                "waiting": ["box_s"],
                "table_state": {
                    "objects": ["box_s", "box_m"],
                    "object_qpos": np.zeros((2, 7)),
                    "object_qvel": np.zeros((2, 6)),
                },
            }
        )
    assert masked.np_random.bit_generator.state == state
    masked.step(masked.task.ep.start_action)


def test_clutter_objects_do_not_depend_on_passing_the_sequence():
    e = SeqGraspSequenceEnv(scene="clutter")
    _, drawn = e.reset(seed=5)
    _, passed = e.reset(seed=5, options={"sequence": drawn["sequence"]})
    assert drawn["objects"] == passed["objects"]
