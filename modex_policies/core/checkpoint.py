"""Policy checkpoints (safetensors) and resumable training states (torch, weights_only).

Policy checkpoint (``*.safetensors``): one file with every tensor of ``state_dict`` (networks
and normaliser buffers) and, in the safetensors metadata, ``format = "modex_policy"``,
``format_version``, ``policy_class`` and ``config`` (the :class:`ModexConfig` as JSON). Loading
never executes code from the file.

Training state (``train_state.pt``): a ``torch.save`` dict of tensors and plain Python values
(model, EMA, optimiser, LR scheduler, RNG states, step), read back with ``weights_only=True``.

Both are written atomically (temporary file in the same folder, fsync, ``os.replace``) so a
process killed mid-write leaves the previous file intact.
"""

from __future__ import annotations

import json
import os
import struct
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from modex_policies.modex.config import ModexConfig

POLICY_FORMAT = "modex_policy"
POLICY_FORMAT_VERSION = "1"
TRAIN_STATE_FORMAT = "modex_train_state"
TRAIN_STATE_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file exists but cannot be used (wrong kind, corrupt, truncated)."""


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; checkpoints are shared read-only
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _read_existing(path: Path, what: str) -> bytes:
    if not path.exists():
        raise FileNotFoundError(f"{what} {path} does not exist")
    if not path.is_file():
        raise CheckpointError(f"{what} {path} is not a file")
    return path.read_bytes()


# ---- policy checkpoints ---------------------------------------------------------------------


def save_policy(policy: torch.nn.Module, path: str | os.PathLike,
                extra_metadata: dict[str, str] | None = None) -> None:
    """Save a :class:`~modex_policies.modex.ModexPolicy` (config + weights + normaliser)."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    metadata = {"format": POLICY_FORMAT, "format_version": POLICY_FORMAT_VERSION,
                "policy_class": type(policy).__name__, "config": policy.config.to_json()}
    metadata.update(extra_metadata or {})
    atomic_write_bytes(path, st_save(tensors, metadata=metadata))


def read_safetensors_metadata(data: bytes, path: Path) -> dict[str, str]:
    """Parse the safetensors header ourselves, to name precisely what is wrong with a file."""
    if data[:2] == b"PK" and zipfile.is_zipfile(path):
        raise CheckpointError(
            f"{path} is a torch.save (zip) file, not a policy checkpoint (.safetensors); a "
            "training state is read with modex_policies.core.checkpoint.load_train_state")
    if len(data) < 8:
        raise CheckpointError(f"{path} is {len(data)} bytes long: too short for a safetensors "
                              "header (truncated or not a checkpoint)")
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > len(data) - 8:
        raise CheckpointError(
            f"{path} is not a complete safetensors file: its header claims {header_len} bytes but "
            f"the file has {len(data) - 8} after the length field (truncated or not a checkpoint)")
    try:
        header = json.loads(data[8 : 8 + header_len])
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path} is not a safetensors file (unreadable header: {e})") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path} is not a safetensors file (header is not a JSON object)")
    end = max((v["data_offsets"][1] for k, v in header.items()
               if k != "__metadata__" and isinstance(v, dict) and "data_offsets" in v), default=0)
    if 8 + header_len + end > len(data):
        raise CheckpointError(
            f"{path} is truncated: its tensors need {8 + header_len + end} bytes, the file has "
            f"{len(data)}")
    return header.get("__metadata__") or {}


def load_policy(path: str | os.PathLike, map_location: str = "cpu"):
    """Load a policy saved by :func:`save_policy`.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: not a MoDex policy checkpoint, truncated or corrupt (message names the
            file and the problem).
    """
    from modex_policies.modex.policy import ModexPolicy

    path = Path(path)
    data = _read_existing(path, "policy checkpoint")
    meta = read_safetensors_metadata(data, path)
    if meta.get("format") != POLICY_FORMAT:
        raise CheckpointError(
            f"{path} is a safetensors file but not a MoDex policy checkpoint "
            f"(metadata format = {meta.get('format')!r}, expected {POLICY_FORMAT!r})")
    if meta.get("format_version") != POLICY_FORMAT_VERSION:
        raise CheckpointError(f"{path} has policy checkpoint version {meta.get('format_version')!r}; "
                              f"this code reads version {POLICY_FORMAT_VERSION!r}")
    if meta.get("policy_class") != ModexPolicy.__name__:
        raise CheckpointError(f"{path} holds a {meta.get('policy_class')!r}, not a ModexPolicy")
    try:
        config = ModexConfig.from_dict(json.loads(meta["config"]))
    except (KeyError, json.JSONDecodeError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path} has an invalid policy config in its metadata: {e}") from None
    try:
        tensors = st_load(data)
    except Exception as e:  # safetensors raises its own error type for corrupt payloads
        raise CheckpointError(f"{path} has corrupt tensor data: {e}") from None
    policy = ModexPolicy(config)
    try:
        policy.load_state_dict(tensors, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not match its config's network: {e}") from None
    return policy.to(map_location).eval()


# ---- training states ------------------------------------------------------------------------


def save_train_state(state: dict[str, Any], path: str | os.PathLike) -> None:
    """Save a resumable training state (plain dict of tensors / Python values)."""
    import io

    state = {"format": TRAIN_STATE_FORMAT, "version": TRAIN_STATE_VERSION, **state}
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_train_state(path: str | os.PathLike) -> dict[str, Any]:
    """Load a training state with ``torch.load(weights_only=True)`` and check its kind."""
    import io

    path = Path(path)
    data = _read_existing(path, "training state")
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, foreign pickle, disallowed globals
        raise CheckpointError(
            f"{path} is not a readable training state (truncated, corrupt or another kind of "
            f"file): {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    if not isinstance(state, dict) or state.get("format") != TRAIN_STATE_FORMAT:
        fmt = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path} is not a MoDex training state (format = {fmt!r})")
    if state.get("version") != TRAIN_STATE_VERSION:
        raise CheckpointError(f"{path} has training-state version {state.get('version')!r}; "
                              f"this code reads {TRAIN_STATE_VERSION}")
    return state
