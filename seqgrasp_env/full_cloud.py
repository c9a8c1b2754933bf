"""Privileged full object point clouds (for SeqDiffuser, which plans on complete object models).

Points are sampled uniformly (by area) from each object's true surface with
``trimesh.sample.sample_surface`` on the primitive's mesh (trimesh's icosphere, cylinder and box
builders, the same sizes as the MuJoCo geoms), in the geom frame, then moved to the world with
the geom's current pose. These clouds are never part of the policy observation: they come from
:meth:`seqgrasp_env.env.SeqGraspEnv.full_object_clouds`, or in ``info`` only for an env built with
``privileged_info=True``.

Shape glossary: n points per object; K held objects.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from seqgrasp_env.objects import ObjectSpec, get_object

#: Icosphere subdivisions of the sphere mesh (2562 vertices at 4: the faceting error is < 0.1 %
#: of the radius, and the samples are projected onto the exact sphere anyway).
ICOSPHERE_SUBDIVISIONS = 4
#: Facets around the cylinder mesh (points are projected onto the exact radius too).
CYLINDER_SECTIONS = 64


def object_mesh(spec: ObjectSpec):
    """The primitive's surface as a ``trimesh.Trimesh`` in the geom frame (MuJoCo's sizes:
    sphere (r,), cylinder (r, half-height) along z, box half-extents)."""
    import trimesh

    if spec.kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=ICOSPHERE_SUBDIVISIONS, radius=spec.size[0])
    if spec.kind == "cylinder":
        return trimesh.creation.cylinder(
            radius=spec.size[0], height=2 * spec.size[1], sections=CYLINDER_SECTIONS
        )
    if spec.kind == "box":
        return trimesh.creation.box(extents=2 * np.asarray(spec.size))
    if spec.kind == "mesh":  # held-out / user objects: their own (convex) mesh
        return trimesh.Trimesh(
            vertices=np.asarray(spec.mesh_vertices).reshape(-1, 3),
            faces=np.asarray(spec.mesh_faces).reshape(-1, 3),
            process=False,
        )
    raise ValueError(f"object {spec.name!r} has unknown kind {spec.kind!r}")


@lru_cache(maxsize=256)
def _surface_samples(spec: ObjectSpec, n: int, seed: int) -> np.ndarray:
    import trimesh

    pts, _ = trimesh.sample.sample_surface(object_mesh(spec), n, seed=seed)
    pts = np.asarray(pts, dtype=np.float64)
    if spec.kind == "sphere":  # onto the exact sphere, not its facets
        pts *= spec.size[0] / np.linalg.norm(pts, axis=1, keepdims=True)
    elif spec.kind == "cylinder":  # side points onto the exact radius
        r = np.linalg.norm(pts[:, :2], axis=1, keepdims=True)
        side = np.abs(pts[:, 2:]) < spec.size[1] - 1e-9
        pts[:, :2] = np.where(side, pts[:, :2] * spec.size[0] / np.maximum(r, 1e-12), pts[:, :2])
    pts.setflags(write=False)
    return pts


def surface_samples(obj: str | ObjectSpec, n: int = 1024, seed: int = 0) -> np.ndarray:
    """``n`` surface points of an object (a name or its spec) in its body frame (a primitive's
    geom frame), (n, 3) metres (deterministic for a seed; cached per spec, so two user meshes
    of one name but different scales never share samples)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    spec = obj if isinstance(obj, ObjectSpec) else get_object(obj)
    return _surface_samples(spec, int(n), int(seed)).copy()


def to_world(points: np.ndarray, pos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    """Geom-frame points (n, 3) -> world, given the geom's position (3,) and 3x3 rotation."""
    return points @ np.asarray(xmat).reshape(3, 3).T + np.asarray(pos)
