"""The trainer base's state format: what goes in comes back exactly, nothing in a file runs on
load, and a BC state of the earlier torch format still resumes bit-identically."""

import dataclasses
import math
import pickle

import numpy as np
import pytest
import torch

from modex_policies.core.checkpoint import save_train_state
from modex_policies.core.state_io import StateFormatError, load_state, save_state
from modex_policies.core.training import LEGACY_STATE_FILE, STATE_FILE, BCTrainer
from modex_policies.core.workspace import capture_rng_state
from modex_policies.modex.config import get_profile
from seqgrasp_env.data.episodes import synthetic_episodes

torch.set_num_threads(1)


def test_a_state_round_trips_exactly(tmp_path):
    shared = torch.arange(6.0)
    state = {
        "floats": [0.1, -0.0, math.inf, -math.inf, 1e-300, 2.0**-1074],
        "nan": math.nan,
        "ints": (1, -(2**62), 2**70),
        "nested": {"a": (1, [2, (3.5, "x")]), "none": None, "flag": True},
        "int_keys": {0: {"step": torch.tensor(3.0)}, 7: "seven"},
        "tagged_name": {"__tensor__": "not a reference"},
        "tensors": {"bf16": torch.randn(3).bfloat16(), "view": shared[2:4], "full": shared},
        "uint8": torch.get_rng_state(),
        "scalar0d": torch.tensor(5),
        "empty": torch.zeros(0, 3),
        "array": np.arange(5, dtype=np.float64) / 3,
        "np_scalar": np.float32(0.25),
        "rng": capture_rng_state(),
    }
    save_state(state, tmp_path / "s.safetensors")
    back = load_state(tmp_path / "s.safetensors")
    assert back["floats"] == state["floats"] and math.copysign(1, back["floats"][1]) == -1
    assert math.isnan(back["nan"])
    assert back["ints"] == state["ints"] and isinstance(back["ints"], tuple)
    assert back["nested"] == state["nested"]
    assert set(back["int_keys"]) == {0, 7} and back["int_keys"][0]["step"].item() == 3.0
    assert back["tagged_name"] == state["tagged_name"]
    for k, v in state["tensors"].items():
        assert back["tensors"][k].dtype == v.dtype and torch.equal(back["tensors"][k], v), k
    assert torch.equal(back["uint8"], state["uint8"]) and back["uint8"].dtype == torch.uint8
    assert back["scalar0d"].shape == () and back["empty"].shape == (0, 3)
    np.testing.assert_array_equal(back["array"], state["array"])
    assert back["np_scalar"] == np.float32(0.25) and back["np_scalar"].dtype == np.float32
    assert back["rng"]["python"] == state["rng"]["python"]


def test_an_object_that_is_not_data_is_refused_on_save(tmp_path):
    with pytest.raises(TypeError, match=r"state.bad"):
        save_state({"bad": object()}, tmp_path / "s.safetensors")
    assert not (tmp_path / "s.safetensors").exists()


class _Planted:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_pickle_or_a_truncated_file_is_refused_and_nothing_runs(tmp_path):
    marker = tmp_path / "pwned"
    planted = tmp_path / STATE_FILE
    planted.write_bytes(pickle.dumps({"x": _Planted(marker)}))
    with pytest.raises(StateFormatError, match="not a training state"):
        load_state(planted)
    torch.save({"x": 1}, planted)  # a torch zip under the new name
    with pytest.raises(StateFormatError):
        load_state(planted)
    save_state({"x": torch.ones(10)}, planted)
    planted.write_bytes(planted.read_bytes()[:-8])
    with pytest.raises(StateFormatError, match="corrupt"):
        load_state(planted)
    assert not marker.exists()
    with pytest.raises(FileNotFoundError):
        load_state(tmp_path / "none.safetensors")


def _tiny(steps):
    prof = get_profile("test")
    train = dataclasses.replace(
        prof.train, steps=steps, batch_size=8, lr=1e-3, warmup_steps=3, checkpoint_every=5
    )
    return prof.policy.replace(horizon=8, n_action_steps=4), train


