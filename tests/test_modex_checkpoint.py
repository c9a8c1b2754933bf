"""Policy checkpoints: round trip, and clear errors for missing, foreign, truncated files."""

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from modex_policies.core.checkpoint import (
    AS_NETWORK,
    CheckpointError,
    checkpoint_lineage,
    checkpoint_metadata,
    convert_policy,
    load_policy,
    load_train_state,
    save_policy,
    save_train_state,
)
from modex_policies.modex.config import get_profile
from modex_policies.modex.policy import ModexPolicy
from seqgrasp_env.data.episodes import StepWindows, synthetic_episodes
from seqgrasp_env.data.manifest import sha256_file

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained():
    episodes = synthetic_episodes(n_episodes=2, length=10, n_points=16)
    torch.manual_seed(0)
    policy = ModexPolicy(get_profile("test").policy.replace(use_history=False))
    policy.fit_normalizer(episodes)
    return policy.eval(), StepWindows(episodes, 2, 16).batch(np.arange(3))["obs"]


def test_round_trip_keeps_config_weights_and_normaliser(trained, tmp_path):
    policy, obs = trained
    path = tmp_path / "p.safetensors"
    save_policy(policy, path)
    loaded = load_policy(path)
    assert loaded.config == policy.config and not loaded.config.use_history
    for (k, a), (_, b) in zip(policy.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    np.testing.assert_array_equal(loaded.predict_chunk(obs, g()), policy.predict_chunk(obs, g()))
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temporary file


def test_an_execution_ta_set_after_training_changes_only_the_config_and_is_recorded(
    trained, tmp_path
):
    """convert_policy(n_action_steps=K): the loaded policy executes K actions per chunk, every
    weight and buffer is bit-identical (float16 file re-saved as float16 included), the metadata
    keeps the T_a it was trained with, and a T_a beyond the chunk is refused."""
    policy, obs = trained
    assert policy.config.n_action_steps != 16
    src, dst = tmp_path / "src.safetensors", tmp_path / "ta16.safetensors"
    save_policy(policy, src, parameter_dtype="float16", extra_metadata={"train_step": "7"})
    convert_policy(src, dst, "float16", n_action_steps=16)
    before, after = load_policy(src), load_policy(dst)
    assert after.config == before.config.replace(n_action_steps=16)
    assert after.n_action_steps == 16
    for k, v in after.state_dict().items():
        assert torch.equal(v, before.state_dict()[k]), k
    meta = checkpoint_metadata(dst)
    first = str(policy.config.n_action_steps)
    assert meta["n_action_steps_set_after_training"] == f"{first} -> 16"
    assert meta["train_step"] == "7" and meta["parameter_dtype"] == "float16"
    again = tmp_path / "ta12.safetensors"
    convert_policy(dst, again, "float16", n_action_steps=12)  # the first T_a is kept
    assert checkpoint_metadata(again)["n_action_steps_set_after_training"] == f"{first} -> 12"
    # each re-saved file can be traced to the files it came from (newest first)
    assert checkpoint_lineage(again) == [sha256_file(again), sha256_file(dst), sha256_file(src)]
    with pytest.raises(ValueError, match="must be <= horizon"):
        convert_policy(src, tmp_path / "bad.safetensors", None, n_action_steps=17)
    assert not (tmp_path / "bad.safetensors").exists()


def test_convert_keeps_the_source_storage_dtype_unless_told(trained, tmp_path):
    """convert_policy without a dtype keeps src's storage (a float16 file stays float16 and about
    as large, its weights bit-identical); AS_NETWORK widens it explicitly and says so."""
    policy, _ = trained
    half, kept, wide = (tmp_path / f"{n}.safetensors" for n in ("half", "kept", "wide"))
    save_policy(policy, half, parameter_dtype="float16")
    convert_policy(half, kept, n_action_steps=16)
    assert checkpoint_metadata(kept)["parameter_dtype"] == "float16"
    assert kept.stat().st_size < 1.05 * half.stat().st_size
    for k, v in load_policy(kept).state_dict().items():
        assert torch.equal(v, load_policy(half).state_dict()[k]), k
    convert_policy(half, wide, AS_NETWORK)
    assert "parameter_dtype" not in checkpoint_metadata(wide)
    assert wide.stat().st_size > 1.6 * half.stat().st_size


def test_float16_storage_rounds_parameters_only_and_loads_as_float32(trained, tmp_path):
    """convert_policy --parameter-dtype float16: the file is about half as large, its parameters
    load as float32 holding exactly the float16-rounded weights, the normaliser buffers are
    bit-identical, and the metadata says what was done while keeping the extra keys."""
    policy, obs = trained
    full, half = tmp_path / "full.safetensors", tmp_path / "half.safetensors"
    save_policy(policy, full, extra_metadata={"train_step": "7"})
    convert_policy(full, half, "float16")
    assert half.stat().st_size < 0.6 * full.stat().st_size
    meta = checkpoint_metadata(half)
    assert meta["parameter_dtype"] == "float16" and meta["train_step"] == "7"
    loaded = load_policy(half)
    params = dict(policy.named_parameters())
    n_rounded = 0
    for k, v in loaded.state_dict().items():
        ref = policy.state_dict()[k]
        assert v.dtype == ref.dtype, k
        if k in params:
            assert torch.equal(v, ref.half().float()), k
            n_rounded += int(not torch.equal(v, ref))
        else:
            assert torch.equal(v, ref), k  # buffers (normaliser) keep every bit
    assert n_rounded > 0  # the rounding really happened, the test would see a fp32 file
    chunk = loaded.predict_chunk(obs, torch.Generator().manual_seed(1))
    assert np.isfinite(chunk).all()
    with pytest.raises(ValueError, match="unknown parameter_dtype 'int8'"):
        save_policy(policy, tmp_path / "x.safetensors", parameter_dtype="int8")
    save_policy(policy, tmp_path / "y.safetensors", extra_metadata={"parameter_dtype": "float8"})
    with pytest.raises(CheckpointError, match="stores its parameters as 'float8'"):
        load_policy(tmp_path / "y.safetensors")


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.safetensors does not exist"):
        load_policy(tmp_path / "nope.safetensors")


def test_truncated_file_is_named(trained, tmp_path):
    path = tmp_path / "p.safetensors"
    save_policy(trained[0], path)
    data = path.read_bytes()
    for cut in (len(data) - 100, 40, 5):
        path.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match=r"p\.safetensors.*(truncated|too short)"):
            load_policy(path)


