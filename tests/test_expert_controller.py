"""The expert succeeds alike under the Python OSC and the in-model OSC plugin (issue #8).

A few of the seeded trials of ``benchmarks/expert_success.py`` (same seeds, same code path):
stage 1 with every OS on two objects and one stage-2 start from the bundled bank, each run on
``arm_actuation="motor"`` and on ``arm_actuation="osc_plugin"``. Same success under both, and
the final hand-base positions within 1 mm. (The full table is in docs/expert_success.md.)
"""

import numpy as np
import pytest

from benchmarks import expert_success as bench
from seqgrasp_env.bank import InitStateBank
from seqgrasp_env.opposition import OPPOSITION_SPACES

STAGE1 = [f"s1/{os_}/{obj}/0" for obj in ("box_m", "cylinder_m") for os_ in OPPOSITION_SPACES]
STAGE2 = ["s2/f1->f3/b17"]  # f1 pinch held, f3 clamp of the target drawn by the seed


@pytest.fixture(scope="module")
def bank():
    return InitStateBank.load()


@pytest.fixture(scope="module")
def trials(bank):
    by_id = {t["id"]: t for t in bench.make_trials(seeds=1, per_pair=3, bank=bank)}
    return [by_id[i] for i in STAGE1 + STAGE2]


@pytest.fixture(scope="module")
def envs():
    e = {m: bench.make_env(m) for m in bench.MODES}
    yield e
    for env in e.values():
        env.close()


@pytest.fixture(scope="module")
def rows(envs, trials, bank):
    return [bench.run_trial(envs, t, bank) for t in trials]


def test_trial_seeds_fixed_and_outside_evaluation_range(trials):
    lo, hi = bench.EVAL_RANGE
    assert all(not lo <= t["seed"] <= hi for t in trials)
    again = {t["id"]: t["seed"] for t in bench.make_trials(seeds=2, per_pair=3)}
    assert all(again[t["id"]] == t["seed"] for t in trials)  # a trial's seed is its identity's


def test_same_success_under_both_controllers(rows):
    for r in rows:
        assert not r["refused"], r
        assert r["motor_success"] == r["osc_plugin_success"], r
    assert all(r["motor_success"] for r in rows)  # these starts are easy: the test has teeth


def test_final_hand_positions_agree(rows):
    d = np.array([r["hand_diff_mm"] for r in rows])
    assert np.all(d < 1.0), dict(zip([r["id"] for r in rows], d))


def test_outcome_independent_of_what_ran_before(envs, trials, bank, rows):
    """Workers run trials in any order: a trial repeated after others gives the same result."""
    again = bench.run_trial(envs, trials[0], bank)
    for key in (
        "motor_success",
        "osc_plugin_success",
        "motor_dz",
        "osc_plugin_dz",
        "hand_diff_mm",
        "object",
    ):
        assert again[key] == rows[0][key], key


def test_paired_interval():
    st = bench.paired_difference(200, 0, 0, 38)
    assert st["discordant"] == 0 and st["diff"] == 0.0 and st["p_mcnemar"] == 1.0
    lo, hi = st["newcombe"]
    assert -0.02 < lo < 0 < hi < 0.02  # not degenerate without discordant pairs
    st = bench.paired_difference(150, 1, 9, 60)
    assert st["diff"] == pytest.approx(8 / 220)
    assert st["newcombe"][0] > 0 and st["p_mcnemar"] < 0.05
