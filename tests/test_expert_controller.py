"""The expert succeeds alike under the Python OSC and the in-model OSC plugin.

Nine seeded trials of the study that chose the plugin (the Python-vs-plugin success table of
docs/methods/expert.md; script: ``git show 16a51ba:benchmarks/expert_success.py``, whose
``make_trials(seeds=1, per_pair=3)`` drew these seeds): stage 1 with every OS on two objects
and one stage-2 start from the bundled bank, each run on ``arm_actuation="motor"`` and on
``arm_actuation="osc_plugin"``. Same success under both, and the final hand-base positions
within 1 mm.
"""

import gymnasium as gym
import numpy as np
import pytest

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
from seqgrasp_env.bank import InitStateBank
from seqgrasp_env.expert import run_expert_episode
from seqgrasp_env.models.scene import SceneConfig

MODES = ("motor", "osc_plugin")
#: (id, stage, OS, object (stage 1), bank index (stage 2), seed).
TRIALS = [
    ("s1/f1/box_m/0", 1, "f1", "box_m", -1, 1895822296),
    ("s1/f2/box_m/0", 1, "f2", "box_m", -1, 1834068638),
    ("s1/f3/box_m/0", 1, "f3", "box_m", -1, 3776316141),
    ("s1/f4/box_m/0", 1, "f4", "box_m", -1, 2444586428),
    ("s1/f1/cylinder_m/0", 1, "f1", "cylinder_m", -1, 3100454717),
    ("s1/f2/cylinder_m/0", 1, "f2", "cylinder_m", -1, 1899533169),
    ("s1/f3/cylinder_m/0", 1, "f3", "cylinder_m", -1, 3779212015),
    ("s1/f4/cylinder_m/0", 1, "f4", "cylinder_m", -1, 2820015706),
    ("s2/f1->f3/b17", 2, "f3", None, 17, 200101876),  # f1 pinch held, f3 clamp of the target
]


def run_trial(envs: dict, trial: tuple, bank: InitStateBank) -> dict:
    """Run the expert for ``trial`` on each env of ``envs`` (mode -> env); one result row."""
    tid, stage, os_, obj, bank_index, seed = trial
    options = {"opposition": os_}
    if stage == 1:
        options["object"] = obj
    else:
        options["init_state"] = bank.states[bank_index]
    row, hand = {"id": tid}, {}
    for mode, env in envs.items():
        r = run_expert_episode(env, seed=seed, options=options)
        row[f"{mode}_success"] = int(r["success"])
        row[f"{mode}_dz"] = float(r["info"]["target_dz"])
        hand[mode] = env.unwrapped.physics.hand_pose()[0]
        row["object"] = obj or env.unwrapped.task.ep.objects[-1]
    row["hand_diff_mm"] = float(np.linalg.norm(hand[MODES[0]] - hand[MODES[1]]) * 1e3)
    return row


@pytest.fixture(scope="module")
def bank():
    return InitStateBank.load()


@pytest.fixture(scope="module")
def envs():
    e = {
        m: gym.make("SeqGrasp-v0", point_cloud=False, scene_config=SceneConfig(arm_actuation=m))
        for m in MODES
    }
    yield e
    for env in e.values():
        env.close()


@pytest.fixture(scope="module")
def rows(envs, bank):
    return [run_trial(envs, t, bank) for t in TRIALS]


def test_stage2_trial_starts_from_the_history_it_names(bank):
    s = bank.states[TRIALS[-1][4]]
    assert s.stage == 2 and list(s.history) == ["f1"]


def test_same_success_under_both_controllers(rows):
    for r in rows:
        assert r["motor_success"] == r["osc_plugin_success"], r
    assert all(r["motor_success"] for r in rows)  # these starts are easy: the test has teeth


def test_final_hand_positions_agree(rows):
    d = np.array([r["hand_diff_mm"] for r in rows])
    assert np.all(d < 1.0), dict(zip([r["id"] for r in rows], d, strict=True))


def test_outcome_independent_of_what_ran_before(envs, bank, rows):
    """Workers run trials in any order: a trial repeated after others gives the same result."""
    again = run_trial(envs, TRIALS[0], bank)
    for key in ("motor_success", "osc_plugin_success", "motor_dz", "osc_plugin_dz", "hand_diff_mm"):
        assert again[key] == rows[0][key], key
    assert again["object"] == rows[0]["object"]
