"""The evaluation bank: its own seed range, every feasible history, refusal when short."""

import numpy as np
import pytest

from seqgrasp_env.bank import InitStateBank, default_bank_path, default_eval_bank_path
from seqgrasp_env.data.bank_builder import (
    EVAL_BANK_SEED_BASE,
    MIN_PER_HISTORY,
    eval_bank_seed,
    from_sequences,
)
from seqgrasp_env.data.collect import job_seed
from seqgrasp_env.protocol import FEASIBLE_STAGE2, FEASIBLE_STAGE3


def test_eval_bank_seeds_never_meet_training_or_evaluation_seeds():
    bank_seeds = [eval_bank_seed(0, stage, i) for stage in (1, 2) for i in range(1, 500)]
    train_seeds = [job_seed(0, stage, i) for stage in (1, 2, 3) for i in range(1, 500)]
    assert min(bank_seeds) >= EVAL_BANK_SEED_BASE > max(train_seeds)
    assert min(bank_seeds) > 130_000  # the policy evaluation seeds start at 100000
    assert len(set(bank_seeds)) == len(bank_seeds)


def test_packaged_eval_bank_covers_every_feasible_history():
    bank = InitStateBank.load(default_eval_bank_path())
    for stage, table in ((2, FEASIBLE_STAGE2), (3, FEASIBLE_STAGE3)):
        for seq in table:
            hist = tuple(seq[:-1])
            n = sum(tuple(s.history) == hist for s in bank.for_stage(stage))
            assert n >= MIN_PER_HISTORY, (stage, hist, n)


def test_packaged_eval_bank_shares_no_state_with_the_training_bank():
    train = InitStateBank.load(default_bank_path())
    evalb = InitStateBank.load(default_eval_bank_path())

    def key(s):
        return np.round(np.concatenate([s.robot_qpos, np.ravel(s.object_qpos)]), 9).tobytes()

    assert not {key(s) for s in train.states} & {key(s) for s in evalb.states}


def test_builder_refuses_a_bank_below_the_floor():
    # one chain per history cannot give 10 states for every history
    with pytest.raises(RuntimeError, match="fewer than 10 evaluation start states"):
        from_sequences(per_history=5, trials=1, workers=1, progress=False)


def test_builder_is_deterministic_in_process():
    a = from_sequences(per_history=1, trials=1, workers=1, progress=False, min_per_history=0)
    b = from_sequences(per_history=1, trials=1, workers=1, progress=False, min_per_history=0)
    assert len(a) == len(b) >= 1
    for x, y in zip(a.states, b.states):
        assert x.history == y.history and np.array_equal(x.robot_qpos, y.robot_qpos)
