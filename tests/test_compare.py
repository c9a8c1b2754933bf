"""benchmarks.compare: trial-by-trial comparison of two evaluations (``trials``) and
per-iteration paired differences of two DPPO logs (``runs``)."""

import csv
import math

import pytest

from benchmarks.compare import trials as pt
from benchmarks.compare.cli import main
from benchmarks.compare.runs import compare_runs, read_dppo_log
from modex_policies.evaluation.results import TRIAL_KEY

COLUMNS = [*TRIAL_KEY, "success", "os_respected", "steps"]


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
    assert main(["trials", str(a), str(tmp_path / "nope")]) == 2
    assert "nope/episodes.csv does not exist" in capsys.readouterr().err
    (tmp_path / "c.csv").write_text("seed,stage\n0,1\n")
    with pytest.raises(ValueError, match="missing columns opposition"):
        pt.read_outcomes(tmp_path / "c.csv")


FIELDS = (
    "iteration",
    "episodes",
    "episodes_stage1",
    "episodes_stage2",
    "episodes_stage3",
    "success",
    "success_stage1",
    "success_stage2",
    "success_stage3",
    "os_respected",
)


def write_log(path, rows):
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        for it, (s1, n1) in enumerate(rows):
            w.writerow(
                {
                    "iteration": it,
                    "episodes": 4,
                    "episodes_stage1": n1,
                    "episodes_stage2": 4 - n1,
                    "episodes_stage3": 0,
                    "success": s1,
                    "success_stage1": s1,
                    "success_stage2": 0.5,
                    "success_stage3": 0.0,
                    "os_respected": s1,
                }
            )
    return path


def test_difference_is_the_mean_of_per_iteration_differences(tmp_path):
    a = read_dppo_log(write_log(tmp_path / "a.csv", [(0.50, 2), (0.25, 1), (0.75, 3)]))
    b = read_dppo_log(write_log(tmp_path / "b.csv", [(0.75, 2), (0.25, 1), (1.00, 3)]))
    res = compare_runs(a, b)
    d = [25.0, 0.0, 25.0]
    m = sum(d) / 3
    se = math.sqrt(sum((x - m) ** 2 for x in d) / 2 / 3)
    assert res["all"]["diff"] == pytest.approx(m)
    assert res["all"]["se"] == pytest.approx(se)
    assert res["all"]["b_pct"] == pytest.approx(100 * (0.75 + 0.25 + 1.0) / 3)
    assert res["stage 2"]["diff"] == pytest.approx(0.0)
    # --first drops the leading iterations (e.g. the critic warm-up)
    assert compare_runs(a, b, first=1)["all"]["diff"] == pytest.approx(12.5)


def test_iterations_with_other_starts_are_refused(tmp_path):
    a = read_dppo_log(write_log(tmp_path / "a.csv", [(0.5, 2), (0.5, 2)]))
    b = read_dppo_log(write_log(tmp_path / "b.csv", [(0.5, 2), (0.5, 3)]))
    with pytest.raises(ValueError, match="iteration 1: the runs did not share their starts"):
        compare_runs(a, b)


def test_cli_names_a_missing_log(tmp_path, capsys):
    assert main(["runs", str(tmp_path / "nope.csv"), str(tmp_path / "nope2.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cli_compares_two_logs_and_two_evaluations(tmp_path, capsys):
    a = write_log(tmp_path / "a.csv", [(0.50, 2), (0.25, 1)])
    b = write_log(tmp_path / "b.csv", [(0.75, 2), (0.25, 1)])
    assert main(["runs", str(a), str(b), "--names", "BC", "DPPO"]) == 0
    assert "| DPPO - BC (points, +- s.e.) | +12.50 +- 12.50 |" in capsys.readouterr().out
    ea = write_episodes(tmp_path / "ea", [(1, True, True), (1, False, True)])
    eb = write_episodes(tmp_path / "eb", [(1, True, True), (1, True, True)])
    out = tmp_path / "t.md"
    assert main(["trials", str(ea), str(eb), "--out", str(out)]) == 0
    assert "| all | 2 | 50.00 | 100.00 | 0 | 1 | +50.00" in out.read_text()
    assert out.read_text() == capsys.readouterr().out


def test_a_file_that_is_not_a_dppo_log_is_refused(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("iteration,loss\n0,1.0\n")
    with pytest.raises(ValueError, match="DPPO log .* lacks the column"):
        read_dppo_log(p)
