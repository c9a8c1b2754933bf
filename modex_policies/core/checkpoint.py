"""Policy checkpoints (safetensors) and resumable training states (torch, weights_only),
for every method of the zoo.

Policy checkpoint (``*.safetensors``): one file with every tensor of ``state_dict`` (networks
and normaliser buffers) and, in the safetensors metadata, ``format = "modex_policy"``,
``format_version``, ``method`` (the registry name, :mod:`modex_policies.core.registry`),
``policy_class``, ``config`` (the policy's config as JSON), ``trained_on_manifest`` (the manifest
id in force when it was saved by training; ``not recorded`` in files older than the key), and,
where the parameters were stored narrower than they compute (:func:`convert_policy`,
``--parameter-dtype float16``, to fit the shipped checkpoints in git), ``parameter_dtype``: the
file's parameters are then that dtype and load into the network's own (float32) parameters
exactly as rounded; buffers (normalisers) always keep their dtype. :func:`load_policy` picks the
class from the registry entry the metadata names, so it loads any registered method; files
written before ``method`` existed name only ``policy_class`` and load as the first method
registered for that class (``ModexPolicy`` -> MoDex-BC). Loading never executes code from the
file and imports only classes that a registered method declares; it reads the header with its
own checked reader (:mod:`modex_policies.core.safetensors_header`) and refuses a file whose
config's network does not have exactly its tensors before reading them, and weights no policy
can act with after (:mod:`modex_policies.core.checkpoint_checks`).

Training state (``train_state.pt``): a ``torch.save`` dict of tensors and plain Python values
(model, EMA, optimiser, LR scheduler, RNG states, step), read back with ``weights_only=True``.

Both are written atomically (temporary file in the same folder, fsync, ``os.replace``) so a
process killed mid-write leaves the previous file intact.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import torch
import tyro
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from modex_policies.core.checkpoint_checks import (
    CheckpointError,
    build_within_file,
    check_tensors_match,
    check_values,
    checkpoint_cameras,
)
from modex_policies.core.registry import Method, get_method, methods_for_class
from modex_policies.core.safetensors_header import Header, HeaderError, read_header
from modex_policies.core.shipped import checkpoint_path
from seqgrasp_env.data.episode_files import format_cameras
from seqgrasp_env.data.manifest import manifest_id, sha256_file
from seqgrasp_env.npzio import atomic_write_bytes

POLICY_FORMAT = "modex_policy"
POLICY_FORMAT_VERSION = "1"
TRAIN_STATE_FORMAT = "modex_train_state"
TRAIN_STATE_VERSION = 1


def _read_existing(path: Path, what: str) -> bytes:
    if not path.exists():
        raise FileNotFoundError(f"{what} {path} does not exist")
    if not path.is_file():
        raise CheckpointError(f"{what} {path} is not a file")
    return path.read_bytes()


# ---- policy checkpoints ---------------------------------------------------------------------


#: Storage dtypes :func:`save_policy` may narrow floating parameters to (the names of
#: ``--parameter-dtype``). float16, not bfloat16: its 11-bit mantissa rounds a weight by at
#: most 2**-11 of itself, bfloat16's 8 bits by 2**-8.
PARAMETER_DTYPES = {"float16": torch.float16}
#: Metadata key of the manifest id in force at training time, and its value in older files.
TRAINED_ON_KEY = "trained_on_manifest"
NOT_RECORDED = "not recorded"


def save_policy(
    policy: torch.nn.Module,
    path: str | os.PathLike,
    method: str | None = None,
    extra_metadata: dict[str, str] | None = None,
    parameter_dtype: str | None = None,
) -> None:
    """Save a checkpointable policy (config + weights + normaliser) of a registered method.

    Args:
        policy: an ``nn.Module`` with ``config.to_json()`` whose class a registered method names.
        method: registry name; default the first method registered for the policy's class.
        extra_metadata: more string metadata (e.g. ``train_step``).
        parameter_dtype: a key of :data:`PARAMETER_DTYPES` to store the floating parameters in
            (halves the file; a loaded policy computes in its own dtype with the rounded
            weights, so evaluate the file you ship); ``None`` stores them as they are.
    """
    spec = _method_for(type(policy).__name__, method, where=f"saving {type(policy).__name__}")
    tensors = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    metadata = {
        "format": POLICY_FORMAT,
        "format_version": POLICY_FORMAT_VERSION,
        "method": spec.name,
        "policy_class": type(policy).__name__,
        "config": policy.config.to_json(),
    }
    if parameter_dtype is not None:
        if parameter_dtype not in PARAMETER_DTYPES:
            raise ValueError(
                f"unknown parameter_dtype {parameter_dtype!r}; one of {sorted(PARAMETER_DTYPES)}"
            )
        for name, param in policy.named_parameters():
            if param.is_floating_point():
                tensors[name] = tensors[name].to(PARAMETER_DTYPES[parameter_dtype])
        metadata["parameter_dtype"] = parameter_dtype
    # the manifest (env defaults, data, banks) in force while the policy was trained: a result
    # of this file names it beside the manifest it was evaluated on
    metadata[TRAINED_ON_KEY] = manifest_id()
    metadata.update(extra_metadata or {})
    atomic_write_bytes(path, st_save(tensors, metadata=metadata))


#: Metadata key recording an execution T_a set after training (``"8 -> 16"``).
ACTION_STEPS_CHANGED_KEY = "n_action_steps_set_after_training"
#: Metadata key of a converted file: the sha256 of every file it was converted from, oldest
#: first, comma-separated, so a run that names its init by hash (DPPO's ``init_sha256``) can
#: still be traced to the re-saved file.
CONVERTED_FROM_KEY = "converted_from_sha256"


def checkpoint_lineage(path: str | os.PathLike) -> list[str]:
    """The sha256 of ``path`` and of every file it was converted from (newest first)."""
    path = checkpoint_path(path)
    own = sha256_file(path)
    earlier = checkpoint_metadata(path).get(CONVERTED_FROM_KEY, "")
    return [own] + [h for h in reversed(earlier.split(",")) if h]


#: ``convert_policy(parameter_dtype=...)``: store the parameters as the network computes them
#: (widening a narrowed file; the rounding it had stays in the weights).
AS_NETWORK = "as-network"


def convert_policy(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    parameter_dtype: str | None = None,
    n_action_steps: int | None = None,
) -> None:
    """Re-save the policy checkpoint ``src`` as ``dst`` with its parameters stored in
    ``parameter_dtype`` (method and extra metadata kept: iteration, init hash, ...).

    ``parameter_dtype``: a key of :data:`PARAMETER_DTYPES`, :data:`AS_NETWORK`, or ``None`` to
    keep ``src``'s storage dtype (so a float16 file re-saved for another T_a stays float16 and
    bit-identical in its weights, rather than silently doubling in size).

    ``n_action_steps``: a new execution T_a for a chunked policy (its config's
    ``n_action_steps``; weights unchanged), for a T_a selected after training; the change is
    recorded under :data:`ACTION_STEPS_CHANGED_KEY`.
    """
    src = checkpoint_path(src)
    meta = checkpoint_metadata(src)
    if parameter_dtype is None:
        parameter_dtype = meta.get("parameter_dtype")  # None: src stored them as computed
    elif parameter_dtype == AS_NETWORK:
        parameter_dtype = None
    policy = load_policy(src)
    own = {"format", "format_version", "method", "policy_class", "config", "parameter_dtype"}
    extra = {k: v for k, v in meta.items() if k not in own}
    extra.setdefault(TRAINED_ON_KEY, NOT_RECORDED)  # a file older than the key: not today's
    extra[CONVERTED_FROM_KEY] = ",".join(
        [h for h in extra.get(CONVERTED_FROM_KEY, "").split(",") if h] + [sha256_file(src)]
    )
    if n_action_steps is not None:
        old = getattr(policy.config, "n_action_steps", None)
        if old is None or not hasattr(policy, "set_action_steps"):
            raise CheckpointError(
                f"{src}: method {policy.method!r} does not execute action "
                "chunks; it has no n_action_steps to set"
            )
        # replace() re-validates (T_a <= T_p); the policy's own queue length follows
        policy.config = dataclasses.replace(policy.config, n_action_steps=int(n_action_steps))
        policy.set_action_steps(int(n_action_steps))
        history = extra.get(ACTION_STEPS_CHANGED_KEY)
        first = history.split(" -> ")[0] if history else str(old)
        extra[ACTION_STEPS_CHANGED_KEY] = f"{first} -> {int(n_action_steps)}"
    save_policy(
        policy, dst, method=policy.method, extra_metadata=extra, parameter_dtype=parameter_dtype
    )


def trained_on_manifest(path: str | os.PathLike) -> str:
    """The manifest id a policy checkpoint was trained under (:data:`NOT_RECORDED` for files
    written before the key existed)."""
    return checkpoint_metadata(path).get(TRAINED_ON_KEY, NOT_RECORDED)


def _method_for(class_name: str, method: str | None, where: str) -> Method:
    """The registry entry for a policy class (and an optional method name naming it)."""
    if method is not None:
        spec = get_method(method)
        if spec.class_name != class_name:
            raise CheckpointError(
                f"{where}: method {method!r} is implemented by {spec.class_name}, not {class_name}"
            )
        return spec
    candidates = methods_for_class(class_name)
    if not candidates:
        raise CheckpointError(
            f"{where}: no registered method is implemented by a class named "
            f"{class_name!r}; register it with "
            "modex_policies.core.registry.register_method"
        )
    return candidates[0]


def _policy_header(path: Path) -> Header:
    """The checked safetensors header of a policy checkpoint (format checked; tensors unread)."""
    if not path.exists():
        raise FileNotFoundError(f"policy checkpoint {path} does not exist")
    if not path.is_file():
        raise CheckpointError(f"policy checkpoint {path} is not a file")
    try:
        header = read_header(path)
    except HeaderError as e:
        if e.looks_like is None:
            raise CheckpointError(str(e)) from None
        hint = (
            "; a training state is read with modex_policies.core.checkpoint.load_train_state"
            if "torch.save" in e.looks_like
            else ""
        )
        raise CheckpointError(
            f"{path} is {e.looks_like}, not a policy checkpoint (.safetensors){hint}"
        ) from None
    _check_format(header.metadata, path)
    return header


def checkpoint_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The metadata of a policy checkpoint (format checked), without building the policy."""
    return _policy_header(checkpoint_path(path)).metadata


