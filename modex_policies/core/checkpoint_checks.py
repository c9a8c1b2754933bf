"""What :func:`modex_policies.core.checkpoint.load_policy` checks of a policy checkpoint before
it reads the tensors (the config's network has exactly the header's tensors, and is not let
allocate far more than the file holds; the cameras exist) and after (every value usable).
"""

from __future__ import annotations

import functools
import math
import os
import threading
from pathlib import Path
from typing import Any

import torch
import torch.nn.modules.module as module_hooks

from modex_policies.core.normalizer import MinMaxNormalizer
from modex_policies.core.safetensors_header import Header
from seqgrasp_env.data.episode_files import parse_cameras
from seqgrasp_env.data.manifest import load_manifest


class CheckpointError(ValueError):
    """A checkpoint file exists but cannot be used (wrong kind, corrupt, truncated)."""


#: What a network may allocate while it is built for a checkpoint, beyond 8 bytes per element
#: of the file's tensors (the widest dtype: parameters stored narrower widen on load, and a
#: method may build modules it does not save, as PPO's value head).
BUILD_SLACK_BYTES = 64 * 2**20


class _OverBudget(Exception):
    """Raised inside a network's constructor to stop it (not an error type it might catch)."""


def build_within_file(cls: type, config: Any, header: Header, path: Path) -> torch.nn.Module:
    """``cls(config)``, stopped as soon as its parameters and buffers exceed what the file's
    tensors could fill: a config that asks for a far bigger network than its weights (hostile
    or mismatched) is refused before that memory is touched or initialised."""
    budget = 8 * sum(e.numel for e in header.tensors.values()) + BUILD_SLACK_BYTES
    owner, used = threading.get_ident(), 0

    def count(module, name, tensor):  # a global hook: count this thread's construction only
        nonlocal used
        if tensor is not None and threading.get_ident() == owner:
            used += tensor.numel() * tensor.element_size()
            if used > budget:
                raise _OverBudget(
                    f"a {type(module).__name__}.{name} of shape {tuple(tensor.shape)}"
                )

    hooks = [
        module_hooks.register_module_parameter_registration_hook(count),
        module_hooks.register_module_buffer_registration_hook(count),
    ]
    try:
        return cls(config)
    except _OverBudget as e:
        raise CheckpointError(
            f"{path} does not match its config's network: building it would allocate more "
            f"than {budget / 1e6:.0f} MB (stopped at {e}) for a file of "
            f"{header.file_size / 1e6:.1f} MB"
        ) from None
    except (RuntimeError, MemoryError, ValueError, TypeError, ArithmeticError) as e:
        first = str(e).splitlines()[0] if str(e) else ""
        raise CheckpointError(
            f"{path}: its config's network cannot be built: {type(e).__name__}: {first}"
        ) from None
    finally:
        for hook in hooks:
            hook.remove()


#: safetensors' dtype names of the torch dtypes a policy's tensors have.
SAFETENSORS_DTYPES = {
    torch.float64: "F64",
    torch.float32: "F32",
    torch.float16: "F16",
    torch.bfloat16: "BF16",
    torch.int64: "I64",
    torch.int32: "I32",
    torch.int16: "I16",
    torch.int8: "I8",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}


def expected_tensors(
    policy: torch.nn.Module, narrowed_to: torch.dtype | None = None
) -> dict[str, tuple[tuple[int, ...], str]]:
    """Name -> (shape, safetensors dtype) of every tensor ``save_policy`` writes for ``policy``
    (its floating parameters in ``narrowed_to`` when given, as ``parameter_dtype`` stores them)."""
    narrowed = (
        {n for n, p in policy.named_parameters() if p.is_floating_point()}
        if narrowed_to is not None
        else set()
    )
    out = {}
    for name, t in policy.state_dict().items():
        dtype = narrowed_to if name in narrowed else t.dtype
        out[name] = (tuple(t.shape), SAFETENSORS_DTYPES.get(dtype, str(dtype)))
    return out


def _listing(names: list[str], limit: int = 5) -> str:
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(repr(n) for n in names[:limit]) + more