def _as_legacy(state: dict) -> dict:
    """The torch-format state the BC trainer wrote before the trainer base (its key layout)."""
    attrs = state["attributes"]
    return {
        **state["extra"],
        "model": attrs["policy"],
        "ema": attrs.get("ema"),
        "optimizer": attrs["optimizer"],
        "scheduler": attrs["scheduler"],
        "rng": state["rng"],
    }


def test_a_bc_state_of_the_torch_format_resumes_bit_identically(tmp_path):
    episodes = synthetic_episodes(n_episodes=2, length=12, n_points=16)
    policy_cfg, train_cfg = _tiny(10)
    BCTrainer(policy_cfg, train_cfg, episodes, tmp_path / "straight", show_progress=False).run()
    old = tmp_path / "old"
    BCTrainer(policy_cfg, train_cfg, episodes, old, show_progress=False).run(stop_at=5)
    save_train_state(_as_legacy(load_state(old / STATE_FILE)), old / LEGACY_STATE_FILE)
    (old / STATE_FILE).unlink()
    # A fresh run over the old-format state is refused like any other run.
    with pytest.raises(FileExistsError, match="--resume"):
        BCTrainer(policy_cfg, train_cfg, episodes, old, show_progress=False)
    resumed = BCTrainer(policy_cfg, train_cfg, episodes, old, resume=True, show_progress=False)
    assert resumed.step == 5
    resumed.run()
    assert not (old / LEGACY_STATE_FILE).exists()  # replaced by the new format's state
    a = load_state(tmp_path / "straight" / STATE_FILE)["attributes"]
    b = load_state(old / STATE_FILE)["attributes"]
    for part in ("policy",):
        for k in a[part]:
            assert torch.equal(a[part][k], b[part][k]), k
    for k in a["ema"]["model"]:
        assert torch.equal(a["ema"]["model"][k], b["ema"]["model"][k]), k


def test_a_dppo_state_of_the_torch_format_resumes_bit_identically(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import save_tiny_modex_bc

    from modex_policies.modex.dppo import get_dppo_profile
    from modex_policies.modex.dppo_trainer import LEGACY_STATE_FILE as OLD
    from modex_policies.modex.dppo_trainer import STATE_FILE as NEW
    from modex_policies.modex.dppo_trainer import DPPOTrainer

    init = save_tiny_modex_bc(tmp_path / "bc.safetensors")
    cfg = get_dppo_profile("test").replace(iterations=2)

    def run(out, stop_at=None, resume=False):
        tr = DPPOTrainer(
            cfg, init, out, resume=resume, show_progress=False, env_kwargs={"point_cloud": False}
        )
        try:
            tr.run(stop_at=stop_at)
        finally:
            tr.close()
        return tr

    run(tmp_path / "straight")
    run(tmp_path / "old", stop_at=1)
    state = load_state(tmp_path / "old" / NEW)
    legacy = {"kind": "dppo", **state["extra"], **state["attributes"], "rng": state["rng"]}
    save_train_state(legacy, tmp_path / "old" / OLD)
    (tmp_path / "old" / NEW).unlink()
    assert run(tmp_path / "old", resume=True).iteration == 2
    a, b = load_state(tmp_path / "straight" / NEW), load_state(tmp_path / "old" / NEW)
    for name, v in a["extra"]["actor_trainable"].items():
        assert torch.equal(v, b["extra"]["actor_trainable"][name]), name
    for name, v in a["attributes"]["critic"].items():
        assert torch.equal(v, b["attributes"]["critic"][name]), name


def test_zero_dimensional_arrays_and_tensors_keep_their_shape(tmp_path):
    path = tmp_path / "s.safetensors"
    save_state({"a": np.array(3.5), "t": torch.tensor(2.0), "v": np.zeros(0)}, path)
    back = load_state(path)
    assert back["a"].shape == () and float(back["a"]) == 3.5
    assert back["t"].shape == () and back["v"].shape == (0,)


def test_a_deeply_nested_state_header_is_refused(tmp_path):
    import struct

    raw = b"[" * 200_000 + b"]" * 200_000  # json.loads raises RecursionError on it
    path = tmp_path / "deep.safetensors"
    path.write_bytes(struct.pack("<Q", len(raw)) + raw)
    with pytest.raises(StateFormatError, match="no JSON header"):
        load_state(path)
