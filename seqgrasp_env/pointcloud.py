"""Partial object point clouds from simulated depth cameras, by ray casting.

``mujoco.mj_multiRay`` needs no OpenGL, so this runs on any CPU machine. The camera is a pinhole
of ``width x height`` pixels; a ray is cast only for pixels whose line of sight can meet an
object, i.e. inside the image of an object's bounding sphere. Rays outside those boxes cannot hit
an object, so the result equals that of casting every pixel and keeping object hits (a
segmented depth image), at a fraction of the cost. Hits on the robot occlude (when
``occlusion``), hits on anything but an object are dropped. The cloud is then down-sampled to
exactly ``n_points`` by seeded random sampling (with replacement only when too few points).

Shape glossary: M points per cloud, R rays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from seqgrasp_env.models.scene import OBJECT_GROUP, ROBOT_GROUP


@dataclass(frozen=True)
class PointCloudConfig:
    """Depth-camera settings.

    Attributes:
        n_points: M, points per observation (docs/design.md "Observation": 512; DP3 uses 512).
        cameras: names of the fixed cameras to fuse (the scene defines depth_front, depth_side).
        width, height: virtual sensor resolution in pixels.
        occlusion: robot geoms block rays (a real camera sees the hand in front of objects).
        noise_std: Gaussian noise added to every point (m); 0 = off.
        max_depth: rays longer than this are ignored (m).
    """

    n_points: int = 512
    cameras: tuple[str, ...] = ("depth_front", "depth_side")
    width: int = 240
    height: int = 180
    occlusion: bool = True
    noise_std: float = 0.0
    max_depth: float = 3.0

    def __post_init__(self) -> None:
        if self.n_points < 1:
            raise ValueError(f"PointCloudConfig.n_points must be >= 1, got {self.n_points}")
        if self.width < 8 or self.height < 8:
            raise ValueError(f"camera resolution too small: {self.width}x{self.height}")
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        if not self.cameras:
            raise ValueError("PointCloudConfig.cameras needs at least one camera")


class DepthCamera:
    """One fixed camera of the model, casting rays toward objects."""

    def __init__(
        self,
        model: mujoco.MjModel,
        name: str,
        width: int,
        height: int,
        occlusion: bool,
        max_depth: float,
    ):
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if self.cam_id < 0:
            raise ValueError(f"unknown camera {name!r}")
        self.width, self.height = width, height
        self.focal = 0.5 * height / np.tan(0.5 * np.deg2rad(model.cam_fovy[self.cam_id]))
        self.max_depth = max_depth
        groups = np.zeros(6, dtype=np.uint8)
        groups[OBJECT_GROUP] = 1
        if occlusion:
            groups[ROBOT_GROUP] = 1
        self.geomgroup = groups
        # Unit ray direction of every pixel centre in the camera frame (x right, y up, the
        # camera looks along -z), (H, W, 3): computed once, a step only rotates the ones cast.
        u = np.arange(width) + 0.5 - 0.5 * width
        v = 0.5 * height - (np.arange(height) + 0.5)
        dirs = np.stack(np.broadcast_arrays(u[None, :], v[:, None], -self.focal), axis=-1)
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        self._dirs_cam = dirs.reshape(-1, 3)  # (H * W, 3), row-major pixel order
        self._is_object = np.zeros(model.ngeom + 1, dtype=bool)  # geom id -> hit kept; -1: none
        self._geomid = np.empty(0, dtype=np.int32)
        self._dist = np.empty(0, dtype=np.float64)

    def roi_mask(self, centres: np.ndarray, radii: np.ndarray, pos, rot) -> np.ndarray:
        """(H, W) bool: pixels that may see one of the spheres (centres (K, 3), radii (K,))."""
        mask = np.zeros((self.height, self.width), dtype=bool)
        local = (centres - pos) @ rot  # camera frame, camera looks along -z
        w, h, f = self.width, self.height, self.focal
        for (x, y, z), r in zip(local.tolist(), np.asarray(radii, float).tolist()):
            depth = -z
            if depth <= r:  # behind or around the camera: skip (never happens in this scene)
                continue
            u, v = f * x / depth, f * y / depth
            rp = f * r / math.sqrt(depth * depth - r * r) + 1.0
            c0 = min(max(math.floor(u - rp + 0.5 * w), 0), w)
            c1 = min(max(math.ceil(u + rp + 0.5 * w), 0), w)
            r0 = min(max(math.floor(0.5 * h - v - rp), 0), h)
            r1 = min(max(math.ceil(0.5 * h - v + rp), 0), h)
            mask[r0:r1, c0:c1] = True
        return mask

    def rays(self, data, centres, radii) -> tuple[np.ndarray, np.ndarray]:
        """The rays to cast: camera position (3,) and unit directions (R, 3), world frame, of
        the pixels that may see one of the spheres (centres (K, 3), radii (K,))."""
        pos = data.cam_xpos[self.cam_id].copy()
        rot = data.cam_xmat[self.cam_id].reshape(3, 3)
        mask = self.roi_mask(centres, radii, pos, rot)
        return pos, self._dirs_cam.take(np.flatnonzero(mask), axis=0) @ rot.T

    def cast(self, model, data, centres, radii, object_geoms: np.ndarray, with_geoms: bool = False):
        """World points (R_hit, 3) where rays hit one of ``object_geoms`` (and, with
        ``with_geoms``, the (R_hit,) geom id each point lies on)."""
        pos, dirs = self.rays(data, centres, radii)
        n = dirs.shape[0]
        if n == 0:
            return (np.zeros((0, 3)), np.zeros(0, np.int32)) if with_geoms else np.zeros((0, 3))
        geomid, dist = self._buffers(n)
        mujoco.mj_multiRay(
            model,
            data,
            pos,
            dirs.reshape(-1),
            self.geomgroup,
            1,
            -1,
            geomid,
            dist,
            None,
            n,
            self.max_depth,
        )
        keep = self._is_object
        keep[object_geoms] = True
        hit = keep[geomid] & (dist >= 0)  # geomid -1 (no hit) reads the last entry: False
        keep[object_geoms] = False
        points = pos + dirs[hit] * dist[hit, None]
        return (points, geomid[hit].copy()) if with_geoms else points

    def _buffers(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Output buffers of ``mj_multiRay`` for n rays (views of buffers kept across calls)."""
        if self._geomid.size < n:
            self._geomid = np.empty(n, dtype=np.int32)
            self._dist = np.empty(n, dtype=np.float64)
        return self._geomid[:n], self._dist[:n]


