"""The method-neutral core: registry, checkpoints of any method, the recorded chunk queue, the
vector backend of the evaluation, and a user's own agent through EvalRunner."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import save as st_save
from test_modex_evaluate import SignPolicy, make_fake_env
from torch import nn

from modex_policies.core.checkpoint import (
    CheckpointError,
    checkpoint_method,
    load_policy,
    save_policy,
)
from modex_policies.core.interface import ChunkedPolicy, Policy
from modex_policies.core.registry import Method, get_method, methods, register_method
from modex_policies.evaluation.protocol import EvalConfig
from modex_policies.evaluation.runners import EvalRunner
from modex_policies.modex.config import get_profile
from modex_policies.modex.policy import ModexPolicy
from seqgrasp_env.data.episodes import StepWindows, synthetic_episodes
from seqgrasp_env.spaces import ACTION_DIM

torch.set_num_threads(1)


# ---- a third-party method: a tiny checkpointable chunking policy ------------------------------


class BiasConfig:
    def __init__(self, value: float = 0.0):
        self.value = float(value)

    def to_json(self) -> str:
        return json.dumps({"value": self.value})

    @classmethod
    def from_dict(cls, d):
        return cls(**d)


class BiasPolicy(nn.Module, ChunkedPolicy):
    """Every action is a learned constant; chunks of 4, 2 executed."""

    config_class = BiasConfig

    def __init__(self, config: BiasConfig):
        nn.Module.__init__(self)
        ChunkedPolicy.__init__(self, n_obs_steps=1, n_action_steps=2)
        self.config = config
        self.bias = nn.Parameter(torch.full((ACTION_DIM,), config.value))

    def predict_chunk(self, obs_batch, *, record=False):
        n = obs_batch["qpos"].shape[0]
        chunk = self.bias.detach().numpy()[None, None].repeat(n, 0).repeat(4, 1).copy()
        return (chunk, {"called_with": n}) if record else chunk


register_method(Method("test-bias", f"{__name__}:BiasPolicy", display_name="Bias"))


def test_registry_knows_the_builtins_and_names_unknown_methods():
    assert {"modex-bc", "modex"} <= set(methods())
    assert get_method("modex-bc").load_class() is ModexPolicy
    assert get_method("modex-bc").title == "MoDex-BC"
    with pytest.raises(ValueError, match="unknown method 'nope'.*modex-bc"):
        get_method("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_method(Method("modex-bc", "somewhere.else:Other"))
    with pytest.raises(ValueError, match="module:Class"):
        Method("bad", "no_colon_here")


def test_load_policy_builds_the_class_of_the_checkpoints_method(tmp_path):
    path = tmp_path / "bias.safetensors"
    save_policy(BiasPolicy(BiasConfig(0.25)), path)
    assert checkpoint_method(path).name == "test-bias"
    policy = load_policy(path)
    assert type(policy) is BiasPolicy and policy.config.value == 0.25
    policy.reset()
    np.testing.assert_allclose(
        policy.act(
            {
                "opposition": np.zeros(4),
                "history": -np.ones(8),
                "qpos": np.zeros(23),
                "point_cloud": np.zeros((8, 3)),
            }
        ),
        np.full(ACTION_DIM, 0.25),
    )
    with pytest.raises(CheckpointError, match="holds a Bias policy.*not a MoDex-BC one"):
        load_policy(path, method="modex-bc")


def test_a_file_naming_an_unregistered_class_is_refused_without_importing_it(tmp_path):
    path = tmp_path / "evil.safetensors"
    meta = {
        "format": "modex_policy",
        "format_version": "1",
        "policy_class": "system",
        "config": "{}",
    }
    path.write_bytes(st_save({"w": torch.zeros(1)}, metadata=meta))
    with pytest.raises(CheckpointError, match="no registered method is implemented by .*'system'"):
        load_policy(path)
    meta = dict(meta, method="os-system")
    path.write_bytes(st_save({"w": torch.zeros(1)}, metadata=meta))
    with pytest.raises(CheckpointError, match="unknown method 'os-system'"):
        load_policy(path)


# ---- the DPPO seam: the chunk queue returns the sampled chain ----------------------------------


def _fitted_modex():
    episodes = synthetic_episodes(n_episodes=2, length=10, n_points=16)
    cfg = get_profile("test").policy.replace(n_points=16, horizon=8, n_action_steps=4)
    torch.manual_seed(0)
    policy = ModexPolicy(cfg)
    policy.fit_normalizer(episodes)
    windows = StepWindows(episodes, cfg.n_obs_steps, cfg.horizon)
    obs = {k: v[:, -1] for k, v in windows.batch(np.array([0, 5]))["obs"].items()}
    return policy.eval(), obs


def test_recording_returns_the_chain_and_does_not_change_the_actions():
    policy, obs = _fitted_modex()
    torch.manual_seed(3)
    policy.reset()
    plain = [policy.act_batch(obs) for _ in range(5)]
    torch.manual_seed(3)
    policy.reset()
    recorded = [policy.act_batch(obs, record=True) for _ in range(5)]
    for a, (b, _) in zip(plain, recorded):
        np.testing.assert_array_equal(a, b)
    # A chunk of Tp = 8 with Ta = 4: new chunks at steps 0 and 4 only, for both envs.
    records = [r for _, r in recorded]
    assert [r is None for r in records] == [False, True, True, True, False]
    rec = records[0]
    np.testing.assert_array_equal(rec.env_ids, [0, 1])
    assert rec.chunk.shape == (2, 8, ACTION_DIM) and rec.obs["qpos"].shape == (2, 2, 23)
    np.testing.assert_array_equal(rec.chunk[:, :4], np.stack([recorded[k][0] for k in range(4)], 1))
    chain = rec.chain
    assert chain.chunks.shape == (2, policy.config.num_inference_steps + 1, 8, ACTION_DIM)
    # Normal tensors (not inference-mode ones): DPPO differentiates through re-evaluated steps.
    assert not chain.means.is_inference() and not chain.chunks.is_inference()
    clean = policy.action_normalizer.unnormalize(chain.chunks[:, -1]).numpy()
    np.testing.assert_allclose(clean, rec.chunk, atol=1e-6)


def test_only_envs_that_replan_are_recorded():
    policy, obs = _fitted_modex()
    policy.reset()
    policy.act_batch(obs, record=True)
    policy.reset(env_ids=[1])
    _, rec = policy.act_batch(obs, record=True)
    np.testing.assert_array_equal(rec.env_ids, [1])
    assert rec.chunk.shape[0] == 1 and rec.chain.chunks.shape[0] == 1


def test_a_test_time_ta_replans_that_often_and_is_bounded_by_the_chunk():
    policy, obs = _fitted_modex()  # Tp = 8, Ta = 4
    assert policy.chunk_length == 8
    policy.set_action_steps(2)
    _ = policy.act_batch(obs)
    records = [policy.act_batch(obs, record=True)[1] for _ in range(5)]
    # chunks at steps 0, 2, 4: with the first step already taken, steps 2 and 4 of these five
    assert [r is not None for r in records] == [False, True, False, True, False]
    for bad in (0, 9, 2.5, True):
        with pytest.raises(ValueError, match="n_action_steps must be an int in 1..8"):
            policy.set_action_steps(bad)
    assert policy.n_action_steps == 2


# ---- evaluation on gymnasium.vector envs -------------------------------------------------------


@pytest.mark.parametrize("num_envs", [1, 3])
def test_vector_backend_gives_the_pool_backends_rows(num_envs):
    """SignPolicy uses no RNG, so both backends must agree trial by trial, invalid trials too."""
    common = dict(trials_per_os=3, seeds=(0, 1), show_progress=False)
    pool = EvalRunner(EvalConfig(workers=1, **common), env_factory=make_fake_env)
    m_pool = pool.run(SignPolicy)
    vec = EvalRunner(
        EvalConfig(backend="vector", num_envs=num_envs, **common), env_factory=make_fake_env
    )
    m_vec = vec.run(SignPolicy)
    assert vec.results == pool.results
    assert json.dumps(m_vec, sort_keys=True) == json.dumps(m_pool, sort_keys=True)  # NaN-safe
    assert m_vec["eval/stage3/n_invalid"] == 2 * 3  # f4 at stage 3 has no start state
    with pytest.raises(ValueError, match="backend"):
        EvalConfig(backend="spark")


class HoldStill(Policy):
    """A user's agent: no torch, no chunking; holds the hand where the episode started."""

    def reset(self, env_ids=None):
        pass

    def act_batch(self, obs_batch):
        n = len(obs_batch["qpos"])
        home = np.array([0.50, 0.0, 0.30, 0.0, np.pi / 2, 0.0] + [0.0] * 16, np.float32)
        return np.tile(home, (n, 1))


