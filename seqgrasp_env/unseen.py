"""Held-out objects the training catalogue does not have, and user meshes.

Built with trimesh as convex meshes (MuJoCo convexifies every collision mesh anyway, so a
convex shape collides exactly as drawn):

| name                  | shape                                         | graspable half-width |
|-----------------------|-----------------------------------------------|----------------------|
| unseen/capsule_m      | capsule, r 2.2 cm, 5 cm between the caps, lying along x | 2.2 cm |
| unseen/ellipsoid_m    | ellipsoid, semi-axes 3.0 / 2.4 / 2.0 cm, on the shortest | 2.4 cm |
| unseen/cone_m         | cone, base r 2.8 cm, 7 cm tall, base down     | 2.8 cm (base) |
| unseen/hexprism_m     | hexagonal prism, circumradius 2.6 cm, 6 cm tall | 2.25 cm |
| unseen/triprism_m     | triangular prism, circumradius 3.0 cm, 5 cm tall | 2.25 cm |

Sizes sit in the catalogue's range (half-widths 2-3 cm, docs/design.md "Feasibility study").
Each mesh is centred on its centre of mass, so the body frame is the COM, the resting height is
the distance from the COM to the lowest vertex and the inertia (trimesh's, of a solid of uniform
density) is about the body origin. Composite (multi-part) shapes are not included: a slot holds
one geom per object.

``mesh_object(path)`` turns a user STL/OBJ into an object: scaled by ``scale``, its convex hull
centred on its COM and expressed in its principal inertia axes (no rotation for a mesh that
is symmetric about its own axes), refused
with a clear error when it cannot fit the hand. Pass the returned spec (picklable) in
``extra_objects``, so worker processes build the very same object.

Use: ``gym.make("SeqGrasp-v0", extra_objects=UNSEEN_NAMES)``, then
``reset(options={"object": "unseen/cone_m"})``, or ``object_set=UNSEEN_NAMES`` to draw targets
among them. The default env (no ``extra_objects``) has exactly the training model.
"""

from __future__ import annotations

import itertools
from functools import lru_cache
from pathlib import Path

import numpy as np

from seqgrasp_env.object_spec import ObjectSpec
from seqgrasp_env.validation import check_real

PREFIX = "unseen/"
_ORANGE = (0.9, 0.6, 0.15, 1.0)
#: What the hand can close on (m): the catalogue spans half-widths 1.5-3 cm; the Allegro's
#: opposition spaces held 1.25-3.5 cm in the feasibility study.
MIN_HALF_WIDTH, MAX_HALF_WIDTH = 0.0125, 0.035
#: Tallest object that stands under the home hand pose with margin (m, full height).
MAX_HEIGHT = 0.12
#: Vertices of the spherical and curved meshes (enough that faceting is < 1 mm).
_ICO_SUBDIV, _SECTIONS = 3, 32


def _trimesh_shapes():
    # Imported here: trimesh is needed only for held-out and user meshes, not at import.
    import trimesh

    # Round-bottomed shapes lie on a side that is a stable rest: the capsule along x, the
    # ellipsoid on its shortest axis (upright, either would roll away).
    cap = trimesh.creation.capsule(height=0.05, radius=0.022, count=[_SECTIONS, _SECTIONS])
    cap.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    ell = trimesh.creation.icosphere(subdivisions=_ICO_SUBDIV, radius=1.0)
    ell.apply_scale([0.030, 0.024, 0.020])
    cone = trimesh.creation.cone(radius=0.028, height=0.07, sections=_SECTIONS)
    hexa = trimesh.creation.cylinder(radius=0.026, height=0.06, sections=6)
    tri = trimesh.creation.cylinder(radius=0.030, height=0.05, sections=3)
    return {
        "capsule_m": (cap, 0.08),
        "ellipsoid_m": (ell, 0.07),
        "cone_m": (cone, 0.07),
        "hexprism_m": (hexa, 0.09),
        "triprism_m": (tri, 0.07),
    }


def spec_from_mesh(name: str, mesh, mass: float, rgba=_ORANGE) -> ObjectSpec:
    """An :class:`ObjectSpec` of kind ``"mesh"``: the convex hull centred on its COM, with its
    horizontal half-widths and the COM height as ``size`` and trimesh's inertia (solid, uniform
    density)."""
    hull = mesh.convex_hull
    hull.apply_translation(-hull.center_mass)
    # The slot bodies keep a diagonal inertia in their own axes (MuJoCo compiles them as simple
    # bodies), so the mesh is re-expressed in its principal axes, the permutation and signs
    # chosen closest to the mesh's own axes: a symmetric mesh is not rotated at all.
    hull.apply_transform(_principal_rotation(np.asarray(hull.moment_inertia)))
    verts = np.asarray(hull.vertices, dtype=np.float64)
    half = (verts.max(axis=0) - verts.min(axis=0)) / 2  # horizontal half-widths (x, y)
    inertia = np.diag(np.asarray(hull.moment_inertia, dtype=np.float64)) * (mass / hull.mass)
    return ObjectSpec(
        name,
        "mesh",
        (float(half[0]), float(half[1]), float(-verts[:, 2].min())),
        float(mass),
        rgba=rgba,
        mesh_vertices=tuple(map(float, verts.reshape(-1))),
        mesh_faces=tuple(int(i) for i in np.asarray(hull.faces).reshape(-1)),
        mesh_inertia=tuple(map(float, inertia)),
    )