def checkpoint_facts(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint's metadata and its policy config in one dict (config values keep their JSON
    types), so a caller asking "is this file that run?" (`use_history`, `n_action_steps`,
    `reward_without`, ...) reads one place whichever of the two records the key. A DPPO
    fine-tune's own config (metadata ``dppo_config``) comes in as ``dppo.<field>`` (e.g.
    ``dppo.batch_size``): its ``ddim_eta`` and ``seed`` are the fine-tuning chain's and run's, not
    the policy's."""
    meta = checkpoint_metadata(path)
    dppo = json.loads(meta.get("dppo_config") or "{}")
    return {
        **meta,
        **json.loads(meta.get("config") or "{}"),
        **{f"dppo.{k}": v for k, v in dppo.items()},
    }


def _check_format(meta: dict[str, str], path: Path) -> None:
    if meta.get("format") != POLICY_FORMAT:
        raise CheckpointError(
            f"{path} is a safetensors file but not a SeqGrasp policy checkpoint "
            f"(metadata format = {meta.get('format')!r}, expected {POLICY_FORMAT!r})"
        )
    if meta.get("format_version") != POLICY_FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has policy checkpoint version {meta.get('format_version')!r}; "
            f"this code reads version {POLICY_FORMAT_VERSION!r}"
        )


