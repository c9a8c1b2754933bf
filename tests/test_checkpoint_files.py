"""Hostile and careless checkpoint files: each is refused by ``load_policy`` with a
``CheckpointError`` naming the file and the problem, cheaply, before any tensor is used.

The files are the shipped MoDex-BC (and PPO) checkpoints with their safetensors header or
tensors rewritten.
"""

from __future__ import annotations

import json
import pickle
import resource
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.modules.module as module_hooks
from safetensors.torch import load_file, save_file

from modex_policies.core.checkpoint import CheckpointError, checkpoint_metadata, load_policy
from modex_policies.core.checkpoint_checks import expected_tensors, scene_cameras

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "checkpoints" / "modex_bc_cpu.safetensors"
PPO = ROOT / "checkpoints" / "ppo_cpu.safetensors"


def split(path: Path) -> tuple[dict, bytes]:
    """(header object, tensor byte buffer) of a safetensors file."""
    data = path.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    return json.loads(data[8 : 8 + n]), data[8 + n :]


def write(path: Path, header, buffer: bytes) -> Path:
    """A safetensors-shaped file: ``header`` (an object, or raw bytes) then ``buffer``."""
    raw = header if isinstance(header, bytes) else json.dumps(header).encode()
    path.write_bytes(struct.pack("<Q", len(raw)) + raw + buffer)
    return path


def with_config(tmp_path: Path, **changes) -> Path:
    header, buffer = split(SHIPPED)
    config = json.loads(header["__metadata__"]["config"])
    header["__metadata__"]["config"] = json.dumps({**config, **changes})
    return write(tmp_path / "hostile.safetensors", header, buffer)


def with_tensor(tmp_path: Path, src: Path, name: str, edit) -> Path:
    """``src`` re-saved with ``edit(tensors[name])`` applied in place (metadata kept)."""
    tensors = load_file(src)
    edit(tensors[name])
    path = tmp_path / "edited.safetensors"
    save_file(tensors, path, metadata=checkpoint_metadata(src))
    return path


def first_float_entry(header: dict) -> str:
    return next(k for k, v in header.items() if k != "__metadata__" and v["dtype"] == "F32")


# ---- a config that does not describe the file's tensors ----------------------------------


@pytest.mark.parametrize("down_dims", [[2048, 4096], [200000] * 3])
def test_huge_config_is_refused_fast_and_without_memory(tmp_path, down_dims):
    """Before: [2048, 4096] built a 3.9 GB network for 15 s before the error; [200000] x 3 gave
    torch's raw allocation RuntimeError."""
    path = with_config(tmp_path, down_dims=down_dims)
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    start = time.perf_counter()
    with pytest.raises(CheckpointError, match=r"hostile\.safetensors does not match its config"):
        load_policy(path)
    assert time.perf_counter() - start < 2.0
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak_before) / 1024
    assert grown_mb < 300, f"the refused load raised the peak RSS by {grown_mb:.0f} MB"
    # the construction hooks are gone: later builds are not counted
    assert not module_hooks._global_parameter_registration_hooks
    assert not module_hooks._global_buffer_registration_hooks


def test_a_near_miss_config_names_the_tensors_that_differ(tmp_path):
    path = with_config(tmp_path, down_dims=[64, 256])
    with pytest.raises(CheckpointError, match=r"'unet\.[^']+' is \[\d+(, \d+)*\] in the file"):
        load_policy(path)


def test_a_dtype_other_than_the_network_s_is_refused(tmp_path):
    """Before: an I32 tensor where the network has F32 was silently cast and loaded."""
    header, buffer = split(SHIPPED)
    name = first_float_entry(header)
    header[name]["dtype"] = "I32"  # same size: the layout stays valid
    path = write(tmp_path / "int.safetensors", header, buffer)
    with pytest.raises(CheckpointError, match=rf"{name!r} is I32 in the file, F32 in it"):
        load_policy(path)


def test_a_missing_tensor_is_named(tmp_path):
    tensors = load_file(SHIPPED)
    name = sorted(tensors)[3]
    del tensors[name]
    path = tmp_path / "missing.safetensors"
    save_file(tensors, path, metadata=checkpoint_metadata(SHIPPED))
    with pytest.raises(CheckpointError, match=rf"the file lacks {name!r}"):
        load_policy(path)


def test_an_invalid_network_config_is_a_checkpoint_error(tmp_path):
    path = with_config(tmp_path, n_groups=7)  # the U-Net's GroupNorm cannot split 64 by 7
    with pytest.raises(CheckpointError, match="hostile.safetensors"):
        load_policy(path)


# ---- values no policy can act with --------------------------------------------------------


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_weights_are_refused_naming_the_tensor(tmp_path, value):
    """Before: loaded, and every trial counted as a failure with exit 0."""
    name = "unet.final.1.weight"
    path = with_tensor(tmp_path, SHIPPED, name, lambda t: t.view(-1)[5].fill_(value))
    with pytest.raises(CheckpointError, match=rf"edited\.safetensors: tensor {name!r} holds 1 NaN"):
        load_policy(path)