def test_a_users_agent_runs_through_the_evaluation_on_the_real_env():
    """Both backends on the real env give the very same rows, the failure breakdown's fields
    (target_dz, target_held, held_all) and the start state's history included (the ``all``
    protocol asks for none, so the env draws it and the row records which)."""
    results = {}
    for backend in ("pool", "vector"):
        for protocol in ("feasible", "all"):
            cfg = EvalConfig(
                stages=(1, 2),
                oppositions=("f1", "f4"),
                trials_per_os=1,
                seeds=(0,),
                horizon=3,
                workers=1,
                backend=backend,
                num_envs=2,
                show_progress=False,
                protocol=protocol,
            )
            runner = EvalRunner(cfg)
            metrics = runner.run(HoldStill)
            assert len(runner.results) == 4
            assert all(r["valid"] and r["steps"] == 3 for r in runner.results)
            assert metrics["eval/stage1/success_rate"] == 0.0  # holding still lifts nothing
            results[backend, protocol] = sorted(
                runner.results, key=lambda r: (r["stage"], r["opposition"])
            )
    feasible, drawn = results["pool", "feasible"], results["pool", "all"]
    assert all(isinstance(r["target_dz"], float) for r in feasible)
    assert any(r["held_all"] for r in feasible if r["stage"] == 2)  # still holding
    assert all(r["start_history"] == r["history"] for r in feasible)
    for r in drawn:
        start = r["start_history"].split("->") if r["start_history"] else []
        assert r["history"] == "" and len(start) == r["stage"] - 1
        assert r["opposition"] not in start
    for protocol in ("feasible", "all"):
        assert results["vector", protocol] == results["pool", protocol]


