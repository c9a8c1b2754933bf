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
    result = run_sequence(env, PrivilegedExpert(), seed=0, options={"sequence": ["f2", "f1", "f3"]},
                          on_step=lambda obs, info: advanced.append(
                              (info["stage_advanced"], info["stage"], obs["history"].copy())))
    assert result["success"] and result["stages_completed"] == 3 and result["end_reason"] == "success"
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