def test_non_finite_float16_weights_are_refused(tmp_path):
    src = ROOT / "checkpoints" / "modex_cpu.safetensors"
    name = "point_encoder.projection.0.weight"
    path = with_tensor(tmp_path, src, name, lambda t: t[0].fill_(float("inf")))
    with pytest.raises(CheckpointError, match=rf"{name}' holds 128 NaN/inf value\(s\) of 8192"):
        load_policy(path)


@pytest.mark.parametrize("name", ["action_normalizer.half_range", "qpos_normalizer.half_range"])
def test_a_zero_normaliser_scale_is_refused(tmp_path, name):
    path = with_tensor(tmp_path, SHIPPED, name, lambda t: t[2].fill_(0.0))
    with pytest.raises(CheckpointError, match=rf"normaliser scale {name!r} is zero or negative"):
        load_policy(path)


@pytest.mark.parametrize(
    "name, index, value, match",
    [
        ("qpos_var", 4, -1.0, r"qpos index \[4\]"),
        ("clip_obs", None, 0.0, "clip_obs must be > 0"),
    ],
)
def test_ppo_normalisation_buffers_are_checked(tmp_path, name, index, value, match):
    def edit(t):
        (t if index is None else t[index]).fill_(value)

    with pytest.raises(CheckpointError, match=match):
        load_policy(with_tensor(tmp_path, PPO, name, edit))
    tensors = load_file(PPO)
    tensors["qpos_var"].zero_()
    tensors["obs_epsilon"].zero_()  # sqrt(0 + 0): a zero scale
    save_file(tensors, tmp_path / "zero.safetensors", metadata=checkpoint_metadata(PPO))
    with pytest.raises(CheckpointError, match="sqrt.*zero or undefined"):
        load_policy(tmp_path / "zero.safetensors")


# ---- files of another kind ----------------------------------------------------------------


def test_an_evaluation_bank_passed_as_checkpoint_is_named(tmp_path):
    """Before: "a torch.save (zip) file"."""
    bank = ROOT / "seqgrasp_env" / "assets" / "eval_states.npz"
    with pytest.raises(CheckpointError, match=r"eval_states\.npz is a NumPy \.npz archive"):
        load_policy(bank)


@pytest.mark.parametrize(
    "content, looks",
    [
        (b"stage,seed,success\n1,0,1\n2,0,0\n", "a text file"),
        (pickle.dumps({"w": [1.0, 2.0]}, protocol=4), "a Python pickle"),
        (b"\x93NUMPY\x01\x00v\x00{'descr': '<f4'}" + bytes(64), "a NumPy .npy array"),
    ],
)
def test_foreign_files_say_what_they_look_like(tmp_path, content, looks):
    path = tmp_path / "policy.safetensors"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=rf"policy\.safetensors is {looks}"):
        load_policy(path)


def test_random_bytes_are_a_checkpoint_error(tmp_path):
    path = tmp_path / "noise.safetensors"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(CheckpointError, match="noise.safetensors"):
        load_policy(path)


# ---- malformed headers --------------------------------------------------------------------


def _meta_header(metadata) -> dict:
    header, _ = split(SHIPPED)
    header["__metadata__"] = metadata
    return header


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda h: {**h, "__metadata__": 5}, "__metadata__ is a int, not an object of strings"),
        (lambda h: {**h, "__metadata__": ["format"]}, "__metadata__ is a list"),
        (
            lambda h: {**h, "__metadata__": {**h["__metadata__"], "train_step": 16000}},
            "metadata value 'train_step' is a int",
        ),
        (
            lambda h: {**h, "__metadata__": {**h["__metadata__"], "config": {"horizon": 16}}},
            "metadata value 'config' is a dict",
        ),
        (lambda h: [h], "header is not a JSON object"),
        (lambda h: {**h, "unet.extra": 5}, "tensor 'unet.extra' is not an object with keys"),
    ],
)
def test_malformed_headers_are_checkpoint_errors(tmp_path, edit, match):
    """Before: ``__metadata__: 5`` raised AttributeError, a non-string value loaded."""
    header, buffer = split(SHIPPED)
    path = write(tmp_path / "bad.safetensors", edit(header), buffer)
    with pytest.raises(CheckpointError, match=match):
        load_policy(path)
    with pytest.raises(CheckpointError, match=match):
        checkpoint_metadata(path)


def test_header_length_and_json_errors(tmp_path):
    header, buffer = split(SHIPPED)
    raw = json.dumps(header).encode()
    path = tmp_path / "len.safetensors"
    path.write_bytes(struct.pack("<Q", len(raw) + 10**9) + raw + buffer)
    with pytest.raises(CheckpointError, match="header claims 10000"):
        load_policy(path)
    write(path, raw[:-3] + b"   ", buffer)  # cut JSON
    with pytest.raises(CheckpointError, match="unreadable header"):
        load_policy(path)
    write(path, b'{"a": 1, "a": 2}', b"")
    with pytest.raises(CheckpointError, match="key 'a' appears twice"):
        load_policy(path)


