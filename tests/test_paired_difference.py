"""The paired success difference of the evaluator's statistics (Newcombe interval, McNemar)."""

import pytest

from modex_policies.evaluation.stats import paired_difference


def test_paired_interval():
    st = paired_difference(200, 0, 0, 38)
    assert st["discordant"] == 0 and st["diff"] == 0.0 and st["p_mcnemar"] == 1.0
    lo, hi = st["newcombe"]
    assert -0.02 < lo < 0 < hi < 0.02  # not degenerate without discordant pairs
    st = paired_difference(150, 1, 9, 60)
    assert st["diff"] == pytest.approx(8 / 220)
    assert st["newcombe"][0] > 0 and st["p_mcnemar"] < 0.05
