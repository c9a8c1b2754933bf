"""benchmarks.paired_runs: per-iteration paired differences of two DPPO logs."""

import csv
import math

import pytest

from benchmarks.paired_runs import compare_runs, main, read_log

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
    a = read_log(write_log(tmp_path / "a.csv", [(0.50, 2), (0.25, 1), (0.75, 3)]))
    b = read_log(write_log(tmp_path / "b.csv", [(0.75, 2), (0.25, 1), (1.00, 3)]))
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
    a = read_log(write_log(tmp_path / "a.csv", [(0.5, 2), (0.5, 2)]))
    b = read_log(write_log(tmp_path / "b.csv", [(0.5, 2), (0.5, 3)]))
    with pytest.raises(ValueError, match="iteration 1: the runs did not share their starts"):
        compare_runs(a, b)


def test_cli_names_a_missing_log(tmp_path, capsys):
    assert main([str(tmp_path / "nope.csv"), str(tmp_path / "nope2.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_file_that_is_not_a_dppo_log_is_refused(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("iteration,loss\n0,1.0\n")
    with pytest.raises(ValueError, match="not a DPPO log"):
        read_log(p)
