"""EvalRunner: the paper's protocol against a small fake SeqGrasp-like env."""

import csv
import functools
import json

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from modex_policies.core.interface import ChunkedPolicy
from modex_policies.evaluation.protocol import EvalConfig, episode_seed, trial_specs
from modex_policies.evaluation.report import markdown_table, summary_rows, write_report
from modex_policies.evaluation.runners import EvalRunner
from modex_policies.evaluation.stats import wilson_interval
from seqgrasp_env.opposition import history_vector, os_vector


class FakeSeqGraspEnv(gymnasium.Env):
    """3-step episodes; success iff the policy's mean first action coordinate is > 0 and the
    seed is even; stage 3 has no start state for f4 (raises ValueError like the real env)."""

    def __init__(self, stage=1, horizon=3):
        self.stage, self.horizon = stage, horizon
        self.observation_space = spaces.Dict(
            {
                "opposition": spaces.Box(-1, 1, (4,)),
                "history": spaces.Box(-1, 1, (8,)),
                "qpos": spaces.Box(-5, 5, (23,)),
                "point_cloud": spaces.Box(-5, 5, (8, 3)),
            }
        )
        self.action_space = spaces.Box(-5, 5, (22,))

    def _obs(self):
        return {
            "opposition": os_vector(self.os),
            "history": history_vector([]),
            "qpos": np.full(23, self.t, np.float32),
            "point_cloud": np.zeros((8, 3), np.float32),
        }

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if options["stage"] != self.stage:
            raise AssertionError("runner must pass the env's stage")
        if self.stage == 3 and options["opposition"] == "f4":
            raise ValueError("no banked stage-3 start state is compatible with f4")
        self.os, self.t, self.seed, self.sum = options["opposition"], 0, seed, 0.0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.sum += float(action[0])
        success = self.sum > 0 and self.seed % 2 == 0
        return self._obs(), 0.0, False, self.t >= self.horizon, {"is_success": success}


def make_fake_env(stage):
    return FakeSeqGraspEnv(stage=stage)


class SignPolicy(ChunkedPolicy):
    """Acts +1 for f1/f2 and -1 otherwise."""

    def __init__(self):
        super().__init__(n_obs_steps=2, n_action_steps=2)

    def predict_chunk(self, obs_batch):
        sign = np.where(obs_batch["opposition"][:, -1, 1] > 0, 1.0, -1.0)  # index: f1, f2
        return np.broadcast_to(sign[:, None, None], (len(sign), 4, 22)).astype(np.float32).copy()

    def compute_loss(self, batch):
        raise NotImplementedError


def test_protocol_seeds_are_fixed_distinct_and_disjoint_from_training():
    cfg = EvalConfig()
    specs = trial_specs(cfg)
    assert len(specs) == 3 * 3 * 4 * 20  # seeds x stages x OSes x trials: 240 per seed
    seeds = [s.env_seed for s in specs]
    assert len(set(seeds)) == len(seeds) and min(seeds) >= 100_000
    assert episode_seed(100_000, 1, 2, 3, 4) == trial_specs(cfg)[0].env_seed + 10_000 + 1_000 + 304
    with pytest.raises(ValueError, match="stages"):
        EvalConfig(stages=(4,))


class CountingSignPolicy(SignPolicy):
    """SignPolicy that counts its chunk predictions (in this process)."""

    calls = 0

    def predict_chunk(self, obs_batch):
        CountingSignPolicy.calls += 1
        return super().predict_chunk(obs_batch)


@pytest.mark.parametrize("backend", ["pool", "vector"])
def test_the_runner_applies_a_test_time_ta_to_every_policy_it_builds(backend):
    """EvalConfig.n_action_steps reaches the policies of any factory (not only the CLI's):
    3-step episodes re-plan at steps 0 and 2 with the policy's own Ta 2, every step with Ta 1."""
    calls = {}
    for ta in (None, 1):
        CountingSignPolicy.calls = 0
        cfg = EvalConfig(
            stages=(1,),
            oppositions=("f1",),
            trials_per_os=2,
            seeds=(0,),
            workers=1,
            backend=backend,
            num_envs=1,
            show_progress=False,
            n_action_steps=ta,
        )
        EvalRunner(cfg, env_factory=make_fake_env).run(CountingSignPolicy)
        calls[ta] = CountingSignPolicy.calls
    assert calls == {None: 2 * 2, 1: 2 * 3}


