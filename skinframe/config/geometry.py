"""Reading a patch's place on the robot: the ``geometry`` sections of loops, branches and
patches, each key defaulting to the one above it (patch over branch over loop)."""

from __future__ import annotations

import math
from typing import Any, Mapping

from skinframe.spec import PatchGeometry

from .sections import GEOMETRY_SHARED
from .validate import Validator

Defaults = Mapping[str, Any]


def shared_geometry(v: Validator, raw: Mapping[str, Any] | None, path: str, above: Defaults) -> dict[str, Any]:
    """A loop's or branch's geometry: what its patches take unless they say otherwise."""
    merged = dict(above)
    if raw is None:
        return merged
    if raw.get("position_m") is not None:
        v.error(v.mark_of(f"{path}.position_m"), f"{path}.position_m",
                "a position is each patch's own (set it in the patch's geometry; a loop or branch may set "
                f"{', '.join(GEOMETRY_SHARED)})")
    merged.update(_checked(v, raw, path))
    merged.pop("position_m", None)
    return merged


def patch_geometry(v: Validator, raw: Mapping[str, Any] | None, path: str, above: Defaults) -> PatchGeometry:
    """A patch's geometry, its own keys over its branch's and loop's."""
    merged = dict(above)
    if raw is not None:
        merged.update(_checked(v, raw, path))
    return PatchGeometry(**merged)


def _checked(v: Validator, raw: Mapping[str, Any], path: str) -> dict[str, Any]:
    """The keys ``raw`` gives, vectors checked (three numbers; a normal not zero, and unit length)."""
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if value is None:
            continue
        if key in ("position_m", "normal"):
            vector = _vector(v, value, f"{path}.{key}", normal=key == "normal")
            if vector is not None:
                out[key] = vector
        else:
            out[key] = value
    return out


def _vector(v: Validator, value: tuple[Any, ...], path: str, *, normal: bool) -> tuple[float, float, float] | None:
    if any(x is None for x in value):
        return None  # an item was wrong, and reported
    if len(value) != 3:
        v.error(v.mark_of(path), path, f"must be three numbers [x, y, z] (got {len(value)})")
        return None
    x, y, z = (float(c) for c in value)
    if not normal:
        return x, y, z
    length = math.sqrt(x * x + y * y + z * z)
    if length < 1e-9:
        v.error(v.mark_of(path), path, "a normal must not be zero (got [0, 0, 0]; expected a direction "
                                       "such as [0, 0, 1])")
        return None
    return x / length, y / length, z / length
