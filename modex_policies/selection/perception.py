"""What object is this? Kind and size of a table-top object from its partial point cloud.

The selector (:mod:`modex_policies.selection.selector`) decides from what a camera sees, not from
the simulator: each candidate object is shown alone to the env's depth camera (a *survey*
cloud, the ``point_cloud`` observation of a stage-1 reset with that object, world frame, table
top at z = 0) and classified here.

Features (all from the cloud, metres unless noted):

| # | feature         | why                                                             |
|---|-----------------|-----------------------------------------------------------------|
| 0 | height          | top of the object above the table (sphere 2r, cylinder/box 2hz) |
| 1 | extent major    | std of the points along the major horizontal principal axis     |
| 2 | extent minor    | std along the minor horizontal axis                             |
| 3 | top fraction    | share of points within 4 mm of the top (flat tops are large)    |
| 4 | circle residual | mm, mean distance of mid-height points from their fitted circle |
|   |                 | (0 for a cylinder or a sphere, ~2 mm for a box)                 |
| 5 | sphere residual | mm, mean distance of all points from their fitted sphere (0 for |
|   |                 | a sphere, 3-5 mm otherwise)                                     |
| 6 | sphere radius   | radius of that fit                                              |

The classifier is k nearest neighbours on standardised features, fit on survey clouds of the
training catalogue drawn with seeds of its own range (:data:`SURVEY_FIT_SEED`, never an
evaluation seed); it returns the nearest catalogue object, so kind and size come with it.
On clean clouds of seeds outside the fit it named the exact object for 624 of 630 objects
(99.0 %, ``python -m benchmarks.selection``; the six misses took a box for ``cylinder_m``; the
test asserts >= 90 % exact and every kind right on one cloud per object); an object outside the
catalogue maps to the most similar one. Measured on clean clouds only: depth noise of a few mm
(the robustness profile) would blur features 4-5.

Shape glossary: M points, F = 7 features, N fitted clouds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from seqgrasp_env.objects import OBJECT_NAMES, get_object

#: First env seed of the survey clouds the estimator is fit on (training side: above the
#: evaluation (100000 ..), full-sequence (300000 ..) and selection (400000 ..) ranges, below
#: the expert collections (2**20 ..)).
SURVEY_FIT_SEED = 600_000
FEATURE_NAMES = (
    "height",
    "extent_major",
    "extent_minor",
    "top_fraction",
    "circle_residual_mm",
    "sphere_residual_mm",
    "sphere_radius",
)
#: Points within this distance of the highest point count as the object's top (m).
TOP_BAND = 0.004
MIN_POINTS = 8


def _fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kasa) least-squares circle: (centre (2,), radius)."""
    a = np.c_[2 * xy, np.ones(len(xy))]
    c, *_ = np.linalg.lstsq(a, (xy**2).sum(1), rcond=None)
    return c[:2], float(np.sqrt(max(c[2] + c[0] ** 2 + c[1] ** 2, 0.0)))


def _fit_sphere(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares sphere: (centre (3,), radius)."""
    a = np.c_[2 * p, np.ones(len(p))]
    c, *_ = np.linalg.lstsq(a, (p**2).sum(1), rcond=None)
    return c[:3], float(np.sqrt(max(c[3] + (c[:3] ** 2).sum(), 0.0)))


def cloud_features(points: np.ndarray) -> np.ndarray:
    """(M, 3) cloud of one object on the table (world frame, table top z = 0) -> (F,) features.

    The env's cloud repeats points when the camera saw fewer than M; duplicates are dropped so
    they do not weigh the fits.

    Raises:
        ValueError: wrong shape, non-finite points, or fewer than 8 distinct points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"a point cloud has shape (M, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("the point cloud holds NaN or inf")
    p = np.unique(p, axis=0)
    if len(p) < MIN_POINTS:
        raise ValueError(
            f"the point cloud has {len(p)} distinct points; at least {MIN_POINTS} "
            "are needed to tell an object's kind and size"
        )
    height = float(p[:, 2].max())
    xy = p[:, :2] - p[:, :2].mean(0)
    minor, major = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(xy.T)), 0.0))
    top = float((p[:, 2] > height - TOP_BAND).mean())
    band = p[(p[:, 2] > 0.3 * height) & (p[:, 2] < 0.7 * height)]
    circle_res = 0.0
    if len(band) >= MIN_POINTS:
        centre, r = _fit_circle(band[:, :2])
        circle_res = float(np.abs(np.linalg.norm(band[:, :2] - centre, axis=1) - r).mean())
    centre3, rs = _fit_sphere(p)
    sphere_res = float(np.abs(np.linalg.norm(p - centre3, axis=1) - rs).mean())
    return np.array([height, major, minor, top, 1e3 * circle_res, 1e3 * sphere_res, rs])