def test_foreign_files_are_rejected(trained, tmp_path):
    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, other, metadata={"format": "pt"})
    with pytest.raises(CheckpointError, match="not a SeqGrasp policy checkpoint"):
        load_policy(other)
    pt = tmp_path / "state.pt"
    torch.save({"a": torch.zeros(1)}, pt)
    with pytest.raises(CheckpointError, match="torch.save"):
        load_policy(pt)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!")
    with pytest.raises(CheckpointError, match="unreadable header"):
        load_policy(junk)


def test_train_state_errors(trained, tmp_path):
    path = tmp_path / "train_state.pt"
    save_train_state({"step": 3, "w": torch.ones(4)}, path)
    assert load_train_state(path)["step"] == 3
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="train_state.pt is not a readable training state"):
        load_train_state(path)
    torch.save({"step": 1}, path)
    with pytest.raises(CheckpointError, match="not a MoDex training state"):
        load_train_state(path)
    save_policy(trained[0], tmp_path / "p.safetensors")
    with pytest.raises(CheckpointError, match="p.safetensors is not a readable training state"):
        load_train_state(tmp_path / "p.safetensors")


def test_checkpoints_name_the_manifest_they_were_trained_under(trained, tmp_path):
    """save_policy records the manifest id in force; a conversion keeps the source's, and a file
    older than the key converts to 'not recorded', never to today's id."""
    from modex_policies.core.checkpoint import NOT_RECORDED, trained_on_manifest
    from seqgrasp_env.data.manifest import manifest_id

    policy, _ = trained
    new, old = tmp_path / "new.safetensors", tmp_path / "old.safetensors"
    save_policy(policy, new)
    assert trained_on_manifest(new) == manifest_id()
    save_policy(policy, old, extra_metadata={"trained_on_manifest": "a858a4d7166e"})
    convert_policy(old, tmp_path / "old16.safetensors", "float16")
    assert trained_on_manifest(tmp_path / "old16.safetensors") == "a858a4d7166e"
    # strip the key, as in the files written before it existed
    from safetensors.torch import load_file

    meta = checkpoint_metadata(new)
    del meta["trained_on_manifest"]
    save_file(load_file(new), tmp_path / "legacy.safetensors", metadata=meta)
    assert trained_on_manifest(tmp_path / "legacy.safetensors") == NOT_RECORDED
    convert_policy(tmp_path / "legacy.safetensors", tmp_path / "legacy16.safetensors", "float16")
    assert trained_on_manifest(tmp_path / "legacy16.safetensors") == NOT_RECORDED


def test_convert_command_line_offers_exactly_the_known_dtypes(capsys):
    import typing

    from modex_policies.core.checkpoint import AS_NETWORK, PARAMETER_DTYPES, ConvertCommand, main

    hint = typing.get_type_hints(ConvertCommand, include_extras=True)["parameter_dtype"]
    literal = next(a for a in typing.get_args(hint) if a is not type(None))
    assert set(typing.get_args(literal)) == {*PARAMETER_DTYPES, AS_NETWORK}
    with pytest.raises(SystemExit) as e:
        main(["x.safetensors", "x.safetensors"])
    assert e.value.code == 2 and "same file" in capsys.readouterr().err