# ---- tensor offsets -----------------------------------------------------------------------


def _offsets_case(header: dict, case: str) -> dict:
    names = sorted(
        (k for k in header if k != "__metadata__"), key=lambda k: header[k]["data_offsets"]
    )
    a, b = header[names[0]], header[names[1]]
    if case == "string":
        a["data_offsets"] = "0,4"
    elif case == "one number":
        a["data_offsets"] = [0]
    elif case == "floats":
        a["data_offsets"] = [float(o) for o in a["data_offsets"]]
    elif case == "negative":
        a["data_offsets"] = [-4, a["data_offsets"][1]]
    elif case == "reversed":
        a["data_offsets"] = a["data_offsets"][::-1]
    elif case == "size":
        a["shape"] = [*a["shape"][:-1], a["shape"][-1] + 1]
    elif case == "overlap":
        b["data_offsets"] = [b["data_offsets"][0] - 4, b["data_offsets"][1] - 4]
    elif case == "beyond":
        last = header[names[-1]]
        last["data_offsets"] = [o + 64 for o in last["data_offsets"]]
    return header


@pytest.mark.parametrize(
    "case, match",
    [
        ("string", "data_offsets '0,4', not a \\[begin, end\\] pair"),
        ("one number", "data_offsets \\[0\\], not a \\[begin, end\\] pair"),
        ("floats", "not a \\[begin, end\\] pair of non-negative ints"),
        ("negative", "not a \\[begin, end\\] pair of non-negative ints"),
        ("reversed", "begin after end"),
        ("size", "bytes\\), but F32 of shape .* takes"),
        ("overlap", "overlaps"),
        ("beyond", "is truncated: its tensors need"),
    ],
)
def test_bad_data_offsets_are_checkpoint_errors(tmp_path, case, match):
    """Before: a string or short list raised TypeError / IndexError."""
    header, buffer = split(SHIPPED)
    path = write(tmp_path / "offsets.safetensors", _offsets_case(header, case), buffer)
    with pytest.raises(CheckpointError, match=match):
        load_policy(path)


def test_bytes_after_the_last_tensor_are_refused(tmp_path):
    header, buffer = split(SHIPPED)
    path = write(tmp_path / "tail.safetensors", header, buffer + b"\0" * 16)
    with pytest.raises(CheckpointError, match="16 bytes after its last tensor"):
        load_policy(path)


# ---- cameras ------------------------------------------------------------------------------


def test_an_unknown_camera_is_refused_at_load(tmp_path):
    """Before: loaded, and evaluate failed building the env with a traceback."""
    header, buffer = split(SHIPPED)
    header["__metadata__"]["point_cloud_cameras"] = "depth_front,depth_top"
    path = write(tmp_path / "cam.safetensors", header, buffer)
    with pytest.raises(
        CheckpointError,
        match=r"cam\.safetensors: .*camera\(s\) \['depth_top'\].*'depth_front', 'depth_side'",
    ):
        load_policy(path)


def test_scene_cameras_are_the_env_s():
    from seqgrasp_env.models.scene import SceneConfig

    assert scene_cameras() == tuple(c[0] for c in SceneConfig().cameras)


# ---- the shipped files still load, and are what the check expects ---------------------


@pytest.mark.parametrize(
    "path", sorted((ROOT / "checkpoints").glob("*.safetensors")), ids=lambda p: p.name
)
def test_every_shipped_checkpoint_passes_the_checks(path):
    from modex_policies.core.checkpoint import PARAMETER_DTYPES
    from modex_policies.core.safetensors_header import read_header

    policy = load_policy(path)
    stored = PARAMETER_DTYPES.get(checkpoint_metadata(path).get("parameter_dtype"))
    header = read_header(path)
    assert expected_tensors(policy, stored) == {
        k: (e.shape, e.dtype) for k, e in header.tensors.items()
    }
    assert all(
        torch.isfinite(t).all() for t in policy.state_dict().values() if t.is_floating_point()
    )


@pytest.mark.parametrize("method_config", ["modex", "seqdiffuser"])
def test_a_config_asking_for_a_huge_noise_schedule_is_refused(method_config):
    """The schedule is built step by step before any tensor is compared: K is bounded."""
    if method_config == "modex":
        from modex_policies.modex.config import ModexConfig as Config
    else:
        from baselines.seqdiffuser.config import SeqDiffuserConfig as Config
    with pytest.raises(ValueError, match="num_train_timesteps must be <= 10000"):
        Config(num_train_timesteps=10**8, num_inference_steps=10)


def test_a_deeply_nested_header_is_a_checkpoint_error(tmp_path):
    path = write(tmp_path / "deep.safetensors", b"[" * 200_000 + b"]" * 200_000, b"")
    with pytest.raises(CheckpointError):
        load_policy(path)


def test_a_huge_integer_in_the_config_is_a_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError):
        load_policy(with_config(tmp_path, step_embed_dim=10**30))
