"""Each reward term alone, and the env's reward as their combination."""

import numpy as np
import pytest

from seqgrasp_env import rewards as R


def test_lift_score_is_normalised_and_clipped():
    assert R.lift_score(0.0) == 0.0
    assert R.lift_score(0.05) == pytest.approx(0.5)
    assert R.lift_score(0.2) == 1.0
    assert R.lift_score(-0.01) == 0.0


def test_reward_ina_mean_abs_drift():
    assert R.reward_ina([0.1, -0.2], [0.0, 0.0]) == pytest.approx(0.15)
    assert R.reward_ina([], []) == 0.0
    assert R.reward_ina([0.3, 0.3], [0.3, 0.3]) == 0.0


def test_reward_grasp_increases_with_reach_contact_and_lift():
    far = R.reward_grasp([0.3, 0.3], [False, False], 0.0)
    near = R.reward_grasp([0.01, 0.01], [False, False], 0.0)
    touch = R.reward_grasp([0.0, 0.0], [True, True], 0.0)
    lifted = R.reward_grasp([0.0, 0.0], [True, True], 1.0)
    assert far < near < touch < lifted
    assert lifted == pytest.approx(0.3 + 0.3 + 0.4)
    # lift without contact of an OS part earns nothing (e.g. the object was knocked up)
    assert R.reward_grasp([0.0, 0.0], [False, False], 1.0) == pytest.approx(0.3)


def test_reward_maintain_gated_by_contact_and_scaled_by_drift():
    held = np.array([True, True])
    assert R.reward_maintain(False, held, np.zeros(2)) == 0.0
    assert R.reward_maintain(True, np.zeros(0, bool), np.zeros(0)) == 0.0
    still = R.reward_maintain(True, held, np.zeros(2))
    moving = R.reward_maintain(True, held, np.array([0.0, 0.02]))
    dropped = R.reward_maintain(True, np.array([True, False]), np.zeros(2))
    assert still == pytest.approx(0.3)
    assert moving == pytest.approx(0.3 * np.exp(-1))
    assert dropped == pytest.approx(0.15)


def test_reward_avoid_penalties():
    assert R.reward_avoid(False, 0.05, False, False) == 0.0
    assert R.reward_avoid(True, 0.0, False, False) == pytest.approx(0.5 + 0.2)
    assert R.reward_avoid(False, 0.005, False, False) == pytest.approx(0.1)
    assert R.reward_avoid(False, 0.05, True, False) == pytest.approx(0.3)
    # an off-OS finger touching after the OS contact is established is not penalised
    assert R.reward_avoid(False, 0.05, True, True) == 0.0


def test_combine_branches_and_clip():
    cfg = R.RewardConfig()
    terms = {"succ": 5.0, "ina": 0.2, "grasp": 0.9, "maintain": 0.3, "avoid": 0.0}
    assert R.combine(terms, True, cfg) == pytest.approx(5.0 - 0.5 * 0.2)
    assert R.combine(terms, False, cfg) == pytest.approx(1.0)  # 1.2 clipped to r_max
    terms["avoid"] = 3.0
    assert R.combine(terms, False, cfg) == pytest.approx(-1.0)


def test_reward_config_switches_and_validation():
    cfg = R.RewardConfig.without("grasp", "maintain")
    assert not cfg.enabled("grasp") and not cfg.enabled("maintain") and cfg.enabled("avoid")
    with pytest.raises(ValueError, match="unknown reward term"):
        R.RewardConfig.without("speed")
    with pytest.raises(ValueError, match="r_min"):
        R.RewardConfig(r_min=2.0, r_max=1.0)
