"""The task objects of the perceived scene: their shapes and demonstration poses as the images show them.

With ``geometry="perceived"`` (:func:`~tbbf_planner.perception.api.perceived_inputs`) each task object of
the planner's scene is the primitive fitted to its mask and depth in the DEMONSTRATION image
(:class:`~tbbf_planner.perception.result.ObjectRegistration`): a box of the fitted rectangle's sides or a
cylinder of the fitted disc's radius, as tall as its perceived top face, posed at the perceived
demonstration pose (``demo_pose``: the footprint's centre and major-axis yaw). Its rotational symmetry is
the fitted shape's (:func:`~tbbf_planner.transfer.symmetry.yaw_symmetry`: any turn for a cylinder, a half
turn for a box), so a perceived yaw known only modulo that symmetry is written as it was perceived and the
planner chooses the equivalent nearest the demonstration's heading.

What no image shows is taken from the demonstration's scene record where it has the object: the mass, the
category (``"surface"``, ``"tool"``: what the object is for) and the contact properties (modulus,
friction). Without a record of the object these are :data:`DEFAULT_MASS` and ``"object"``, and the
object's name is listed in :func:`perceived_task_objects`'s second return value. Colour and texture are
the specification's defaults (the planner does not use them).

With ``geometry="recorded"`` the task objects keep the record's geometry and demonstration poses, and
the new yaw is the record's yaw plus the perceived turn (:func:`new_task_poses`).
"""

from __future__ import annotations

import logging
from typing import Any

from tbbf_planner.errors import ValidationError

logger = logging.getLogger(__name__)

__all__ = ["GEOMETRY_MODES", "DEFAULT_GEOMETRY", "DEFAULT_MASS", "MIN_TASK_HEIGHT", "check_geometry",
           "fitted_spec", "perceived_task_objects", "new_task_poses"]

#: where the task objects' shapes and demonstration poses come from
GEOMETRY_MODES = ("perceived", "recorded")
#: the default of :func:`~tbbf_planner.perception.api.perceived_inputs` and ``--poses registered`` trials:
#: the planner's scene is what the images show (``"recorded"``, the demonstration's scene record, is the
#: oracle for the task objects' shapes)
DEFAULT_GEOMETRY = "perceived"
#: kg, the mass of a perceived task object the demonstration's record does not name
DEFAULT_MASS = 0.2
#: m, the thinnest task object modelled (a sheet of paper: its top barely above the table in depth)
MIN_TASK_HEIGHT = 0.002


def check_geometry(geometry: str) -> str:
    """``geometry`` if it is one of :data:`GEOMETRY_MODES`, else a named error (field ``geometry``)."""
    if geometry not in GEOMETRY_MODES:
        raise ValidationError(f"unknown geometry {geometry!r}", field="geometry",
                              expected="one of " + ", ".join(GEOMETRY_MODES))
    return geometry


def fitted_spec(name: str, pose, *, mass: float, category: str = "object", min_height: float = MIN_TASK_HEIGHT,
                **physical: Any):
    """The :class:`~tbbf_planner.scene.ObjectSpec` of a primitive fitted to a perceived footprint: a
    cylinder of the fitted disc's radius or a box of the fitted rectangle's sides (length along its yaw),
    as tall as ``pose.height`` (at least ``min_height``). ``physical``: ``contact_modulus`` / ``friction``.

    Raises:
        ValidationError: the footprint has no usable size (field ``footprint``)."""
    from tbbf_planner.scene import ObjectSpec

    fp = pose.footprint or {}
    h = max(float(pose.height), min_height)
    try:
        if fp.get("kind") == "cylinder":
            return ObjectSpec(name, "cylinder", (float(fp["radius"]), h), mass, category=category, **physical)
        return ObjectSpec(name, "box", (float(fp["length"]), float(fp["width"]), h), mass, category=category,
                          **physical)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValidationError(f"object '{name}': the perceived footprint {fp!r} has no size ({exc})",
                              field="footprint", expected="a fitted disc (radius) or rectangle (length, width)"
                              ) from None


def perceived_task_objects(reg, demo) -> tuple[list[dict[str, Any]], list[str]]:
    """The scene-record entries (``SceneObject.to_dict``) of the registration's task objects as perceived
    in the demonstration image (module docstring), and the names whose mass and category were not in the
    demonstration's record (defaults used)."""
    from tbbf_planner.scene import SceneObject

    record = {o.get("spec", {}).get("name"): o.get("spec", {}) for o in (demo.scene or {}).get("objects", [])}
    out, defaulted = [], []
    for o in reg.objects:
        if o.demo_pose is None:
            raise ValidationError(f"object '{o.name}' was not found in the demonstration image",
                                  file=demo.source, field="registration",
                                  expected="every task object's perceived demonstration pose")
        rec = record.get(o.name)
        if rec is None:
            defaulted.append(o.name)
            logger.warning("object %s: no record of its mass or category; %.2f kg, 'object'", o.name, DEFAULT_MASS)
        rec = rec or {}
        physical = {k: rec[k] for k in ("contact_modulus", "friction") if rec.get(k) is not None}
        spec = fitted_spec(o.name, o.demo_pose, mass=float(rec.get("mass", DEFAULT_MASS)),
                           category=str(rec.get("category", "object")), **physical)
        out.append(SceneObject(spec, float(o.demo_pose.x), float(o.demo_pose.y), float(o.demo_pose.yaw)).to_dict())
    return out, defaulted


def new_task_poses(reg, demo=None, geometry: str = DEFAULT_GEOMETRY) -> dict[str, list[float]]:
    """object -> [x, y, yaw] (m, rad) in the new scene (see
    :func:`~tbbf_planner.perception.api.problem_poses`)."""
    from tbbf_planner.perception.planar import wrap_angle

    check_geometry(geometry)
    recorded = {}
    if geometry == "recorded" and demo is not None:
        recorded = {o.get("spec", {}).get("name"): o.get("yaw") for o in (demo.scene or {}).get("objects", [])}
    out = {}
    for name, (x, y, yaw) in reg.new_poses().items():
        o = reg.object(name)
        if recorded.get(name) is not None and o.demo_pose is not None:
            yaw = float(recorded[name]) + wrap_angle(o.new_pose.yaw - o.demo_pose.yaw)
        out[name] = [round(x, 5), round(y, 5), round(wrap_angle(yaw), 5)]
    return out