@dataclass(frozen=True)
class ObjectEstimate:
    """The estimator's answer for one cloud.

    Attributes:
        name: nearest catalogue object (its kind and size are the estimate).
        kind: ``"sphere"``, ``"cylinder"`` or ``"box"``.
        size: the catalogue object's MuJoCo size (m).
        distance: standardised feature distance to the nearest fitted cloud (small = confident).
    """

    name: str
    kind: str
    size: tuple[float, ...]
    distance: float


class ObjectEstimator:
    """k-NN over :func:`cloud_features` (module docstring).

    Args:
        features: (N, F) fitted features; labels: N catalogue names; k: neighbours voting.
    """

    def __init__(self, features: np.ndarray, labels: Sequence[str], k: int = 3):
        features = np.asarray(features, dtype=np.float64)
        if (
            features.ndim != 2
            or features.shape[1] != len(FEATURE_NAMES)
            or len(features) != len(labels)
        ):
            raise ValueError(
                f"features must be (N, {len(FEATURE_NAMES)}) with N labels, got "
                f"{features.shape} and {len(labels)} labels"
            )
        if not 1 <= k <= len(labels):
            raise ValueError(f"k must be in 1..{len(labels)}, got {k}")
        self.mean = features.mean(0)
        self.scale = features.std(0) + 1e-9
        self.z = (features - self.mean) / self.scale
        self.labels = list(labels)
        self.k = int(k)

    @classmethod
    def fit_from_env(
        cls,
        objects: Sequence[str] | None = None,
        clouds_per_object: int = 10,
        seed: int = SURVEY_FIT_SEED,
        k: int = 3,
    ) -> ObjectEstimator:
        """Fit on ``clouds_per_object`` survey clouds of each object (seeds ``seed ..``)."""

        names = list(objects or OBJECT_NAMES)
        surveyor = Surveyor()
        try:
            feats, labels = [], []
            for i, name in enumerate(names):
                for j in range(clouds_per_object):
                    feats.append(cloud_features(surveyor.cloud(name, seed + i * 1000 + j)))
                    labels.append(name)
        finally:
            surveyor.close()
        return cls(np.array(feats), labels, k)

    def estimate(self, points: np.ndarray) -> ObjectEstimate:

        z = (cloud_features(points) - self.mean) / self.scale
        d = np.linalg.norm(self.z - z, axis=1)
        nearest = np.argsort(d, kind="stable")[: self.k]
        votes: dict[str, float] = {}
        for i in nearest:  # vote, ties broken by the summed distance
            votes[self.labels[i]] = votes.get(self.labels[i], 0.0) + 1.0 - 1e-6 * d[i]
        name = max(votes, key=votes.get)
        spec = get_object(name)
        return ObjectEstimate(name, spec.kind, tuple(spec.size), float(d[nearest[0]]))


class Surveyor:
    """Shows one object at a time to the env's depth camera: the partial cloud of a stage-1
    reset with only that object on the table (the arm at its home pose), as a robot that looks
    at each object before it starts. Same cameras and cloud settings as SeqGrasp-v0."""

    def __init__(self, **env_kwargs):
        from seqgrasp_env.env import SeqGraspEnv

        self.env = SeqGraspEnv(**env_kwargs)

    def cloud(self, obj: str, seed: int) -> np.ndarray:
        obs, _ = self.env.reset(
            seed=int(seed), options={"stage": 1, "opposition": "f1", "object": obj}
        )
        return obs["point_cloud"].copy()

    def close(self) -> None:
        self.env.close()
