"""benchmarks/expert_sequence.py: sequence parsing and the failure classification."""

import numpy as np
import pytest

from benchmarks.expert_sequence import failure_mode, parse_sequence, phase_of, start_states
from seqgrasp_env.expert.executor import ExecutorConfig


def test_sequences_are_parsed_and_checked():
    assert parse_sequence("f3->f2->f1") == (["f3", "f2"], "f1")
    assert parse_sequence(" f2 -> f4 ") == (["f2"], "f4")
    for bad, msg in (
        ("f3->f9", "unknown OS"),
        ("f1", "2-3 distinct"),
        ("f1->f1", "2-3 distinct"),
        ("f1->f2->f3->f4", "2-3 distinct"),
    ):
        with pytest.raises(ValueError, match=msg):
            parse_sequence(bad)


def test_phases_follow_the_executor_durations():
    cfg = ExecutorConfig()
    pre = cfg.pregrasp_steps + cfg.settle_steps
    assert phase_of(0, cfg) == "pregrasp" and phase_of(pre - 1, cfg) == "pregrasp"
    assert phase_of(pre, cfg) == "approach"
    close = pre + cfg.approach_steps + cfg.settle_steps
    assert phase_of(close - 1, cfg) == "approach" and phase_of(close, cfg) == "close"
    assert phase_of(cfg.total_steps - 1, cfg) == "lift"


def _infos(held, target, success=False):
    out = [
        {"held": np.array(h), "target_held": t, "is_success": False} for h, t in zip(held, target)
    ]
    out[-1]["is_success"] = success
    return out


def test_failures_are_sorted_by_what_was_lost_and_when():
    cfg = ExecutorConfig()
    n = cfg.total_steps
    ok = _infos([[True]] * n, [False] * 60 + [True] * (n - 60), success=True)
    assert failure_mode(ok, "", cfg) == "ok"
    assert failure_mode(ok, "no grasp", cfg) == "planner"
    drop = _infos([[True]] * 40 + [[False]] * (n - 40), [False] * n)
    assert failure_mode(drop, "", cfg) == "dropped earlier (approach)"
    two = _infos([[True, True]] * 80 + [[True, False]] * (n - 80), [True] * n)
    assert failure_mode(two, "", cfg) == "dropped earlier (lift)"
    lost = _infos([[True]] * n, [False] * 60 + [True] * 20 + [False] * (n - 80))
    assert failure_mode(lost, "", cfg) == "target lost"
    assert failure_mode(_infos([[True]] * n, [False] * n), "", cfg) == "target never held"


def test_starts_come_from_the_training_bank_with_that_history():
    pool = start_states(["f2", "f3"], None)
    assert pool and all(list(s.history) == ["f2", "f3"] for s in pool)
    with pytest.raises(ValueError, match="no start state"):
        start_states(["f4", "f3", "f2"], None)  # no stage-4 starts exist
