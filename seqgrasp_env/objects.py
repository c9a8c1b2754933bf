"""The object catalogue: the single source of the 15 graspable objects.

Sizes follow the feasibility study (docs/design.md "Feasibility study"): every OS held spheres of
radius 2-3 cm, cylinders of radius 2-3.5 cm and boxes of half-width 1.5-3 cm, and f2/f3 let a
sphere of r 1.25 cm slip through the 1.75 cm finger gap. So all 15 objects have a graspable
half-width of 2-3 cm, which gives every OS objects it can hold; heights and masses vary.
``size`` uses MuJoCo's conventions: sphere (r,), cylinder (r, half-height), box (half-extents).
"""

from __future__ import annotations

from seqgrasp_env.object_spec import ObjectSpec
from seqgrasp_env.unseen import UNSEEN_NAMES, get_extra_object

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
    spec = get_extra_object(str(name))
    if spec is None:
        raise ValueError(
            f"unknown object {name!r}; valid: {list(OBJECT_NAMES)}, the held-out "
            f"{list(UNSEEN_NAMES)} or an STL/OBJ path"
        )
    return spec


def extra_object_specs(extra_objects) -> tuple[ObjectSpec, ...]:
    """``extra_objects`` (held-out names, STL/OBJ paths or ``ObjectSpec``s) -> specs: the
    objects a model is built with beyond the catalogue."""
    if isinstance(extra_objects, (str, ObjectSpec)):
        raise ValueError(
            f"extra_objects must be a list of objects, got the single {extra_objects!r}"
        )
    specs = tuple(o if isinstance(o, ObjectSpec) else get_object(str(o)) for o in extra_objects)
    clash = [o.name for o in specs if o.name in OBJECTS]
    if clash:
        raise ValueError(
            f"extra_objects {clash} are training-catalogue objects, always in the model"
        )
    return specs