@pytest.mark.parametrize("workers", [1, 2])
def test_runner_reports_per_stage_success_and_invalid_trials(tmp_path, workers):
    cfg = EvalConfig(trials_per_os=4, seeds=(0, 1), workers=workers, show_progress=False)
    runner = EvalRunner(cfg, env_factory=make_fake_env)
    metrics = runner.run(SignPolicy)
    # f1, f2 succeed on even seeds (half the trials), f3/f4 never: 25% at stages 1 and 2.
    assert metrics["eval/stage1/success_rate"] == pytest.approx(0.25)
    assert metrics["eval/stage1/f1/success_rate"] == pytest.approx(0.5)
    assert metrics["eval/stage1/f4/success_rate"] == 0.0
    assert metrics["eval/stage1/n_episodes"] == 2 * 4 * 4
    # Stage 3: f4 trials cannot run; they count as failures (the denominator is every trial):
    # 4 of 16 trials per seed succeed.
    assert metrics["eval/stage3/n_invalid"] == 2 * 4
    assert metrics["eval/stage3/n_episodes"] == 2 * 4 * 4
    assert metrics["eval/stage3/success_rate"] == pytest.approx(0.25)
    assert metrics["eval/stage3/success_rate_std"] == pytest.approx(0.0)
    assert metrics["eval/average/success_rate"] == pytest.approx(0.25)
    write_report(tmp_path, runner.results, metrics, cfg, method="Sign")
    md = (tmp_path / "summary.md").read_text()
    # 8 of 32 pooled: Wilson 95 % = 13.3-42.1 %
    assert "| stage 1 | 25.00 +- 0.00 | 13.3-42.1 |" in md and "| 32 | 0 |" in md
    assert "| stage 3 | 25.00 +- 0.00 | 13.3-42.1 |" in md and "| 32 | 8 |" in md
    assert "Protocol `feasible`, start states from the evaluation bank" in md
    prov = json.loads((tmp_path / "provenance.json").read_text())
    assert prov["bank"] == "evaluation" and len(prov["bank_sha256"]) == 64
    import mujoco  # the stack that computed it: trials can differ across MuJoCo versions

    assert prov["software"]["mujoco"] == mujoco.__version__
    assert (tmp_path / "episodes.csv").read_text().count("\n") == 1 + 2 * 3 * 4 * 4
    assert "policy_trained_on_manifest" not in prov and "trained under" not in md
    # a checkpoint trained under another manifest: both ids, in the summary and the provenance
    write_report(tmp_path, runner.results, metrics, cfg, method="Sign", trained_on="0123456789ab")
    assert (
        "The policy was trained under manifest `0123456789ab`."
        in (tmp_path / "summary.md").read_text()
    )
    prov = json.loads((tmp_path / "provenance.json").read_text())
    assert prov["policy_trained_on_manifest"] == "0123456789ab"
    write_report(tmp_path, runner.results, metrics, cfg, method="Sign", trained_on="not recorded")
    assert "does not record the manifest" in (tmp_path / "summary.md").read_text()


def test_results_do_not_depend_on_worker_assignment():
    cfg = EvalConfig(stages=(1,), trials_per_os=2, seeds=(0,), workers=1, show_progress=False)
    a = EvalRunner(cfg, env_factory=make_fake_env)
    a.run(SignPolicy)
    b = EvalRunner(cfg, env_factory=make_fake_env)
    b.run(functools.partial(SignPolicy))
    assert a.results == b.results
    rows = summary_rows(
        {
            "eval/stage1/success_rate": 0.5,
            "eval/stage1/success_rate_std": 0.1,
            "eval/stage1/wilson95_low": 0.2,
            "eval/stage1/wilson95_high": 0.8,
            "eval/stage1/os_respected_rate": 0.25,
            "eval/stage1/n_episodes": 8,
            "eval/stage1/n_invalid": 0,
            "eval/average/success_rate": 0.5,
            "eval/average/success_rate_std": 0.1,
            "eval/average/wilson95_low": 0.2,
            "eval/average/wilson95_high": 0.8,
        },
        cfg,
    )
    assert "| stage 1 | 50.00 +- 10.00 | 20.0-80.0 | 25.0 | 8 | 0 |" in markdown_table(rows, "x", 1)


def test_wilson_interval_matches_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(80, 80) == pytest.approx((80 / (80 + 1.959964**2), 1.0), abs=1e-6)
    lo, hi = wilson_interval(0, 0)
    assert np.isnan(lo) and np.isnan(hi)


def test_eval_config_bank_choices(tmp_path):
    from seqgrasp_env.bank import default_eval_bank_path

    assert EvalConfig().make_kwargs()["init_state_bank"] == str(default_eval_bank_path())
    assert "init_state_bank" not in EvalConfig(bank="training").make_kwargs()
    assert (
        EvalConfig(env_kwargs={"init_state_bank": "x.npz"}).make_kwargs()["init_state_bank"]
        == "x.npz"
    )
    with pytest.raises(ValueError, match="EvalConfig.bank"):
        EvalConfig(bank=str(tmp_path / "missing.npz"))


