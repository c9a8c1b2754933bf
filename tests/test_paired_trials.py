"""benchmarks.paired_trials: trial-by-trial comparison of two evaluations."""

import csv

import pytest

from benchmarks import paired_trials as pt

COLUMNS = [*pt.TRIAL_KEY, "success", "os_respected", "steps"]


def write_episodes(path, outcomes):
    """One row per (stage, success, os_respected) in ``outcomes``; trial index = position."""
    path.mkdir()
    with (path / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        for i, (stage, success, os_ok) in enumerate(outcomes):
            w.writerow(
                {
                    "seed": 0,
                    "stage": stage,
                    "opposition": "f1",
                    "trial": i,
                    "env_seed": 100_000 + i,
                    "history": "" if stage == 1 else "f2",
                    "success": success,
                    "os_respected": os_ok,
                    "steps": 150,
                }
            )
    return path


def test_counts_discordant_trials_per_stage_and_pooled(tmp_path):
    a = write_episodes(
        tmp_path / "a",
        [(1, True, True), (1, True, True), (1, False, False), (2, False, True), (2, False, True)],
    )
    b = write_episodes(
        tmp_path / "b",
        [(1, True, True), (1, False, True), (1, True, True), (2, True, True), (2, True, False)],
    )
    stats = pt.compare(pt.read_outcomes(a), pt.read_outcomes(b))
    assert list(stats) == ["1", "2", "all"]
    assert (stats["1"]["only_a"], stats["1"]["only_b"]) == (1, 1) and stats["1"]["diff"] == 0
    assert (stats["2"]["only_a"], stats["2"]["only_b"]) == (0, 2)
    assert stats["2"]["rate_a"] == 0 and stats["2"]["rate_b"] == 100 and stats["2"]["os_b"] == 50
    assert stats["all"]["n"] == 5 and stats["all"]["diff"] == pytest.approx(2 / 5)
    assert stats["all"]["p_mcnemar"] == pytest.approx(0.625)  # 1 vs 3 discordant, exact
    md = pt.markdown(stats, "BC", "DPPO")
    assert "| 2 | 2 | 0.00 | 100.00 | 0 | 2 | +100.00" in md


def test_different_trials_and_bad_files_are_named(tmp_path, capsys):
    a = write_episodes(tmp_path / "a", [(1, True, True), (1, True, True)])
    b = write_episodes(tmp_path / "b", [(1, True, True)])
    with pytest.raises(ValueError, match="different trials"):
        pt.compare(pt.read_outcomes(a), pt.read_outcomes(b))
    assert pt.main([str(a), str(tmp_path / "nope")]) == 2
    assert "nope does not exist" in capsys.readouterr().err
    (tmp_path / "c.csv").write_text("seed,stage\n0,1\n")
    with pytest.raises(ValueError, match="missing columns opposition"):
        pt.read_outcomes(tmp_path / "c.csv")
