"""The init-state bank: bundled file, sampling, atomic save/load and clear errors."""

import gymnasium as gym
import numpy as np
import pytest

from seqgrasp_env.bank import InitStateBank, default_bank_path


def test_bundled_bank_covers_stage2_and_stage3():
    bank = InitStateBank.load()
    assert len(bank.for_stage(2)) >= 4
    assert len(bank.for_stage(3)) >= 1
    # every OS can start stage 2 from some state of the bank
    for os_ in ("f1", "f2", "f3", "f4"):
        bank.sample(2, np.random.default_rng(0), exclude_os=os_)


@pytest.mark.parametrize("stage", [2, 3])
def test_make_stage_n_works_out_of_the_box(stage):
    env = gym.make("SeqGrasp-v0", stage=stage)
    obs, info = env.reset(seed=0)
    assert info["stage"] == stage and len(info["held_objects"]) == stage - 1
    assert info["opposition"] not in info["history"]
    assert info["held"].all(), "a bank state must start with every earlier object held"
    assert (obs["history"][: 4 * (stage - 1)] >= 0).all()


def test_save_load_round_trip(tmp_path):
    bank = InitStateBank.load()
    path = tmp_path / "bank.npz"
    bank.save(path)
    again = InitStateBank.load(path)
    assert len(again) == len(bank)
    for a, b in zip(bank.states, again.states):
        assert a.history == b.history and a.objects == b.objects
        np.testing.assert_array_equal(a.robot_qpos, b.robot_qpos)
        np.testing.assert_array_equal(a.object_qpos, b.object_qpos)
    assert not list(tmp_path.glob("*.tmp")), "no temporary file may be left behind"


def test_bad_bank_files_give_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        InitStateBank.load(tmp_path / "missing.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(default_bank_path().read_bytes()[:200])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        InitStateBank.load(truncated)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(ValueError, match="not an init-state bank"):
        InitStateBank.load(foreign)


def test_sampling_reports_what_is_missing():
    bank = InitStateBank([], source="empty")
    with pytest.raises(ValueError, match="no stage-2 state"):
        bank.sample(2, np.random.default_rng(0))


def test_runtime_bank_imports_no_builder_code():
    import subprocess
    import sys

    code = (
        "import sys, seqgrasp_env.bank; "
        "bad = [m for m in sys.modules if m.startswith(('seqgrasp_env.data', "
        "'seqgrasp_env.expert', 'seqgrasp_env.env'))]; assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_builder_requires_out_and_refuses_the_packaged_bank(tmp_path, capsys, monkeypatch):
    import os

    from seqgrasp_env.data import bank_builder

    with pytest.raises(SystemExit) as exit_:
        bank_builder.main(["--from-dataset", str(tmp_path)])
    assert exit_.value.code == 2 and "--out" in capsys.readouterr().err
    before = default_bank_path().read_bytes()
    monkeypatch.chdir(tmp_path)  # the same file by a relative path is refused too
    for out in (default_bank_path(), os.path.relpath(default_bank_path(), tmp_path)):
        with pytest.raises(SystemExit) as exit_:
            bank_builder.main(["--from-dataset", str(tmp_path), "--out", str(out)])
        err = capsys.readouterr().err
        assert exit_.value.code == 2
        assert "packaged init-state bank" in err and "--overwrite-packaged" in err
    assert default_bank_path().read_bytes() == before
    # with the flag it gets past the check (and fails on the empty dataset instead)
    with pytest.raises(ValueError, match="no successful stage-1/2 episodes"):
        bank_builder.main(
            [
                "--from-dataset",
                str(tmp_path),
                "--out",
                str(default_bank_path()),
                "--overwrite-packaged",
            ]
        )
    assert default_bank_path().read_bytes() == before