class PointCloudSensor:
    """Fuses the configured cameras and returns exactly M object points."""

    def __init__(self, model: mujoco.MjModel, config: PointCloudConfig = PointCloudConfig()):
        self.config = config
        self.cameras = [
            DepthCamera(model, c, config.width, config.height, config.occlusion, config.max_depth)
            for c in config.cameras
        ]
        #: (M,) index into ``cameras`` of the camera that saw each point of the last observed
        #: cloud (-1 where the cloud is zero-filled): a perturbation that depends on the ray
        #: (depth noise, extrinsics) needs each point's own camera.
        self.last_point_cameras = np.full(config.n_points, -1, dtype=np.int64)
        self._hit_cameras = np.zeros(0, dtype=np.int64)

    def raw_points(
        self,
        model,
        data,
        object_geoms: np.ndarray,
        centres: np.ndarray,
        radii: np.ndarray,
        with_geoms: bool = False,
    ):
        """All object hits of all cameras, (R_hit, 3) (and, with ``with_geoms``, the (R_hit,)
        geom id of each)."""
        hits = [
            cam.cast(model, data, centres, radii, object_geoms, with_geoms) for cam in self.cameras
        ]
        self._hit_cameras = np.repeat(
            np.arange(len(hits)), [len(h[0] if with_geoms else h) for h in hits]
        )
        if not with_geoms:
            return np.concatenate(hits, axis=0)
        return (np.concatenate([q for q, _ in hits], axis=0), np.concatenate([g for _, g in hits]))

    def observe(
        self, model, data, object_geoms, centres, radii, rng: np.random.Generator, label_geoms=None
    ):
        """Returns ((M, 3) float32 cloud, number of raw hits). Zeros if nothing is visible.

        With ``label_geoms`` (geom ids, e.g. the target's) also an (M,) float32 mask, 1 for the
        points on those geoms (the clutter scene's ``target_mask``); the cloud and the draws
        from ``rng`` are the same as without it."""
        m = self.config.n_points
        geoms = np.asarray(object_geoms)
        if label_geoms is None:
            pts, hit_geoms = self.raw_points(model, data, geoms, centres, radii), None
        else:
            pts, hit_geoms = self.raw_points(model, data, geoms, centres, radii, with_geoms=True)
        n = pts.shape[0]
        if n == 0:
            cloud, mask, idx = np.zeros((m, 3), dtype=np.float32), np.zeros(m, np.float32), None
            self.last_point_cameras = np.full(m, -1, dtype=np.int64)
        else:
            if n >= m:
                idx = rng.choice(n, size=m, replace=False)
            else:
                idx = np.concatenate([np.arange(n), rng.integers(0, n, size=m - n)])
            cloud = pts[idx]
            self.last_point_cameras = self._hit_cameras[idx]
            if self.config.noise_std > 0:
                cloud = cloud + rng.normal(0.0, self.config.noise_std, size=cloud.shape)
            cloud = cloud.astype(np.float32)
        if label_geoms is None:
            return cloud, n
        if idx is not None:
            mask = np.isin(hit_geoms[idx], np.asarray(label_geoms)).astype(np.float32)
        return cloud, n, mask
