"""One graspable object's description (shape, size, mass, friction, mesh): :class:`ObjectSpec`.

Its own module so that the catalogue (:mod:`seqgrasp_env.objects`) and the held-out and user
meshes (:mod:`seqgrasp_env.unseen`) both build on it without importing each other in a circle.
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
