"""Training states that cannot execute code on load: tensors in safetensors, the rest JSON.

A state is a nested structure of dicts, lists, tuples, tensors, numpy arrays and scalars, and
Python numbers, strings, bools and None (what ``state_dict()`` of a module, optimiser, LR
scheduler, EMA or normaliser returns, and the RNG states). :func:`save_state` stores every
tensor and array under a generated key in one ``.safetensors`` file and the structure, with
each tensor replaced by a reference to its key, as JSON in that file's ``__metadata__``;
:func:`load_state` parses the header as JSON and the tensors with safetensors, so reading a
state never unpickles anything. Floats go through ``repr`` (exact round trip, NaN and inf
included), tuples and dicts with non-string keys (an optimiser's parameter ids) are tagged so
they come back as they went in. Files are written atomically (temp file, fsync, rename).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from modex_policies.core.checkpoint import CheckpointError
from seqgrasp_env.npzio import atomic_write_bytes

STATE_FORMAT = "modex_state"
STATE_VERSION = "2"
_TENSOR, _ARRAY, _SCALAR, _TUPLE, _DICT = (
    "__tensor__",
    "__ndarray__",
    "__npscalar__",
    "__tuple__",
    "__dict__",
)
_TAGS = (_TENSOR, _ARRAY, _SCALAR, _TUPLE, _DICT)


class StateFormatError(CheckpointError):
    """A training-state file exists but is not a readable state of this format."""


def _encode(obj: Any, tensors: dict[str, torch.Tensor], where: str) -> Any:
    """``obj`` as JSON-able data, its tensors and arrays moved into ``tensors``."""
    if isinstance(obj, torch.Tensor):
        key = f"t{len(tensors)}"
        # a copy of its own: safetensors refuses tensors that share storage
        tensors[key] = obj.detach().cpu().clone().contiguous()
        return {_TENSOR: key}
    if isinstance(obj, np.ndarray):
        key = f"t{len(tensors)}"
        tensors[key] = torch.from_numpy(np.array(obj, order="C", copy=True))  # 0-d stays 0-d
        return {_ARRAY: key}
    if isinstance(obj, np.generic):
        return {_SCALAR: obj.dtype.str, "value": obj.item()}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, tuple):
        return {_TUPLE: [_encode(v, tensors, f"{where}[{i}]") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [_encode(v, tensors, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        if all(isinstance(k, str) and k not in _TAGS for k in obj):
            return {k: _encode(v, tensors, f"{where}.{k}") for k, v in obj.items()}
        return {
            _DICT: [
                [_encode(k, tensors, where), _encode(v, tensors, f"{where}[{k!r}]")]
                for k, v in obj.items()
            ]
        }
    raise TypeError(f"cannot store {where} ({type(obj).__name__}) in a training state")


def _decode(obj: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(obj, list):
        return [_decode(v, tensors) for v in obj]
    if not isinstance(obj, dict):
        return obj
    if _TENSOR in obj:
        return tensors[obj[_TENSOR]]
    if _ARRAY in obj:
        return tensors[obj[_ARRAY]].numpy()
    if _SCALAR in obj:
        return np.dtype(obj[_SCALAR]).type(obj["value"])
    if _TUPLE in obj:
        return tuple(_decode(v, tensors) for v in obj[_TUPLE])
    if _DICT in obj:
        return {_decode(k, tensors): _decode(v, tensors) for k, v in obj[_DICT]}
    return {k: _decode(v, tensors) for k, v in obj.items()}


def state_bytes(state: dict[str, Any]) -> bytes:
    """``state`` as the bytes of a state file."""
    from safetensors.torch import save

    tensors: dict[str, torch.Tensor] = {}
    skeleton = _encode(state, tensors, "state")
    meta = {"format": STATE_FORMAT, "version": STATE_VERSION, "state": json.dumps(skeleton)}
    return save(tensors, metadata=meta)


def save_state(state: dict[str, Any], path: str | os.PathLike) -> None:
    """Write ``state`` to ``path`` atomically (a kill leaves the old file or the new one)."""
    atomic_write_bytes(Path(path), state_bytes(state))


def _header(data: bytes, path: Path) -> dict[str, Any]:
    if len(data) < 8:
        raise StateFormatError(f"{path} is not a training state (truncated: {len(data)} bytes)")
    n = int.from_bytes(data[:8], "little")
    if n > len(data) - 8:
        raise StateFormatError(f"{path} is not a training state (truncated or foreign header)")
    try:
        header = json.loads(data[8 : 8 + n])
    except (ValueError, UnicodeDecodeError, RecursionError):  # deeply nested JSON too
        raise StateFormatError(f"{path} is not a training state (no JSON header)") from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != STATE_FORMAT:
        raise StateFormatError(f"{path} is not a {STATE_FORMAT} training state")
    if meta.get("version") != STATE_VERSION:
        raise StateFormatError(
            f"{path} has state version {meta.get('version')!r}; this code reads {STATE_VERSION}"
        )
    return meta


def load_state(path: str | os.PathLike) -> dict[str, Any]:
    """Read a state written by :func:`save_state`; nothing in the file is executed.

    Raises:
        FileNotFoundError: no file at ``path``.
        StateFormatError: the file is truncated, corrupt or of another kind.
    """
    from safetensors.torch import load

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"training state {path} does not exist")
    data = path.read_bytes()
    meta = _header(data, path)
    try:
        tensors = load(data)
        state = _decode(json.loads(meta["state"]), tensors)
    except Exception as e:  # safetensors' own error, bad JSON, a reference to no tensor
        raise StateFormatError(
            f"{path} is a corrupt training state ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(state, dict):
        raise StateFormatError(f"{path} does not hold a state dictionary")
    return state
