"""benchmarks/studies/soak: the episode plan, one episode's counters, the verdict and the CLI."""

import json
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
from benchmarks.studies.soak.__main__ import main
from benchmarks.studies.soak.episode import run_episode
from benchmarks.studies.soak.plan import KINDS, episode_plan, from_ranges, to_ranges
from benchmarks.studies.soak.report import markdown
from benchmarks.studies.soak.state import add_counts, new_counts, verdict

CFG = {"pairs": [[1, "f1"], [1, "f4"], [2, "f3"]], "seed_base": 2_000_000}


def test_ranges_round_trip():
    idx = {0, 1, 2, 5, 7, 8, 20}
    assert to_ranges(idx) == [[0, 2], [5, 5], [7, 8], [20, 20]]
    assert from_ranges(to_ranges(idx)) == idx


def test_every_pair_meets_every_kind():
    plans = [episode_plan(i, CFG) for i in range(9)]
    assert [(p[0], p[1]) for p in plans[:3]] == [(1, "f1"), (1, "f4"), (2, "f3")]
    assert [p[2] for p in plans[::3]] == list(KINDS)
    assert {(p[0], p[1], p[2]) for p in plans} == {
        (s, o, k) for s, o in CFG["pairs"] for k in KINDS
    }
    assert [p[3] for p in plans] == list(range(2_000_000, 2_000_009))


@pytest.fixture(scope="module")
def env():
    e = gym.make("SeqGrasp-v0")
    yield e
    e.close()


def test_far_actions_are_clipped_in_range_actions_are_not(env):
    far = run_episode(env, 3, CFG)  # kind "far", stage 1 f1
    uniform = run_episode(env, 0, CFG)
    assert far["kind"] == "far" and uniform["kind"] == "uniform"
    for rec in (far, uniform):
        assert rec["status"] == "ok" and rec["steps"] == env.spec.max_episode_steps
        assert rec["nonfinite_obs"] == rec["nonfinite_reward"] == rec["nonfinite_info"] == 0
        assert rec["ncon_max"] > 0 and rec["object"]
    assert far["clipped_steps"] == far["steps"] and far["clipped"] > far["steps"]
    assert uniform["clipped"] == uniform["clipped_steps"] == 0
    assert run_episode(env, 3, CFG)["ncon_sum"] == far["ncon_sum"]  # fixed by its index


def _fake_env(reset_error=None, step_error=None):
    space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    def reset(seed, options):
        if reset_error:
            raise reset_error
        return np.zeros(3, np.float32), {}

    def step(a):
        raise step_error

    ep = SimpleNamespace(start_action=np.zeros(3))
    return SimpleNamespace(
        observation_space=space,
        action_space=space,
        reset=reset,
        step=step,
        unwrapped=SimpleNamespace(task=SimpleNamespace(ep=ep)),
    )


def test_a_refused_reset_is_not_a_crash_other_failures_are():
    msg = "the init-state bank has no stage-3 start state for f1"
    rec = run_episode(_fake_env(reset_error=ValueError(msg)), 0, CFG)
    assert rec["status"] == "refused" and msg in rec["tb"]
    rec = run_episode(_fake_env(reset_error=ValueError("bad options")), 0, CFG)
    assert rec["status"] == "reset_failure" and "bad options" in rec["tb"]
    rec = run_episode(_fake_env(step_error=RuntimeError("boom")), 0, CFG)
    assert rec["status"] == "step_crash" and "boom" in rec["tb"] and rec["steps"] == 0
    counts = new_counts()
    add_counts(counts, rec)
    assert counts["crashes"] == counts["step_crashes"] == 1 and counts["reset_refused"] == 0


def _state(memory, crashes=0):
    totals = new_counts() | {"crashes": crashes, "step_crashes": crashes}
    config = {"warmup": 2, "rss_max_mb": 50.0, "rss_max_frac": 0.2}
    return {"totals": totals, "memory": memory, "config": config}


def test_verdict_fails_on_crashes_and_on_memory_growth_after_warm_up():
    def reading(n, mb):
        return {"worker": "w0", "worker_episodes": n, "rss_mb": mb}

    flat = [reading(0, 50.0), reading(2, 80.0), reading(100, 81.0)]
    assert verdict(_state(flat))["ok"]  # growth before warm-up does not count
    v = verdict(_state(flat, crashes=1))
    assert not v["ok"] and "1 crashes" in v["reasons"][0]
    grows = [reading(0, 50.0), reading(2, 80.0), reading(100, 140.0)]
    v = verdict(_state(grows))
    assert not v["ok"] and "worker w0: RSS 80.0 -> 140.0 MB" in v["reasons"][0]
    assert v["memory"]["w0"]["growth_mb"] == 60.0 and v["memory"]["w0"]["ok"] is False


def test_cli_runs_resumes_refuses_and_prints_the_table(tmp_path, capsys):
    out = tmp_path / "soak"
    args = ["--workers", "1", "--warmup", "1", "--out", str(out)]
    assert main(["--episodes", "2", *args]) == 0
    state = json.loads((out / "summary.json").read_text())
    assert state["complete"] and state["totals"]["episodes"] == 2 and state["verdict"]["ok"]
    assert (out / "memory.csv").read_text().startswith("segment,worker,pid,tag,")
    assert main(["--episodes", "2", *args]) == 2  # a run is there: --resume or --overwrite
    assert main(["--resume", "--episodes", "1", *args]) == 2  # fewer than the saved run's
    assert main(["--resume", "--out", str(tmp_path / "none")]) == 2
    capsys.readouterr()
    assert main(["--table", "--out", str(out)]) == 0
    assert capsys.readouterr().out == markdown(state)