def checkpoint_method(path: str | os.PathLike) -> Method:
    """The registered method a policy checkpoint belongs to."""
    path = checkpoint_path(path)
    meta = checkpoint_metadata(path)
    try:
        return _method_for(meta.get("policy_class", ""), meta.get("method"), where=str(path))
    except ValueError as e:  # unknown method name
        raise CheckpointError(f"{path}: {e}") from None


def load_policy(path: str | os.PathLike, map_location: str = "cpu", method: str | None = None):
    """Load a policy saved by :func:`save_policy`, of whichever registered method it holds.

    Everything that can be checked before reading the tensors is: the header (names, dtypes,
    shapes, offsets), the method, the config and its cameras, and that the config's network
    has exactly the file's tensors (its construction is stopped as soon as it allocates far
    more than the file holds); then the values: every floating tensor finite, every normaliser
    scale positive (and a class's own ``validate_state(tensors)``, if it has one).

    Args:
        path: the ``.safetensors`` file, or the name of a shipped checkpoint (``"modex"``,
            ``"modex-bc"``, ...: :mod:`modex_policies.core.shipped` says where it is looked up).
        map_location: torch device.
        method: if given, the registry name the checkpoint must belong to (a MoDex loader asked
            for a BC-RNN file fails clearly instead of building the wrong network).

    Raises:
        FileNotFoundError: no such file, or a shipped name found nowhere (the message lists the
            places searched and how to install the checkpoints).
        CheckpointError: not a policy checkpoint (the message says what the file looks like),
            another method than ``method``, truncated or corrupt, a config that does not fit
            the tensors, unknown cameras, NaN/inf weights or a zero normaliser scale (the
            message names the file and the problem).
    """
    path = checkpoint_path(path)
    header = _policy_header(path)
    meta = header.metadata
    spec = _checkpoint_spec(meta, path, method)
    cls = spec.load_class()
    try:
        config = cls.config_class.from_dict(json.loads(meta["config"]))
    except (KeyError, TypeError, ValueError, RecursionError, ArithmeticError) as e:
        raise CheckpointError(f"{path} has an invalid policy config in its metadata: {e}") from None
    cameras = checkpoint_cameras(meta, path)
    stored = meta.get("parameter_dtype")
    if stored is not None and stored not in PARAMETER_DTYPES:
        raise CheckpointError(
            f"{path} stores its parameters as {stored!r}, which this code does "
            f"not read (one of {sorted(PARAMETER_DTYPES)})"
        )
    policy = build_within_file(cls, config, header, path)
    check_tensors_match(policy, header, PARAMETER_DTYPES.get(stored), path)
    try:
        tensors = st_load(path.read_bytes())
    except Exception as e:  # safetensors raises its own error type for corrupt payloads
        raise CheckpointError(f"{path} has corrupt tensor data: {e}") from None
    check_values(policy, tensors, path)
    try:
        # load_state_dict copies into the network's parameters, so narrowed ones widen here.
        policy.load_state_dict(tensors, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not match its config's network: {e}") from None
    policy.method = spec.name
    policy.point_cloud_cameras = cameras
    return policy.to(map_location).eval()


def _checkpoint_spec(meta: dict[str, str], path: Path, method: str | None) -> Method:
    """The registered method of a checkpoint's metadata, which must be ``method`` if given."""
    try:
        spec = _method_for(meta.get("policy_class", ""), meta.get("method"), where=str(path))
    except ValueError as e:
        raise CheckpointError(f"{path}: {e}") from None
    if method is not None and get_method(method).name != spec.name:
        raise CheckpointError(
            f"{path} holds a {spec.title} policy ({spec.class_name}), "
            f"not a {get_method(method).title} one"
        )
    return spec


def cameras_metadata(cameras: tuple[str, ...] | None) -> dict[str, str]:
    """``save_policy`` metadata naming the policy's cloud cameras (none when unknown)."""

    return {} if cameras is None else {"point_cloud_cameras": format_cameras(cameras)}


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
            f"file): {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        ) from None
    if not isinstance(state, dict) or state.get("format") != TRAIN_STATE_FORMAT:
        fmt = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path} is not a MoDex training state (format = {fmt!r})")
    if state.get("version") != TRAIN_STATE_VERSION:
        raise CheckpointError(
            f"{path} has training-state version {state.get('version')!r}; "
            f"this code reads {TRAIN_STATE_VERSION}"
        )
    return state


