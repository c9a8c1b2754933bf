"""Training to a plateau on development trials: the stop rule, and a tiny run that evaluates,
stops, names its file and resumes after a kill."""

import json

import pytest

from benchmarks import plateau as pl


def rows(*rates, n=240):
    return [
        {"step": 2000 * (i + 1), "success": r, "stderr": pl.standard_error(r, n)}
        for i, r in enumerate(rates)
    ]


def test_a_gain_within_the_best_standard_error_is_a_miss():
    se = pl.standard_error(0.30, 240)
    assert 0.029 < se < 0.030  # "about 3 points at 240 trials"
    state = pl.plateau(rows(0.30, 0.30 + 0.9 * se, 0.31, 0.32), patience=3)
    assert (state["best_step"], state["misses"], state["stop"]) == (2000, 3, True)


def test_a_gain_beyond_it_is_a_new_best_and_resets_the_count():
    state = pl.plateau(rows(0.30, 0.31, 0.40, 0.41), patience=3)
    assert (state["best_step"], state["misses"], state["stop"]) == (6000, 1, False)


def test_an_empty_curve_does_not_stop():
    assert pl.plateau([], patience=3)["stop"] is False


def test_a_run_that_has_not_started_to_succeed_has_not_plateaued():
    assert pl.plateau(rows(0.0, 0.0, 0.0, 0.0), patience=3)["stop"] is False


def test_the_file_to_ship_is_the_highest_success_measured():
    # 0.50 -> 0.52 -> 0.53 -> 0.53 stays within the reference's standard error (it stops), but
    # the highest success is at step 6000, the earliest of the two equals.
    state = pl.plateau(rows(0.50, 0.52, 0.53, 0.53), patience=3)
    assert (state["stop"], state["best_step"], state["ship_step"]) == (True, 2000, 6000)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="--every"):
        pl.PlateauCommand(out="x", every=0)
    with pytest.raises(ValueError, match="--cap-hours"):
        pl.PlateauCommand(out="x", cap_hours=0)


ARGS = ["--method", "bc-rnn", "--profile", "test", "--synthetic", "--every", "10", "--patience",
        "1", "--max-steps", "30", "--trials", "1", "--stages", "1", "--workers", "1",
        "--horizon", "5", "--no-progress"]  # fmt: skip


def train_step_of(path):
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        return int(f.metadata()["train_step"])


def test_a_tiny_run_evaluates_stops_and_names_its_file(tmp_path):
    out = tmp_path / "run"
    assert pl.main([*ARGS, "--out", str(out)]) == 0
    result = json.loads((out / pl.RESULT_FILE).read_text())
    curve = [r["step"] for r in pl.read_rows(out / pl.CURVE_FILE)]
    # A 5-step episode never succeeds: no plateau, the step count ends the run.
    assert curve == ["10", "20", "30"]
    assert (result["stopped_by"], result["ship_step"], result["steps_trained"]) == (
        "max_steps", 10, 30
    )  # fmt: skip
    assert train_step_of(out / pl.BEST_FILE) == 10
    assert (out / pl.BEST_FILE).exists()
    assert (out / "dev" / "step_10" / "provenance.json").exists()
    prov = json.loads((out / "dev" / "step_10" / "provenance.json").read_text())
    assert prov["split"] == "development"
    # Run again with --resume: nothing left to do, the same decision.
    assert pl.main([*ARGS, "--out", str(out), "--resume"]) == 0
    assert json.loads((out / pl.RESULT_FILE).read_text()) == result
    assert pl.main([*ARGS, "--out", str(out)]) == 2  # a fresh run over it is refused


class Killed(Exception):
    pass


def test_a_kill_between_copying_the_file_and_logging_the_row_ships_the_right_file(
    tmp_path, monkeypatch
):
    rates = {10: 0.2, 20: 0.6, 30: 0.6}
    monkeypatch.setattr(
        pl, "evaluate_on_development",
        lambda cmd, step, train_s: {"step": step, "success": rates[step], "n": 240,
                                    "stderr": pl.standard_error(rates[step], 240),
                                    "stage1": "", "stage2": "", "stage3": "", "train_s": train_s},
    )  # fmt: skip
    real_append, calls = pl.append_row, []

    def append_then_die_at_20(path, fields, row):
        calls.append(row["step"])
        if row["step"] == 20 and calls.count(20) == 1:
            raise Killed  # the best file is already copied, the row not yet logged
        real_append(path, fields, row)

    monkeypatch.setattr(pl, "append_row", append_then_die_at_20)
    out = tmp_path / "run"
    with pytest.raises(Killed):
        pl.main([*ARGS, "--out", str(out)])
    assert pl.main([*ARGS, "--out", str(out), "--resume"]) == 0
    result = json.loads((out / pl.RESULT_FILE).read_text())
    assert result["ship_step"] == 20 and train_step_of(out / pl.BEST_FILE) == 20
    assert [r["step"] for r in pl.read_rows(out / pl.CURVE_FILE)] == ["10", "20", "30"]