def test_the_privileged_expert_is_a_method_of_the_evaluation(tmp_path, capsys):
    from modex_policies.evaluation.cli import main

    spec = get_method("expert")
    assert not spec.needs_checkpoint and spec.title == "Expert (privileged)"
    cfg = EvalConfig(
        stages=(1,),
        oppositions=("f1", "f3"),
        trials_per_os=1,
        seeds=(0,),
        workers=1,
        show_progress=False,
    )
    runner = EvalRunner(cfg)
    metrics = runner.run(spec.load_class())
    assert metrics["eval/stage1/success_rate"] == 1.0  # the expert lifts these (ceiling row)
    with pytest.raises(ValueError, match="pool backend only"):
        EvalRunner(
            EvalConfig(
                stages=(1,),
                oppositions=("f1",),
                trials_per_os=1,
                seeds=(0,),
                backend="vector",
                show_progress=False,
            )
        ).run(spec.load_class())
    assert main(["--method", "modex-bc", "--out", str(tmp_path)]) == 2
    assert "pass --checkpoint" in capsys.readouterr().err
    assert main(["--out", str(tmp_path)]) == 2
    assert "exactly one of --checkpoint" in capsys.readouterr().err


def test_a_grasp_the_planner_refuses_holds_still_and_says_why():
    import gymnasium as gym

    from modex_policies.privileged_expert import PrivilegedExpert

    env = gym.make("SeqGrasp-v0", point_cloud=False)
    obs, _ = env.reset(seed=0, options={"stage": 3, "opposition": "f3", "history": ["f4", "f2"]})
    expert = PrivilegedExpert()
    expert.bind(env)
    expert.reset()
    a = expert.act(obs)
    assert "clamp fingers" in expert.planner_error
    np.testing.assert_allclose(a, env.unwrapped.task.ep.start_action, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="one env"):
        expert.act_batch({k: np.stack([v, v]) for k, v in obs.items()})
