"""Named trial splits: choices are made on development trials, the tables on evaluation trials,
and the two never share a start state's seed."""

import json

import pytest

from modex_policies.evaluation.cli import main
from modex_policies.evaluation.protocol import TRIAL_SPLITS, EvalConfig, split_of, trial_specs


def test_development_split_uses_the_training_bank_and_seeds_of_its_own():
    dev = EvalConfig(split="development", seeds=tuple(range(10)), show_progress=False)
    ev = EvalConfig(seeds=tuple(range(10)), show_progress=False)
    assert (dev.bank, dev.start_seed) == ("training", 200_000)
    assert (split_of(dev), split_of(ev)) == ("development", "evaluation")
    dev_seeds = {s.env_seed for s in trial_specs(dev)}
    ev_seeds = {s.env_seed for s in trial_specs(ev)}
    assert not dev_seeds & ev_seeds
    assert max(dev_seeds) < 300_000  # below the full-sequence seeds


def test_a_resolved_split_survives_replace():
    import dataclasses

    dev = EvalConfig(split="development")
    again = dataclasses.replace(dev, trials_per_os=3)
    assert (again.bank, again.start_seed, split_of(again)) == ("training", 200_000, "development")


def test_a_split_with_its_own_bank_or_start_seed_is_refused():
    with pytest.raises(ValueError, match="either the split or --bank / --start-seed"):
        EvalConfig(split="development", start_seed=123)
    with pytest.raises(ValueError, match="either the split or --bank / --start-seed"):
        EvalConfig(split="development", bank="evaluation", start_seed=5)
    with pytest.raises(ValueError, match="split must be one of"):
        EvalConfig(split="test")
    assert set(TRIAL_SPLITS) == {"evaluation", "development"}


def test_other_bank_or_seeds_are_named_custom():
    assert split_of(EvalConfig(start_seed=7)) == "custom"
    assert split_of(EvalConfig(bank="training")) == "custom"
    # evaluation seed 10 runs from env seed 200000: development seed 0's trials
    assert split_of(EvalConfig(seeds=(10,))) == "custom"
    with pytest.raises(ValueError, match="takes seeds 0..9"):
        EvalConfig(split="development", seeds=(10,))


def test_a_development_run_records_its_split(tmp_path):
    out = tmp_path / "dev"
    args = ["--method", "expert", "--split", "development", "--stages", "1", "--oppositions",
            "f1", "--seeds", "0", "--trials", "1", "--workers", "1", "--no-progress"]  # fmt: skip
    assert main([*args, "--out", str(out)]) == 0
    prov = json.loads((out / "provenance.json").read_text())
    assert (prov["split"], prov["bank"], prov["start_seed"]) == ("development", "training", 200_000)
    assert "200000" in (out / "episodes.csv").read_text()
