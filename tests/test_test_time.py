"""Test-time settings of a trained file (``EvalConfig.test_time``, ``--test-time``): only the
fields a policy class lists in ``TEST_TIME_FIELDS`` are set, with its config's own checks; they
reach every policy the runner builds and key the cache, so a labelled variant never reuses the
rows of its method's own column."""

import pytest
import torch

from baselines.bc_rnn.config import get_profile as bc_rnn_profile
from baselines.bc_rnn.policy import BCRNNPolicy
from baselines.seqdiffuser.config import get_profile as seqdiffuser_profile
from baselines.seqdiffuser.policy import SeqDiffuserPolicy
from modex_policies.evaluation.cache import cache_key, run_context
from modex_policies.evaluation.cli import EvaluateCommand, parse_test_time
from modex_policies.evaluation.protocol import EvalConfig
from modex_policies.evaluation.trial import apply_test_time, build_with_test_time


def _bc_rnn():
    torch.manual_seed(0)
    return BCRNNPolicy(bc_rnn_profile("test").policy)


def test_only_a_classes_test_time_fields_are_set_and_checked():
    policy = apply_test_time(_bc_rnn(), (("rollout", "window"),))
    assert policy.config.rollout == "window"
    assert apply_test_time(policy, ()) is policy
    with pytest.raises(ValueError, match=r"\['rnn_hidden'\].*sets only \['rollout'"):
        apply_test_time(_bc_rnn(), (("rnn_hidden", 8),))  # shapes the network
    with pytest.raises(ValueError, match="rollout must be one of"):
        apply_test_time(_bc_rnn(), (("rollout", "sliding"),))
    # a value of another type is refused: the string "False" would be truthy
    with pytest.raises(ValueError, match="'False' is not a bool"):
        apply_test_time(_bc_rnn(), (("low_noise_eval", "False"),))
    sd = SeqDiffuserPolicy(seqdiffuser_profile("test").policy)
    assert apply_test_time(sd, (("rank_candidates", False),)).config.rank_candidates is False
    built = build_with_test_time(_bc_rnn, (("rollout", "window"),))
    assert built.config.rollout == "window"


def test_test_time_keys_the_cache_only_when_set():
    base = EvalConfig(stages=(1,), trials_per_os=1, seeds=(0,))
    ctx = run_context(base)
    assert "test_time" not in ctx and "n_action_steps" not in ctx  # old keys unchanged
    variant = EvalConfig(
        stages=(1,), trials_per_os=1, seeds=(0,), test_time=(("rollout", "window"),)
    )
    assert run_context(variant)["test_time"] == [["rollout", "window"]]
    assert cache_key("bc-rnn", "x", ctx) != cache_key("bc-rnn", "x", run_context(variant))
    ta = EvalConfig(stages=(1,), trials_per_os=1, seeds=(0,), n_action_steps=8)
    assert cache_key("modex", "x", ctx) != cache_key("modex", "x", run_context(ta))
    with pytest.raises(ValueError, match="pairs"):
        EvalConfig(test_time=(("rollout",),))
    with pytest.raises(ValueError, match="lists rollout more than once"):
        EvalConfig(test_time=(("rollout", "window"), ("rollout", "reset")))
    two = (("rollout", "window"), ("low_noise_eval", False))
    a, b = EvalConfig(test_time=two), EvalConfig(test_time=two[::-1])
    assert run_context(a) == run_context(b)  # one key for one set of settings


def test_the_cli_reads_field_value_pairs(tmp_path):
    assert parse_test_time(["rank_candidates=False", "rollout=window", "n_candidates=4"]) == (
        ("rank_candidates", False),
        ("rollout", "window"),
        ("n_candidates", 4),
    )
    assert parse_test_time(["low_noise_eval=true"]) == (("low_noise_eval", True),)
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        parse_test_time(["rollout"])
    cmd = EvaluateCommand(out=tmp_path, checkpoint=None, test_time=("rollout=window",))
    assert cmd.eval_config().test_time == (("rollout", "window"),)