@dataclass
class ConvertCommand:
    """Rewrite a policy file with its floating parameters stored in another dtype, or with a
    chunked policy's execution T_a set after training."""

    src: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="SRC")]
    """The policy .safetensors to read."""
    dst: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="DST")]
    """Where to write the converted file (not SRC: write it elsewhere, check it, then move it)."""
    parameter_dtype: Literal["float16", "as-network"] | None = None  # PARAMETER_DTYPES, AS_NETWORK
    """Store the floating parameters in this dtype, or as the network computes them; default:
    as SRC stores them."""
    n_action_steps: int | None = None
    """A chunked policy's execution T_a, set after training (recorded in the metadata)."""


def main(argv: list[str] | None = None) -> None:
    """``python -m modex_policies.core.checkpoint SRC DST --parameter-dtype float16``."""
    args = tyro.cli(ConvertCommand, args=argv, prog="python -m modex_policies.core.checkpoint")
    if args.src.resolve() == args.dst.resolve():
        print("error: SRC and DST are the same file; write DST elsewhere, check it, then move it",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(2)
    convert_policy(args.src, args.dst, args.parameter_dtype, args.n_action_steps)
    print(
        f"{args.dst}: {args.dst.stat().st_size / 1e6:.2f} MB "
        f"(from {args.src.stat().st_size / 1e6:.2f} MB)"
    )


if __name__ == "__main__":
    main()
