"""The point-cloud sensor a policy was trained with, as env keyword arguments.

Shared by evaluation (the envs of a trial render a policy's clouds with its own cameras) and
fine-tuning (the rollout envs do the same), so it sits below both.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from seqgrasp_env.pointcloud import PointCloudConfig


def sensor_kwargs(cameras: tuple[str, ...] | None) -> dict[str, Any]:
    """Env keyword arguments that render a policy's point clouds with the cameras it was trained
    on (``policy.point_cloud_cameras``, set by ``load_policy``); ``None`` (no checkpoint, e.g.
    the expert) keeps the env's default sensor."""
    if cameras is None:
        return {}
    return {"point_cloud_config": PointCloudConfig(cameras=tuple(cameras))}


def checkpoint_sensor(checkpoint: str | Path | None) -> tuple[str, ...] | None:
    """The cloud cameras of a checkpoint file's policy, read from its header (``None`` without a
    checkpoint, or for a file that cannot be read: loading it reports that error)."""
    # Inside the function: the checkpoint module imports torch, which a sensor lookup of no
    # checkpoint (the expert) does not need.
    from modex_policies.core.checkpoint import (
        CheckpointError,
        checkpoint_cameras,
        checkpoint_metadata,
    )

    if checkpoint is None:
        return None
    try:
        return checkpoint_cameras(checkpoint_metadata(checkpoint))
    except (CheckpointError, OSError):
        return None
