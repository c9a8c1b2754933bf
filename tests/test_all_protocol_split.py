"""benchmarks/all_protocol_split.py: the feasibility of an `all` trial's command and its rates."""

import csv
import json

import gymnasium as gym

import seqgrasp_env  # noqa: F401
from benchmarks import all_protocol_split as aps
from seqgrasp_env.bank import default_eval_bank_path
from seqgrasp_env.data.manifest import sha256_file


def test_feasible_commands_are_the_protocols_sequences():
    assert aps.is_feasible_command(("f1",), "f2")
    assert not aps.is_feasible_command(("f3",), "f4")  # the ring twice
    assert not aps.is_feasible_command(("f4",), "f3")
    assert aps.is_feasible_command(("f2", "f1"), "f3")
    assert not aps.is_feasible_command(("f1", "f3"), "f2")  # index and middle busy
    assert not aps.is_feasible_command(("f1", "f2"), "f1")  # an OS twice


def test_rates_split_by_feasibility_and_skip_stage1():
    rows = [
        {
            "stage": "1",
            "env_seed": "1",
            "opposition": "f1",
            "success": "True",
            "os_respected": "True",
        },
        {
            "stage": "2",
            "env_seed": "2",
            "opposition": "f2",
            "success": "True",
            "os_respected": "False",
        },
        {
            "stage": "2",
            "env_seed": "3",
            "opposition": "f2",
            "success": "False",
            "os_respected": "False",
        },
        {
            "stage": "2",
            "env_seed": "4",
            "opposition": "f4",
            "success": "True",
            "os_respected": "True",
        },
    ]
    histories = {(2, 2, "f2"): ("f1",), (3, 2, "f2"): ("f1",), (4, 2, "f4"): ("f3",)}
    rates = aps.split_rates(rows, histories)
    assert rates == {(2, False): (1, 100.0, 100.0), (2, True): (2, 50.0, 0.0)}
    assert "50.0 / 0.0 (2)" in aps.split_table(["x"], [rates])
    # A row that records its start (every report since the column exists) needs no recompute;
    # a trial that could not run has no command to judge.
    recorded = [
        {
            **r,
            "valid": "True",
            "start_history": "->".join(
                histories[(int(r["env_seed"]), int(r["stage"]), r["opposition"])]
            ),
        }
        for r in rows[1:]
    ]
    recorded.append(
        {
            "stage": "3",
            "env_seed": "5",
            "opposition": "f4",
            "success": "False",
            "os_respected": "False",
            "valid": "False",
            "start_history": "",
        }
    )
    assert aps.split_rates(recorded) == {**rates, (3, None): (1, 0.0, 0.0)}


def test_recomputed_history_is_the_one_a_reused_env_draws():
    """The run reuses one env per stage across trials; the recomputation resets a fresh one.
    Both must draw the same start state for the same seed and options."""
    bank = str(default_eval_bank_path())
    trials = [(100_000 + 2_000 + k, 3, "f1") for k in range(3)] + [(101_100, 2, "f3")]
    got = aps.start_histories(trials, bank)
    env = gym.make("SeqGrasp-v0", stage=3, init_state_bank=bank)
    env.reset(seed=7, options={"stage": 3, "opposition": "f2"})  # a previous trial
    for seed, stage, os_ in trials[:3]:
        env.step(env.action_space.sample())
        _, info = env.reset(seed=seed, options={"stage": stage, "opposition": os_})
        assert tuple(info["history"]) == got[(seed, stage, os_)]
        assert os_ not in info["history"] and len(info["history"]) == 2
    env.close()
    assert len(got[(101_100, 2, "f3")]) == 1


def _report(folder, protocol, bank, start_history=None):
    folder.mkdir()
    (folder / "provenance.json").write_text(
        json.dumps({"protocol": protocol, "bank_path": bank, "bank_sha256": sha256_file(bank)})
    )
    row = {
        "stage": 2,
        "env_seed": 101_100,
        "opposition": "f3",
        "success": True,
        "os_respected": True,
    }
    if start_history is not None:
        row.update(valid=True, start_history=start_history)
    with (folder / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, list(row))
        w.writeheader()
        w.writerow(row)
    return str(folder)


def test_cli_refuses_a_feasible_run_and_writes_the_table(tmp_path, capsys):
    bank = str(default_eval_bank_path())
    feasible = _report(tmp_path / "f", "feasible", bank)
    assert aps.main([feasible]) == 2
    assert "'feasible' protocol" in capsys.readouterr().err
    assert aps.main([str(tmp_path / "missing")]) == 2
    out = tmp_path / "split.md"
    assert aps.main([_report(tmp_path / "a", "all", bank), "--out", str(out)]) == 0
    assert "(1)" in out.read_text()
    # A report with the start_history column is read as it is (no bank needed).
    recorded = _report(tmp_path / "b", "all", bank, start_history="f4")
    prov = json.loads((tmp_path / "b" / "provenance.json").read_text())
    (tmp_path / "b" / "provenance.json").write_text(json.dumps({**prov, "bank_path": "gone.npz"}))
    assert aps.main([recorded]) == 0
    assert "| b | - (0) | 100.0 / 100.0 (1) |" in capsys.readouterr().out  # f3 after f4: infeasible


def test_cli_refuses_a_report_of_another_bank(tmp_path, capsys):
    bank = str(default_eval_bank_path())
    folder = _report(tmp_path / "a", "all", bank)
    prov = json.loads((tmp_path / "a" / "provenance.json").read_text())
    prov["bank_sha256"] = "0" * 64
    (tmp_path / "a" / "provenance.json").write_text(json.dumps(prov))
    assert aps.main([folder]) == 2
    assert "not the one the runs used" in capsys.readouterr().err
