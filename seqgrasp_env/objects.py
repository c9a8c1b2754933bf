"""The object catalogue: the single source of the 15 graspable objects.

Sizes follow the feasibility study (docs/design.md "Feasibility study"): every OS held spheres of
radius 2-3 cm, cylinders of radius 2-3.5 cm and boxes of half-width 1.5-3 cm, and f2/f3 let a
sphere of r 1.25 cm slip through the 1.75 cm finger gap. So all 15 objects have a graspable
half-width of 2-3 cm, which gives every OS objects it can hold; heights and masses vary.
``size`` uses MuJoCo's conventions: sphere (r,), cylinder (r, half-height), box (half-extents).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObjectSpec:
    """One catalogue entry.

    Attributes:
        name: unique id used in ``reset(options={"object": ...})``.
        kind: ``"sphere"``, ``"cylinder"``, ``"box"`` (the training catalogue) or ``"mesh"``
            (held-out and user objects, :mod:`seqgrasp_env.unseen`).
        size: MuJoCo geom size (sphere (r,), cylinder (r, half-h), box (hx, hy, hz)), metres;
            a mesh's horizontal half-widths (x, y) and the height of its centre of mass above
            its lowest vertex (z).
        mass: kg.
        friction: MuJoCo (sliding, torsional, rolling) friction.
        rgba: colour for rendering.
    """

    name: str
    kind: str
    size: tuple[float, ...]
    mass: float
    friction: tuple[float, float, float] = (1.0, 0.01, 1e-4)
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.2, 1.0)
    #: Mesh objects only: flat vertex list (x, y, z, ...) in the body frame (COM at the origin),
    #: flat triangle indices, and the diagonal inertia per the object's mass.
    mesh_vertices: tuple[float, ...] | None = None
    mesh_faces: tuple[int, ...] | None = None
    mesh_inertia: tuple[float, float, float] | None = None

    @property
    def half_height(self) -> float:
        """Height of the centre (a mesh's COM) above the table when resting upright."""
        return self.size[0] if self.kind == "sphere" else self.size[-1]

    @property
    def half_width(self) -> float:
        """Smallest horizontal half-extent: what the fingers close on."""
        return min(self.size[0], self.size[1]) if self.kind in ("box", "mesh") else self.size[0]

    @property
    def bounding_radius(self) -> float:
        if self.kind == "mesh":
            return float(
                np.linalg.norm(np.asarray(self.mesh_vertices).reshape(-1, 3), axis=1).max()
            )
        if self.kind == "sphere":
            return self.size[0]
        if self.kind == "cylinder":
            return float(np.hypot(self.size[0], self.size[1]))
        return float(np.linalg.norm(self.size))

    def inertia(self) -> np.ndarray:
        """Diagonal inertia of a solid of this shape and mass about its centre (a mesh's body
        axes are its principal axes, :func:`seqgrasp_env.unseen.spec_from_mesh`)."""
        m = self.mass
        if self.kind == "mesh":
            return np.asarray(self.mesh_inertia, dtype=np.float64)
        if self.kind == "sphere":
            r = self.size[0]
            return np.full(3, 0.4 * m * r * r)
        if self.kind == "cylinder":
            r, h = self.size[0], 2 * self.size[1]
            ixx = m * (3 * r * r + h * h) / 12
            return np.array([ixx, ixx, 0.5 * m * r * r])
        x, y, z = (2 * s for s in self.size)
        return m / 12 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])


_RED, _GREEN, _BLUE = (0.85, 0.25, 0.2, 1.0), (0.25, 0.7, 0.3, 1.0), (0.25, 0.4, 0.85, 1.0)

CATALOGUE: tuple[ObjectSpec, ...] = (
    ObjectSpec("sphere_s", "sphere", (0.020,), 0.05, rgba=_RED),
    ObjectSpec("sphere_ms", "sphere", (0.0225,), 0.06, rgba=_RED),
    ObjectSpec("sphere_m", "sphere", (0.025,), 0.07, rgba=_RED),
    ObjectSpec("sphere_ml", "sphere", (0.0275,), 0.08, rgba=_RED),
    ObjectSpec("sphere_l", "sphere", (0.030,), 0.09, rgba=_RED),
    ObjectSpec("cylinder_s", "cylinder", (0.020, 0.035), 0.06, rgba=_GREEN),
    ObjectSpec("cylinder_ms", "cylinder", (0.0225, 0.040), 0.07, rgba=_GREEN),
    ObjectSpec("cylinder_m", "cylinder", (0.025, 0.030), 0.07, rgba=_GREEN),
    ObjectSpec("cylinder_ml", "cylinder", (0.0275, 0.045), 0.09, rgba=_GREEN),
    ObjectSpec("cylinder_l", "cylinder", (0.030, 0.035), 0.10, rgba=_GREEN),
    ObjectSpec("box_s", "box", (0.020, 0.020, 0.030), 0.06, rgba=_BLUE),
    ObjectSpec("box_ms", "box", (0.0225, 0.020, 0.025), 0.06, rgba=_BLUE),
    ObjectSpec("box_m", "box", (0.025, 0.025, 0.025), 0.08, rgba=_BLUE),
    ObjectSpec("box_ml", "box", (0.0275, 0.020, 0.035), 0.08, rgba=_BLUE),
    ObjectSpec("box_l", "box", (0.030, 0.025, 0.030), 0.10, rgba=_BLUE),
)

OBJECTS: dict[str, ObjectSpec] = {o.name: o for o in CATALOGUE}
OBJECT_NAMES: tuple[str, ...] = tuple(OBJECTS)


def get_object(name: str) -> ObjectSpec:
    """Look an object up by name: the catalogue, the held-out set (``"unseen/cone_m"``) or a
    user mesh (an STL/OBJ path, :func:`seqgrasp_env.unseen.mesh_object`); unknown names raise
    ValueError listing the valid ones."""
    spec = OBJECTS.get(name)
    if spec is not None:
        return spec
    from seqgrasp_env.unseen import UNSEEN_NAMES, get_extra_object

    spec = get_extra_object(str(name))
    if spec is None:
        raise ValueError(
            f"unknown object {name!r}; valid: {list(OBJECT_NAMES)}, the held-out "
            f"{list(UNSEEN_NAMES)} or an STL/OBJ path"
        )
    return spec