def check_tensors_match(
    policy: torch.nn.Module, header: Header, narrowed_to: torch.dtype | None, path: Path
) -> None:
    """Every tensor of the header has the name, shape and dtype the config's network wants."""
    want, have = expected_tensors(policy, narrowed_to), header.tensors
    problems = []
    if missing := sorted(set(want) - set(have)):
        problems.append(f"the file lacks {_listing(missing)}")
    if unexpected := sorted(set(have) - set(want)):
        problems.append(f"the network has no {_listing(unexpected)}")
    for name in sorted(set(want) & set(have)):
        (shape, dtype), entry = want[name], have[name]
        if entry.shape != shape:
            problems.append(f"{name!r} is {list(entry.shape)} in the file, {list(shape)} in it")
        elif entry.dtype != dtype:
            problems.append(f"{name!r} is {entry.dtype} in the file, {dtype} in it")
    if problems:
        more = f"; and {len(problems) - 6} more" if len(problems) > 6 else ""
        raise CheckpointError(
            f"{path} does not match its config's network: {'; '.join(problems[:6])}{more}"
        )


def check_values(policy: torch.nn.Module, tensors: dict[str, torch.Tensor], path: Path) -> None:
    """Refuse weights a policy cannot act with: NaN/inf anywhere, a normaliser scale <= 0."""
    floats = [(name, t) for name, t in tensors.items() if t.is_floating_point()]
    # The sum of every value is non-finite if any value is, and 20x faster than isfinite;
    # only then look for the tensor (exactly: a sum can also overflow, of values ~1e38).
    wide = {torch.float64: torch.float64}
    total = sum(float(t.sum(dtype=wide.get(t.dtype, torch.float32))) for _, t in floats)
    if not math.isfinite(total):
        for name, t in floats:
            if not bool(torch.isfinite(t).all()):
                bad = int((~torch.isfinite(t)).sum())
                raise CheckpointError(
                    f"{path}: tensor {name!r} holds {bad} NaN/inf value(s) of {t.numel()}; "
                    "the policy's every output would be NaN"
                )
    for prefix, module in policy.named_modules():
        scale = tensors.get(f"{prefix}.half_range" if prefix else "half_range")
        if isinstance(module, MinMaxNormalizer) and scale is not None and not (scale > 0).all():
            at = torch.nonzero(scale <= 0).flatten().tolist()
            raise CheckpointError(
                f"{path}: normaliser scale {prefix + '.half_range'!r} is zero or negative at "
                f"index {_listing([str(i) for i in at])}; normalising would divide by it"
            )
    validate = getattr(type(policy), "validate_state", None)
    if validate is not None:
        try:
            validate(tensors)
        except ValueError as e:
            raise CheckpointError(f"{path}: {e}") from None


def checkpoint_cameras(meta: dict[str, str], path: str | os.PathLike | None = None):
    """The cameras of the point clouds the checkpoint's policy was trained on (its metadata
    ``point_cloud_cameras``, comma-joined); a checkpoint without the key predates it and was
    trained on the one-camera sensor of manifest ``a858a4d7166e``. Evaluating a policy on
    another sensor than its own is a distribution shift, so every evaluation env is built with
    these (:func:`modex_policies.core.sensor.sensor_kwargs`).

    Raises:
        CheckpointError: a camera the scene does not have (named, with the scene's cameras).
    """

    cameras = parse_cameras(meta.get("point_cloud_cameras"))
    known = scene_cameras()
    if unknown := [c for c in cameras if c not in known]:
        raise CheckpointError(
            f"{path or 'checkpoint'}: its policy was trained on point clouds of camera(s) "
            f"{unknown}, which the scene does not have (its cameras: {list(known)})"
        )
    return cameras


@functools.lru_cache(maxsize=1)
def scene_cameras() -> tuple[str, ...]:
    """The depth cameras of the env's scene, as frozen in the manifest (which the manifest test
    keeps equal to ``SceneConfig``'s defaults), so that a load does not import MuJoCo."""
    try:
        return tuple(str(c[0]) for c in load_manifest()["env"]["scene"]["cameras"])
    except (ValueError, KeyError, TypeError, IndexError):
        # no readable manifest: ask the scene itself (imports MuJoCo, heavy)
        from seqgrasp_env.models.scene import SceneConfig

        return tuple(c[0] for c in SceneConfig().cameras)
