"""The dm_env adapter (seqgrasp_env.dm_env_adapter): the dm_env contract, truncation and
termination discounts, auto-restart after LAST, seeding, reset options, specs, bad actions.

Episodes are 5 steps long (``gym.make(..., max_episode_steps=5)``: Gymnasium's ``TimeLimit``),
so the file runs in seconds.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

dm_env = pytest.importorskip("dm_env")
pytest.importorskip("tree")  # dm_env.test_utils needs dm-tree

import gymnasium as gym  # noqa: E402
from absl.testing import absltest  # noqa: E402
from dm_env import specs, test_utils  # noqa: E402

import seqgrasp_env  # noqa: E402,F401  (registers SeqGrasp-v0)
from seqgrasp_env.dm_env_adapter import SeqGraspDmEnv, derive_seed  # noqa: E402
from seqgrasp_env.objects import OBJECT_NAMES  # noqa: E402
from seqgrasp_env.opposition import OPPOSITION_SPACES  # noqa: E402

H = 5  # episode length used throughout


def mid_action(env: SeqGraspDmEnv) -> np.ndarray:
    s = env.action_spec()
    return ((s.minimum.astype(np.float64) + s.maximum) / 2).astype(s.dtype)


# ---------------------------------------------------------------- dm_env's contract tests
class _ContractMixin(test_utils.EnvironmentTestMixin):
    def make_action_sequence(self):
        # 2.4 episodes: crosses LAST -> FIRST twice, so the end-of-episode contract is checked.
        a = mid_action(self.environment)
        for _ in range(2 * (H + 1) + 2):
            yield a


class DmEnvContractCloudTest(_ContractMixin, absltest.TestCase):
    """Point cloud on; the adapter makes the gym env."""

    def make_object_under_test(self):
        return SeqGraspDmEnv(seed=0, stage=1, max_episode_steps=H)


class DmEnvContractTimeLimitTest(_ContractMixin, absltest.TestCase):
    """Point cloud off; an existing gym env is wrapped."""

    def make_object_under_test(self):
        return SeqGraspDmEnv(
            gym.make("SeqGrasp-v0", stage=1, point_cloud=False, max_episode_steps=H), seed=1
        )


# ---------------------------------------------------------------- adapter specifics
@pytest.fixture
def denv():
    e = SeqGraspDmEnv(seed=123, stage=1, max_episode_steps=H)
    yield e
    e.close()


def run_episode(env: SeqGraspDmEnv, actions):
    ts = env.reset()
    steps = [ts]
    for a in actions:
        ts = env.step(a)
        steps.append(ts)
        if ts.last():
            break
    return steps


def test_truncation_is_last_with_discount_one(denv):
    steps = run_episode(denv, [mid_action(denv)] * (H + 3))
    assert len(steps) == H + 1
    assert steps[0].step_type is dm_env.StepType.FIRST
    assert steps[0].reward is None and steps[0].discount is None
    for ts in steps[1:-1]:
        assert ts.step_type is dm_env.StepType.MID and ts.discount == 1.0
    last = steps[-1]
    assert last.step_type is dm_env.StepType.LAST
    assert last.discount == 1.0  # truncated, not terminal: agents keep bootstrapping
    assert isinstance(last.reward, float) and np.isfinite(last.reward)
    assert denv.last_info["sim_unstable"] is False  # a time-limit truncation, not a blow-up


def test_explicit_time_limit_wrapper_truncation():
    from gymnasium.wrappers import TimeLimit

    gym_env = TimeLimit(gym.make("SeqGrasp-v0", stage=1, point_cloud=False), max_episode_steps=3)
    with SeqGraspDmEnv(gym_env, seed=0) as e:
        steps = run_episode(e, [mid_action(e)] * 10)
        assert len(steps) == 4 and steps[-1].last() and steps[-1].discount == 1.0


class _TerminateAt(gym.Wrapper):
    """Terminates (task-wise) after ``n`` steps; records close()."""

    def __init__(self, env, n):
        super().__init__(env)
        self.n, self.t, self.closed = n, 0, False

    def reset(self, **kw):
        self.t = 0
        return self.env.reset(**kw)

    def step(self, action):
        obs, r, _, trunc, info = self.env.step(action)
        self.t += 1
        return obs, r, self.t >= self.n, trunc, info

    def close(self):
        self.closed = True
        super().close()


def test_termination_discount_zero_and_close():
    gym_env = _TerminateAt(
        gym.make("SeqGrasp-v0", stage=1, point_cloud=False, max_episode_steps=2), n=2
    )
    e = SeqGraspDmEnv(gym_env, seed=0)
    assert e.gym_env is gym_env
    steps = run_episode(e, [mid_action(e)] * 5)
    # At step 2 both flags are set: termination wins.
    assert len(steps) == 3 and steps[-1].last() and steps[-1].discount == 0.0
    e.close()
    assert gym_env.closed


def test_step_after_last_restarts(denv):
    a = mid_action(denv)
    first = denv.step(a)  # fresh adapter: step() resets, action ignored
    assert first.first() and denv.episode_index == 0
    for _ in range(H):
        ts = denv.step(a)
    assert ts.last()
    ts = denv.step(np.full_like(a, np.nan))  # ignored: it starts the next episode
    assert ts.first() and ts.reward is None and ts.discount is None
    assert denv.episode_index == 1
    assert denv.step(a).mid()
    # an explicit reset() mid-episode also starts a new episode
    assert denv.reset().first() and denv.episode_index == 2


def _rollout(seed, n_episodes=2, **kw):
    e = SeqGraspDmEnv(seed=seed, stage=1, max_episode_steps=H, **kw)
    rng = np.random.default_rng(7)  # same actions for every adapter
    s = e.action_spec()
    out = []
    for _ in range(n_episodes):
        acts = [rng.uniform(s.minimum, s.maximum).astype(np.float32) for _ in range(H)]
        steps = run_episode(e, acts)
        out.append(
            (
                [ts.observation for ts in steps],
                [ts.reward for ts in steps[1:]],
                e.last_info["object"],
                e.last_info["opposition"],
            )
        )
    e.close()
    return out


def test_same_seed_same_episodes():
    a, b = _rollout(5), _rollout(5)
    for (obs_a, rew_a, obj_a, os_a), (obs_b, rew_b, obj_b, os_b) in zip(a, b):
        assert (obj_a, os_a) == (obj_b, os_b)
        assert rew_a == rew_b
        for oa, ob in zip(obs_a, obs_b):
            assert oa.keys() == ob.keys()
            for k in oa:
                np.testing.assert_array_equal(oa[k], ob[k], err_msg=k)
    # the two episodes are reset with different seeds (derived from [seed, k])
    assert derive_seed(5, 0) != derive_seed(5, 1)
    assert not np.array_equal(a[0][0][0]["point_cloud"], a[1][0][0]["point_cloud"])


def test_reset_options_dict_and_callable():
    os_names = list(OPPOSITION_SPACES)
    with SeqGraspDmEnv(
        seed=0,
        reset_options={"object": OBJECT_NAMES[0], "opposition": os_names[0]},
        stage=1,
        point_cloud=False,
        max_episode_steps=H,
    ) as e:
        for _ in range(2):
            e.reset()
            assert e.last_info["object"] == OBJECT_NAMES[0]
            assert e.last_info["opposition"] == os_names[0]

    seen = []

    def opts(k):
        seen.append(k)
        return {
            "stage": 1,
            "object": OBJECT_NAMES[k % len(OBJECT_NAMES)],
            "opposition": os_names[k % len(os_names)],
        }

    with SeqGraspDmEnv(seed=0, reset_options=opts, point_cloud=False, max_episode_steps=H) as e:
        a = mid_action(e)
        for k in range(3):
            # episode 0 and 2 by reset(), episode 1 by the auto-reset after LAST
            ts = e.reset() if k != 1 else e.step(a)
            assert ts.first() and e.episode_index == k
            assert e.last_info["object"] == OBJECT_NAMES[k % len(OBJECT_NAMES)]
            assert e.last_info["opposition"] == os_names[k % len(os_names)]
            if k == 0:
                for _ in range(H):
                    ts = e.step(a)
                assert ts.last()
    assert seen == [0, 1, 2]


def test_specs_match_gym_spaces(denv):
    obs_space, act_space = denv.gym_env.observation_space, denv.gym_env.action_space
    obs_spec = denv.observation_spec()
    assert isinstance(obs_spec, dict) and set(obs_spec) == set(obs_space.spaces)
    for k, box in obs_space.spaces.items():
        s = obs_spec[k]
        assert isinstance(s, specs.BoundedArray) and s.name == k
        assert s.shape == box.shape and s.dtype == box.dtype == np.float32
        np.testing.assert_array_equal(s.minimum, np.broadcast_to(box.low, s.shape))
        np.testing.assert_array_equal(s.maximum, np.broadcast_to(box.high, s.shape))
    a = denv.action_spec()
    assert isinstance(a, specs.BoundedArray)
    assert a.shape == act_space.shape == (22,) and a.dtype == act_space.dtype == np.float32
    np.testing.assert_array_equal(a.minimum, act_space.low)
    np.testing.assert_array_equal(a.maximum, act_space.high)
    assert denv.reward_spec().shape == () and denv.reward_spec().dtype == np.float64
    d = denv.discount_spec()
    assert d.shape == () and d.minimum == 0.0 and d.maximum == 1.0
    ts = denv.reset()
    for k, v in ts.observation.items():
        obs_spec[k].validate(v)
    assert obs_space.contains(ts.observation)


def test_bad_actions_raise_value_error(denv):
    denv.reset()
    a = mid_action(denv)
    bad_nan = a.copy()
    bad_nan[3] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf at indices \[3\]"):
        denv.step(bad_nan)
    with pytest.raises(ValueError, match="action must have shape"):
        denv.step(a[:-1])
    with pytest.raises(ValueError, match="NaN or inf"):
        denv.step(np.full_like(a, np.inf))
    # the episode is still in progress and intact
    ts = denv.step(a)
    assert ts.mid() and denv.episode_index == 0


def test_constructor_validation():
    e = gym.make("SeqGrasp-v0", point_cloud=False)
    with pytest.raises(TypeError, match="existing env"):
        SeqGraspDmEnv(e, max_episode_steps=3)
    with pytest.raises(ValueError, match="seed"):
        SeqGraspDmEnv(e, seed=-1)
    with pytest.raises(TypeError, match="reset_options"):
        SeqGraspDmEnv(e, reset_options=[("stage", 1)])
    e.close()


def test_imports_dm_env_not_dm_control():
    code = (
        "import sys, seqgrasp_env.dm_env_adapter; "
        "assert 'dm_control' not in sys.modules, 'dm_control imported'"
    )
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    r = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "GLFW" not in r.stderr