def _principal_rotation(inertia: np.ndarray) -> np.ndarray:
    """4x4 transform taking a mesh to its principal inertia axes, the proper rotation among the
    axis permutations and signs that is closest to the identity."""
    _, axes = np.linalg.eigh(inertia)
    best, best_trace = np.eye(3), -np.inf
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            r = axes[:, perm] * np.asarray(signs)
            if np.linalg.det(r) > 0 and np.trace(r) > best_trace:
                best, best_trace = r, np.trace(r)
    transform = np.eye(4)
    transform[:3, :3] = best.T  # new coordinates = R^T old
    return transform


@lru_cache(maxsize=1)
def unseen_catalogue() -> dict[str, ObjectSpec]:
    """The held-out set by name (built once per process)."""
    return {
        PREFIX + k: spec_from_mesh(PREFIX + k, mesh, mass)
        for k, (mesh, mass) in _trimesh_shapes().items()
    }


UNSEEN_NAMES: tuple[str, ...] = tuple(
    PREFIX + k for k in ("capsule_m", "ellipsoid_m", "cone_m", "hexprism_m", "triprism_m")
)


def check_fits_hand(spec: ObjectSpec) -> None:
    """Refuse an object the hand cannot hold, naming the size that is out of range."""
    half_width = spec.half_width
    if spec.kind == "mesh":  # COM to the lowest vertex, plus COM to the highest
        height = spec.size[2] + float(np.asarray(spec.mesh_vertices).reshape(-1, 3)[:, 2].max())
    else:
        height = 2 * spec.half_height
    if not MIN_HALF_WIDTH <= half_width <= MAX_HALF_WIDTH:
        raise ValueError(
            f"object {spec.name!r} has a graspable half-width of {100 * half_width:.1f} cm; the "
            f"hand holds {100 * MIN_HALF_WIDTH:.2f}-{100 * MAX_HALF_WIDTH:.1f} cm (rescale it)"
        )
    if height > MAX_HEIGHT:
        raise ValueError(
            f"object {spec.name!r} is {100 * height:.1f} cm tall; at most "
            f"{100 * MAX_HEIGHT:.0f} cm fits under the hand (rescale it)"
        )


def mesh_object(
    path: str | Path, scale: float = 1.0, mass: float = 0.08, name: str | None = None
) -> ObjectSpec:
    """A user STL/OBJ (metres after ``scale``) as an object named ``name`` (default: the path).

    Raises:
        ValueError: the file is missing or not a mesh, the mesh is empty, flat or a point,
            ``scale`` or ``mass`` is not a finite number > 0, or the object does not fit the
            hand (:func:`check_fits_hand`); each names the file.
    """
    # Imported here: trimesh is needed only for held-out and user meshes, not at import.
    import trimesh

    path = Path(path)
    try:
        scale = check_real(scale, f"mesh {path}: scale", low=0.0, low_open=True)
        mass = check_real(mass, f"mesh {path}: mass (kg)", low=0.0, low_open=True)
    except TypeError as e:
        raise ValueError(str(e)) from e
    if not path.is_file():
        raise ValueError(f"mesh file {path} does not exist")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:  # trimesh raises many types for unreadable files
        raise ValueError(f"{path} is not a mesh trimesh can read ({type(e).__name__}: {e})") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) < 4:
        raise ValueError(f"{path} holds no closed surface (need a mesh with faces)")
    _check_solid(np.asarray(mesh.vertices, dtype=np.float64), path)
    mesh.apply_scale(scale)
    spec = spec_from_mesh(name or str(path), mesh, mass)
    check_fits_hand(spec)
    return spec


def _check_solid(vertices: np.ndarray, path: Path) -> None:
    """Refuse a mesh whose vertices span no volume (one point, a line, a flat sheet): it has
    no convex hull, no mass distribution and nothing to grasp."""
    centred = vertices - vertices.mean(axis=0)
    extent = np.linalg.svd(centred, compute_uv=False) if len(vertices) else np.zeros(0)
    size = float(extent[0]) if extent.size else 0.0
    dims = int(np.count_nonzero(extent > 1e-9 * max(size, 1e-300)))
    if not np.isfinite(vertices).all() or dims < 3:
        raise ValueError(
            f"{path}: the mesh spans {dims} dimension(s) ({len(vertices)} vertices: a point, a "
            "line or a flat sheet, or non-finite coordinates); an object needs a volume"
        )


def get_extra_object(name: str) -> ObjectSpec | None:
    """A held-out object by name, or an STL/OBJ path loaded at scale 1 and mass 0.08 kg (for
    another scale or mass pass ``mesh_object(path, scale, mass)``'s spec to ``extra_objects``:
    the env keeps the spec, so worker processes simulate the same object)."""
    if name.startswith(PREFIX):
        cat = unseen_catalogue()
        if name not in cat:
            raise ValueError(f"unknown unseen object {name!r}; valid: {list(UNSEEN_NAMES)}")
        return cat[name]
    if name.lower().endswith((".stl", ".obj", ".ply", ".off")):
        return mesh_object(name)
    return None