def test_smoke_evaluation_on_the_real_env(tmp_path):
    """CLI run on SeqGrasp-v0 with a randomly initialised policy (~2 s): the wiring, not skill."""
    import torch

    from modex_policies.core.checkpoint import save_policy
    from modex_policies.evaluation.cli import main
    from modex_policies.modex.config import get_profile
    from modex_policies.modex.policy import ModexPolicy
    from seqgrasp_env.data.episodes import synthetic_episodes

    torch.manual_seed(0)
    policy = ModexPolicy(get_profile("test").policy)
    policy.fit_normalizer(synthetic_episodes(n_episodes=2, length=4, n_points=8))
    save_policy(policy, tmp_path / "random.safetensors")
    assert (
        main(
            [
                "--checkpoint",
                str(tmp_path / "random.safetensors"),
                "--out",
                str(tmp_path / "eval"),
                "--seeds",
                "0",
                "--trials",
                "1",
                "--horizon",
                "4",
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    rows = (tmp_path / "eval" / "episodes.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 4
    summary = (tmp_path / "eval" / "summary.md").read_text()
    assert "| stage 3 |" in summary and "| average |" in summary
    assert main(["--checkpoint", str(tmp_path / "none.safetensors"), "--out", str(tmp_path)]) == 2
    # A development run: its own env seeds and a test-time Ta, both recorded.
    assert (
        main(
            [
                "--checkpoint",
                str(tmp_path / "random.safetensors"),
                "--out",
                str(tmp_path / "dev"),
                "--seeds",
                "0",
                "--trials",
                "1",
                "--horizon",
                "4",
                "--workers",
                "1",
                "--stages",
                "1",
                "--start-seed",
                "400000",
                "--n-action-steps",
                "2",
                "--bank",
                "training",
                "--no-progress",
            ]
        )
        == 0
    )
    prov = json.loads((tmp_path / "dev" / "provenance.json").read_text())
    assert prov["start_seed"] == 400_000 and prov["n_action_steps_override"] == 2
    assert prov["bank"] == "training"
    with (tmp_path / "dev" / "episodes.csv").open() as f:
        dev_seeds = [int(r["env_seed"]) for r in csv.DictReader(f)]
    assert dev_seeds and min(dev_seeds) >= 400_000
    assert "Test-time Ta = 2" in (tmp_path / "dev" / "summary.md").read_text()
    horizon = get_profile("test").policy.horizon
    assert (
        main(
            [
                "--checkpoint",
                str(tmp_path / "random.safetensors"),
                "--out",
                str(tmp_path / "x"),
                "--n-action-steps",
                str(horizon + 1),
            ]
        )
        == 2
    )


def test_feasible_protocol_draws_listed_histories_and_strict_refuses_invalid():
    from seqgrasp_env.protocol import FEASIBLE_STAGE2, FEASIBLE_STAGE3, feasible_histories

    cfg = EvalConfig(stages=(1, 2, 3), trials_per_os=20, seeds=(0, 1, 2), show_progress=False)
    specs = trial_specs(cfg)
    assert cfg.protocol == "feasible"
    assert all(s.history == "" for s in specs if s.stage == 1)
    for s in specs:
        if s.stage > 1:
            seq = tuple(s.history.split("->")) + (s.opposition,)
            assert seq in (FEASIBLE_STAGE2 if s.stage == 2 else FEASIBLE_STAGE3), seq
    # every listed history is drawn for its OS over the protocol's 60 trials per (stage, OS)
    for stage in (2, 3):
        for os_ in ("f1", "f2", "f3", "f4"):
            drawn = {s.history for s in specs if s.stage == stage and s.opposition == os_}
            assert drawn == {"->".join(h) for h in feasible_histories(stage, os_)}
    assert len(FEASIBLE_STAGE2) == 10 and len(FEASIBLE_STAGE3) == 10
    assert all(s.history == "" for s in trial_specs(EvalConfig(protocol="all")))
    assert trial_specs(cfg) == specs  # a pure function of the config
    strict = EvalConfig(
        stages=(3,), trials_per_os=1, seeds=(0,), workers=1, strict=True, show_progress=False
    )
    with pytest.raises(RuntimeError, match="could not run"):
        EvalRunner(strict, env_factory=make_fake_env).run(SignPolicy)
    with pytest.raises(ValueError, match="protocol"):
        EvalConfig(protocol="easy")


def test_the_env_starts_from_the_requested_history():
    env = gymnasium.make("SeqGrasp-v0", point_cloud=False)
    for stage, history, os_ in ((2, ["f3"], "f2"), (3, ["f2", "f1"], "f3")):
        _, info = env.reset(seed=1, options={"stage": stage, "opposition": os_, "history": history})
        assert info["history"] == history and info["opposition"] == os_
    with pytest.raises(ValueError, match="history"):
        env.reset(seed=1, options={"stage": 3, "opposition": "f3", "history": ["f2"]})
    with pytest.raises(ValueError, match="already in the grasp history"):
        env.reset(seed=1, options={"stage": 2, "opposition": "f3", "history": ["f3"]})
