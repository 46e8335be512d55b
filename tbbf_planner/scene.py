"""Scene model: task objects and clutter on a table, seen by a calibrated camera.

Frames (Drake monogram notation, SI units, poses as 4x4 homogeneous numpy arrays):

* W — world. In this project W = B, the robot base frame (``Scene.X_WB`` is the identity by default but is
  kept explicit so that every base→camera mapping goes through it). The table top is the plane z = 0 of W;
  the Panda base is at the origin with x pointing forward over the table.
* O — an object frame: at the centre of the object's footprint on the table (the bottom face centre), z up.
  A :class:`SceneObject` places O at ``(x, y, 0)`` with a rotation ``yaw`` about z — the paper's 2D object
  configuration.
* P — a part frame of a composite object: at the bottom face centre of the part's primitive, z along the
  primitive's axis; posed in O by ``Part.xyz`` (m) and ``Part.rpy`` (rad, Drake's RollPitchYaw convention
  ``R = Rz(yaw) Ry(pitch) Rx(roll)``).
* C — the camera frame, OpenCV convention: z forward along the optical axis, x right, y down in the image.
  ``Camera.X_BC`` is the eye-to-hand calibration (camera fixed in the base frame).

Every class is a frozen dataclass validated on construction; ``to_dict``/``from_dict`` round-trip exactly
through JSON. This module imports only numpy (and the texture-name table), so it is cheap to import.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.data.textures import TEXTURE_NAMES
from tbbf_planner.errors import ValidationError

logger = logging.getLogger(__name__)

__all__ = [
    "SHAPES",
    "PRIMITIVE_SHAPES",
    "SCENARIOS",
    "SCENE_FORMAT",
    "Part",
    "ObjectSpec",
    "SceneObject",
    "Table",
    "Camera",
    "Workspace",
    "Scene",
    "DISTRACTOR_LIBRARY",
    "sample_layout",
    "pose_from_xyz_rpy",
    "pose_from_xy_yaw",
    "look_at",
]

SHAPES: tuple[str, ...] = ("box", "cylinder", "composite")
PRIMITIVE_SHAPES: tuple[str, ...] = ("box", "cylinder")
SCENARIOS: tuple[str, ...] = ("sim", "com")
SCENE_FORMAT = "tbbf.scene"
SCENE_VERSION = 1

_TWO_PI = 2.0 * math.pi
# Points sampled on each rim of a cylinder to bound its footprint; divided by cos(pi/N) to stay conservative.
_RIM_SAMPLES = 128


# ---------------------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------------------


def _finite_float(value: Any, field_name: str, where: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}{field_name} is {value!r}, not a number", field=field_name,
                              expected="a finite float") from None
    if isinstance(value, bool) or not math.isfinite(v):
        raise ValidationError(f"{where}{field_name} is {value!r}", field=field_name, expected="a finite float")
    return v


def _float_tuple(value: Any, n: int | None, field_name: str, where: str, *, positive: bool = False,
                 lo: float | None = None, hi: float | None = None, what: str = "") -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValidationError(f"{where}{field_name} is {value!r}, not a sequence", field=field_name,
                              expected=what or f"{n} numbers")
    vals = tuple(_finite_float(v, field_name, where) for v in value)
    if n is not None and len(vals) != n:
        raise ValidationError(f"{where}{field_name} has {len(vals)} values", field=field_name,
                              expected=what or f"{n} numbers")
    for v in vals:
        if positive and not v > 0.0:
            raise ValidationError(f"{where}{field_name} = {vals} has a value <= 0", field=field_name,
                                  expected=what or "positive values")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ValidationError(f"{where}{field_name} = {vals} is out of range", field=field_name,
                                  expected=what or f"values in [{lo}, {hi}]")
    return vals


def _check_str(value: Any, field_name: str, where: str, choices: Sequence[str] | None = None) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ValidationError(f"{where}{field_name} is {value!r}", field=field_name, expected="a non-empty string")
    if choices is not None and value not in choices:
        shown = ", ".join(choices) if len(choices) <= 12 else ", ".join(choices[:12]) + ", ..."
        raise ValidationError(f"{where}{field_name} is {value!r}", field=field_name, expected=f"one of {shown}")
    return value


def _pose(value: Any, field_name: str, where: str = "") -> np.ndarray:
    """Validate a 4x4 rigid transform; return a read-only float64 copy."""
    try:
        X = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}{field_name} is not numeric", field=field_name,
                              expected="a 4x4 homogeneous transform") from None
    if X.shape != (4, 4):
        raise ValidationError(f"{where}{field_name} has shape {X.shape}", field=field_name,
                              expected="a 4x4 homogeneous transform")
    if not np.all(np.isfinite(X)):
        raise ValidationError(f"{where}{field_name} has non-finite entries", field=field_name,
                              expected="a 4x4 homogeneous transform")
    if not np.allclose(X[3], [0.0, 0.0, 0.0, 1.0], atol=1e-12):
        raise ValidationError(f"{where}{field_name} last row is {X[3].tolist()}", field=field_name,
                              expected="last row [0, 0, 0, 1]")
    R = X[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise ValidationError(f"{where}{field_name} rotation block is not a proper rotation", field=field_name,
                              expected="an orthonormal 3x3 block with determinant +1")
    X.setflags(write=False)
    return X


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_from_xyz_rpy(xyz: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    """4x4 pose from a translation (m) and roll-pitch-yaw (rad), ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    X = np.eye(4)
    X[:3, :3] = _rot_z(y) @ Ry @ Rx
    X[:3, 3] = [float(v) for v in xyz]
    return X


def pose_from_xy_yaw(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 pose of a frame at ``(x, y, 0)`` (m) rotated by ``yaw`` (rad) about z."""
    X = np.eye(4)
    X[:3, :3] = _rot_z(yaw)
    X[:3, 3] = [x, y, 0.0]
    return X


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose ``X_BC`` of an OpenCV camera (z forward, x right, y down) at ``eye`` looking at ``target``.

    Args:
        eye, target: positions in the base frame, m, shape (3,).
        up: the direction that appears "up" in the image (must not be parallel to the viewing direction).
    """
    eye_a = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye_a
    if np.linalg.norm(z) < 1e-9:
        raise ValidationError("eye and target coincide", field="target", expected="a point away from eye")
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValidationError("viewing direction is parallel to up", field="up",
                              expected="an up vector not parallel to target - eye")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    X = np.eye(4)
    X[:3, :3] = np.stack([x, y, z], axis=1)
    X[:3, 3] = eye_a
    return X


def _pose_to_list(X: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(X)]


def _require(d: Any, key: str, where: str) -> Any:
    if not isinstance(d, Mapping):
        raise ValidationError(f"{where or 'value'} is {type(d).__name__}, not a mapping", field=where or key,
                              expected="a JSON object")
    if key not in d:
        path = f"{where}.{key}" if where else key
        raise ValidationError(f"missing key '{key}'", field=path, expected=f"a '{key}' entry")
    return d[key]


def _seq(v: Any) -> Any:
    """A list from JSON becomes a tuple; anything else is passed on for the validator to reject."""
    return tuple(v) if isinstance(v, (list, tuple)) else v


def _prefixed(e: ValidationError, prefix: str, file: str | Path | None = None) -> ValidationError:
    """The same error with ``prefix`` put in front of its field (``objects[2]`` + ``size``)."""
    fld = f"{prefix}.{e.field}" if e.field else prefix
    return ValidationError(e.message, file=file if file is not None else e.file, field=fld, expected=e.expected)


def _yaw_diff_ok(yaw_range: tuple[float, float]) -> bool:
    return yaw_range[0] <= yaw_range[1] and yaw_range[1] - yaw_range[0] <= _TWO_PI + 1e-12


# ---------------------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------------------


def _primitive_points(shape: str, size: tuple[float, ...]) -> np.ndarray:
    """Points (N, 3) in the primitive frame whose convex hull bounds the primitive (rims sampled)."""
    if shape == "box":
        sx, sy, sz = size
        xs, ys, zs = np.meshgrid([-sx / 2, sx / 2], [-sy / 2, sy / 2], [0.0, sz], indexing="ij")
        return np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)
    r, h = size
    a = np.linspace(0.0, _TWO_PI, _RIM_SAMPLES, endpoint=False)
    rr = r / math.cos(math.pi / _RIM_SAMPLES)  # circumscribed polygon: conservative
    ring = np.stack([rr * np.cos(a), rr * np.sin(a)], axis=1)
    return np.concatenate([np.c_[ring, np.zeros(len(a))], np.c_[ring, np.full(len(a), h)]])


def _check_size(shape: str, size: Any, where: str) -> tuple[float, ...]:
    if shape == "box":
        return _float_tuple(size, 3, "size", where, positive=True, what="(sx, sy, sz) > 0 in m for a box")
    if shape == "cylinder":
        return _float_tuple(size, 2, "size", where, positive=True, what="(radius, height) > 0 in m for a cylinder")
    vals = _float_tuple(size, None, "size", where)
    if vals:
        raise ValidationError(f"{where}size is {vals} for a composite", field="size",
                              expected="() for a composite: its size comes from its parts")
    return ()


@dataclass(frozen=True)
class Part:
    """One primitive of a composite object.

    Attributes:
        shape: "box" or "cylinder".
        size: box (sx, sy, sz) m — x, y centred on P, z from 0 to sz; cylinder (radius, height) m — axis
            along z of P, from z = 0 to z = height.
        xyz: position of the part frame P in the object frame O, m.
        rpy: orientation of P in O, roll-pitch-yaw, rad.
        color: RGB tint in 0..1.
        texture: a name from :data:`tbbf_planner.data.textures.TEXTURE_NAMES`.
    """

    shape: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    texture: str = "plain"

    def __post_init__(self) -> None:
        where = "part: "
        _check_str(self.shape, "shape", where, PRIMITIVE_SHAPES)
        object.__setattr__(self, "size", _check_size(self.shape, self.size, where))
        object.__setattr__(self, "xyz", _float_tuple(self.xyz, 3, "xyz", where, what="(x, y, z) in m"))
        object.__setattr__(self, "rpy", _float_tuple(self.rpy, 3, "rpy", where, what="(roll, pitch, yaw) in rad"))
        object.__setattr__(self, "color", _float_tuple(self.color, 3, "color", where, lo=0.0, hi=1.0,
                                                       what="(r, g, b) in 0..1"))
        _check_str(self.texture, "texture", where, TEXTURE_NAMES)

    @property
    def X_OP(self) -> np.ndarray:
        """Pose of the part frame P in the object frame O (4x4)."""
        return pose_from_xyz_rpy(self.xyz, self.rpy)

    def hull_points_O(self) -> np.ndarray:
        """Bounding points of the part in O, shape (N, 3), m."""
        X = self.X_OP
        return _primitive_points(self.shape, self.size) @ X[:3, :3].T + X[:3, 3]

    def to_dict(self) -> dict[str, Any]:
        return {"shape": self.shape, "size": list(self.size), "xyz": list(self.xyz), "rpy": list(self.rpy),
                "color": list(self.color), "texture": self.texture}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Part:
        return cls(shape=_require(d, "shape", ""), size=_seq(_require(d, "size", "")),
                   xyz=_seq(d.get("xyz", (0.0, 0.0, 0.0))), rpy=_seq(d.get("rpy", (0.0, 0.0, 0.0))),
                   color=_seq(d.get("color", (0.8, 0.8, 0.8))), texture=d.get("texture", "plain"))


@dataclass(frozen=True)
class ObjectSpec:
    """What an object is (not where it is).

    Attributes:
        name: unique name in a scene.
        shape: "box", "cylinder" or "composite".
        size: box (sx, sy, sz) m, centred in x, y on O, z from 0 to sz; cylinder (radius, height) m, axis z
            of O; composite: () — the geometry is in ``parts``.
        mass: kg, > 0.
        color: RGB tint in 0..1 (for a composite: its dominant colour, used for metadata only).
        texture: a texture name (for a composite: its dominant texture, metadata only).
        parts: composite only — the primitives, each posed in O; none may reach below the table (z < 0).
        category: free label such as "tool", "container", "surface", "distractor".
        yaw_range: (lo, hi) rad, the yaw interval a layout sampler draws from (narrow it for objects whose
            orientation is constrained; a symmetric object can use a half or quarter turn). hi - lo <= 2 pi.
        contact_modulus: Pa, the effective elastic modulus of the object's contact surface, for the
            simulator's compliant contact: soft pads - bristles, sponge, a rubber stamp - are
            1e4-1e6 Pa, where a rigid body would touch a slightly tilted surface at one edge only.
            None: the simulator's default.
        friction: Coulomb friction coefficient of the object's surface in the simulator (Drake
            combines two surfaces' coefficients); None: the simulator's default. A tool whose contact
            part turns on its handle (a rolling pin's roller), held rigidly, gets its rolling resistance.
    """

    name: str
    shape: str
    size: tuple[float, ...]
    mass: float
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    texture: str = "plain"
    parts: tuple[Part, ...] = ()
    category: str = "object"
    yaw_range: tuple[float, float] = (-math.pi, math.pi)
    contact_modulus: float | None = None
    friction: float | None = None

    def __post_init__(self) -> None:
        _check_str(self.name, "name", "object: ")
        where = f"object '{self.name}': "
        for fld, what in (("contact_modulus", "a modulus > 0 in Pa, or null"),
                          ("friction", "a friction coefficient > 0, or null")):
            v = getattr(self, fld)
            if v is not None:
                e = _finite_float(v, fld, where)
                if e <= 0.0:
                    raise ValidationError(f"{where}{fld} is {e}", field=fld, expected=what)
                object.__setattr__(self, fld, e)
        _check_str(self.shape, "shape", where, SHAPES)
        object.__setattr__(self, "size", _check_size(self.shape, self.size, where))
        mass = _finite_float(self.mass, "mass", where)
        if mass <= 0.0:
            raise ValidationError(f"{where}mass is {mass}", field="mass", expected="a mass > 0 in kg")
        object.__setattr__(self, "mass", mass)
        object.__setattr__(self, "color", _float_tuple(self.color, 3, "color", where, lo=0.0, hi=1.0,
                                                       what="(r, g, b) in 0..1"))
        _check_str(self.texture, "texture", where, TEXTURE_NAMES)
        _check_str(self.category, "category", where)
        parts = tuple(self.parts)
        for i, p in enumerate(parts):
            if not isinstance(p, Part):
                raise ValidationError(f"{where}parts[{i}] is {type(p).__name__}", field=f"parts[{i}]",
                                      expected="a Part")
        if self.shape == "composite":
            if not parts:
                raise ValidationError(f"{where}a composite has no parts", field="parts",
                                      expected="at least one Part")
            for i, p in enumerate(parts):
                zmin = float(p.hull_points_O()[:, 2].min())
                if zmin < -1e-6:
                    raise ValidationError(f"{where}parts[{i}] reaches z = {zmin:.4f} m, below the table",
                                          field=f"parts[{i}].xyz", expected="every part above z = 0 of O")
        elif parts:
            raise ValidationError(f"{where}a {self.shape} has {len(parts)} parts", field="parts",
                                  expected="parts only for shape 'composite'")
        object.__setattr__(self, "parts", parts)
        yr = _float_tuple(self.yaw_range, 2, "yaw_range", where, what="(lo, hi) rad with lo <= hi <= lo + 2 pi")
        if not _yaw_diff_ok(yr):  # type: ignore[arg-type]
            raise ValidationError(f"{where}yaw_range is {yr}", field="yaw_range",
                                  expected="(lo, hi) rad with lo <= hi <= lo + 2 pi")
        object.__setattr__(self, "yaw_range", yr)

    # geometry ----------------------------------------------------------------------------------------------
    def primitives(self) -> tuple[tuple[str, tuple[float, ...], np.ndarray, tuple[float, float, float], str], ...]:
        """The primitives to draw or collide: (shape, size, X_OP 4x4, color, texture) each."""
        if self.shape == "composite":
            return tuple((p.shape, p.size, p.X_OP, p.color, p.texture) for p in self.parts)
        return ((self.shape, self.size, np.eye(4), self.color, self.texture),)

    def hull_points_O(self) -> np.ndarray:
        """Bounding points (N, 3) of the whole object in O, m (rims of cylinders sampled conservatively)."""
        if self.shape == "composite":
            return np.concatenate([p.hull_points_O() for p in self.parts])
        return _primitive_points(self.shape, self.size)

    @property
    def footprint_radius(self) -> float:
        """Radius (m) of the smallest circle about O's z axis containing the object's projection on xy."""
        pts = self.hull_points_O()
        return float(np.max(np.hypot(pts[:, 0], pts[:, 1])))

    @property
    def height(self) -> float:
        """Height (m) of the object's top above the table (max z in O)."""
        return float(self.hull_points_O()[:, 2].max())

    @property
    def textures(self) -> frozenset[str]:
        """Every texture name used by the object (its own and its parts')."""
        return frozenset([self.texture, *(p.texture for p in self.parts)])

    # serialisation -----------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "shape": self.shape, "size": list(self.size), "mass": self.mass,
                "color": list(self.color), "texture": self.texture, "parts": [p.to_dict() for p in self.parts],
                "category": self.category, "yaw_range": list(self.yaw_range),
                **{k: v for k, v in (("contact_modulus", self.contact_modulus), ("friction", self.friction))
                   if v is not None}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ObjectSpec:
        parts_raw = d.get("parts", []) if isinstance(d, Mapping) else []
        if not isinstance(parts_raw, (list, tuple)):
            raise ValidationError("parts is not a list", field="parts", expected="a list of part objects")
        parts = []
        for i, pd in enumerate(parts_raw):
            try:
                parts.append(Part.from_dict(pd))
            except ValidationError as e:
                raise _prefixed(e, f"parts[{i}]") from None
        return cls(name=_require(d, "name", ""), shape=_require(d, "shape", ""),
                   size=_seq(_require(d, "size", "")), mass=_require(d, "mass", ""),
                   color=_seq(d.get("color", (0.8, 0.8, 0.8))), texture=d.get("texture", "plain"),
                   parts=tuple(parts), category=d.get("category", "object"),
                   yaw_range=_seq(d.get("yaw_range", (-math.pi, math.pi))),
                   contact_modulus=d.get("contact_modulus"), friction=d.get("friction"))


@dataclass(frozen=True)
class SceneObject:
    """An object placed on the table: the paper's 2D configuration (x, y, yaw) of frame O in W.

    Attributes:
        spec: what the object is.
        x, y: position of O in W, m (O lies on the table plane, z = 0).
        yaw: rotation of O about z of W, rad.
    """

    spec: ObjectSpec
    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        if not isinstance(self.spec, ObjectSpec):
            raise ValidationError(f"spec is {type(self.spec).__name__}", field="spec", expected="an ObjectSpec")
        where = f"object '{self.spec.name}': "
        for f in ("x", "y", "yaw"):
            object.__setattr__(self, f, _finite_float(getattr(self, f), f, where))

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def X_WO(self) -> np.ndarray:
        """Pose of the object frame O in W (4x4)."""
        return pose_from_xy_yaw(self.x, self.y, self.yaw)

    def to_dict(self) -> dict[str, Any]:
        return {"spec": self.spec.to_dict(), "x": self.x, "y": self.y, "yaw": self.yaw}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SceneObject:
        try:
            spec = ObjectSpec.from_dict(_require(d, "spec", ""))
        except ValidationError as e:
            raise e if e.field == "spec" else _prefixed(e, "spec") from None
        return cls(spec=spec, x=_require(d, "x", ""), y=_require(d, "y", ""), yaw=_require(d, "yaw", ""))


@dataclass(frozen=True)
class Table:
    """The table. Its top is the plane z = 0 of W.

    Attributes:
        size: (length_x, width_y) of the top, m.
        center_xy: centre of the top in W, m.
        height_below: height of the top above the floor, m (the floor is the plane z = -height_below).
        color: RGB tint in 0..1; texture: texture name of the top (wood-like by default).
        floor_texture: texture name of the floor around the table.
    """

    size: tuple[float, float] = (1.3, 1.4)
    center_xy: tuple[float, float] = (0.45, 0.0)
    height_below: float = 0.75
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    texture: str = "wood"
    floor_texture: str = "floor"

    def __post_init__(self) -> None:
        where = "table: "
        object.__setattr__(self, "size", _float_tuple(self.size, 2, "size", where, positive=True,
                                                      what="(length_x, width_y) > 0 in m"))
        object.__setattr__(self, "center_xy", _float_tuple(self.center_xy, 2, "center_xy", where,
                                                           what="(x, y) in m"))
        hb = _finite_float(self.height_below, "height_below", where)
        if hb <= 0.0:
            raise ValidationError(f"{where}height_below is {hb}", field="height_below", expected="> 0 m")
        object.__setattr__(self, "height_below", hb)
        object.__setattr__(self, "color", _float_tuple(self.color, 3, "color", where, lo=0.0, hi=1.0,
                                                       what="(r, g, b) in 0..1"))
        _check_str(self.texture, "texture", where, TEXTURE_NAMES)
        _check_str(self.floor_texture, "floor_texture", where, TEXTURE_NAMES)

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the top in W, m."""
        cx, cy = self.center_xy
        lx, wy = self.size
        return cx - lx / 2, cx + lx / 2, cy - wy / 2, cy + wy / 2

    def contains_disc(self, x: float, y: float, radius: float) -> bool:
        """Whether a disc of ``radius`` (m) at (x, y) lies entirely on the top."""
        x0, x1, y0, y1 = self.bounds_xy
        return x0 + radius <= x <= x1 - radius and y0 + radius <= y <= y1 - radius

    def to_dict(self) -> dict[str, Any]:
        return {"size": list(self.size), "center_xy": list(self.center_xy), "height_below": self.height_below,
                "color": list(self.color), "texture": self.texture, "floor_texture": self.floor_texture}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Table:
        if not isinstance(d, Mapping):
            raise ValidationError("table is not a mapping", field="table", expected="a JSON object")
        default = cls()
        return cls(size=_seq(d.get("size", default.size)), center_xy=_seq(d.get("center_xy", default.center_xy)),
                   height_below=d.get("height_below", default.height_below),
                   color=_seq(d.get("color", default.color)), texture=d.get("texture", default.texture),
                   floor_texture=d.get("floor_texture", default.floor_texture))


_DEFAULT_EYE = (1.15, 0.0, 0.85)
_DEFAULT_TARGET = (0.5, 0.0, 0.0)
_DEFAULT_F = 460.0  # px at 640 px width: 69 deg horizontal field of view, like a RealSense D435 colour camera


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera fixed in the robot base frame (eye-to-hand).

    Attributes:
        width_px, height_px: image size, px.
        fx, fy: focal lengths, px; cx, cy: principal point, px (pixel centres at integer coordinates).
        X_BC: pose of the camera frame C (OpenCV: z forward, x right, y down) in the base frame B — the
            hand-eye calibration. Methods here work in B; :class:`Scene` maps W through ``Scene.X_WB``.
    """

    width_px: int = 640
    height_px: int = 480
    fx: float = _DEFAULT_F
    fy: float = _DEFAULT_F
    cx: float = 319.5
    cy: float = 239.5
    X_BC: np.ndarray = field(default_factory=lambda: look_at(_DEFAULT_EYE, _DEFAULT_TARGET))

    def __post_init__(self) -> None:
        where = "camera: "
        for f in ("width_px", "height_px"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= int(v) <= 16384:
                if isinstance(v, float) and v.is_integer() and 1 <= v <= 16384:
                    v = int(v)
                else:
                    raise ValidationError(f"{where}{f} is {v!r}", field=f, expected="an integer in 1..16384 px")
            object.__setattr__(self, f, int(v))
        for f in ("fx", "fy"):
            v = _finite_float(getattr(self, f), f, where)
            if v <= 0.0:
                raise ValidationError(f"{where}{f} is {v}", field=f, expected="a focal length > 0 px")
            object.__setattr__(self, f, v)
        for f in ("cx", "cy"):
            object.__setattr__(self, f, _finite_float(getattr(self, f), f, where))
        object.__setattr__(self, "X_BC", _pose(self.X_BC, "X_BC", where))

    @classmethod
    def default(cls) -> Camera:
        """640x480, f = 460 px, at (1.15, 0, 0.85) m looking at (0.5, 0, 0): the workspace seen from the front-top."""
        return cls()

    @classmethod
    def looking_at(cls, eye: Sequence[float], target: Sequence[float], *, width_px: int = 640,
                   height_px: int = 480, fx: float = _DEFAULT_F, fy: float | None = None,
                   up: Sequence[float] = (0.0, 0.0, 1.0)) -> Camera:
        """A camera at ``eye`` (m, base frame) looking at ``target``, principal point at the image centre."""
        return cls(width_px, height_px, fx, fx if fy is None else fy, (width_px - 1) / 2, (height_px - 1) / 2,
                   look_at(eye, target, up))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def p_BC(self) -> np.ndarray:
        """Camera centre in B, m, shape (3,)."""
        return np.array(self.X_BC[:3, 3])

    def project(self, p_B: np.ndarray) -> np.ndarray:
        """Project points given in the base frame into the image.

        Args:
            p_B: positions in B, m, shape (N, 3) or (3,).

        Returns:
            pixel coordinates (u, v) (u right, v down, pixel centres at integers), shape (N, 2) or (2,).
            Points at or behind the camera plane give NaN.
        """
        return _project(self.K, np.linalg.inv(self.X_BC), p_B)

    def depth(self, p_B: np.ndarray) -> np.ndarray:
        """Depth (z in C, m) of points given in B, shape (N,) or ()."""
        p = np.asarray(p_B, dtype=np.float64)
        X_CB = np.linalg.inv(self.X_BC)
        return p @ X_CB[:3, :3].T[:, 2] + X_CB[2, 3]

    def backproject(self, uv: np.ndarray, plane_z: float = 0.0) -> np.ndarray:
        """Intersect the viewing rays of pixels with the horizontal plane z = ``plane_z`` of B.

        Args:
            uv: pixel coordinates, shape (N, 2) or (2,).
            plane_z: height of the plane in B, m (0 = the table top when W = B).

        Returns:
            points in B, m, shape (N, 3) or (3,); NaN where a ray is parallel to the plane or meets it
            behind the camera.
        """
        return _backproject(self.K, self.X_BC, uv, plane_z)

    def in_image(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Whether pixel coordinates (N, 2) lie inside the image by at least ``margin_px``; bool (N,)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        return ((uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= self.width_px - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= self.height_px - 0.5 - margin_px))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True))

    def to_dict(self) -> dict[str, Any]:
        return {"width_px": self.width_px, "height_px": self.height_px, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "X_BC": _pose_to_list(self.X_BC)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Camera:
        return cls(**{k: _require(d, k, "") for k in ("width_px", "height_px", "fx", "fy", "cx", "cy")},
                   X_BC=_require(d, "X_BC", ""))


def _project(K: np.ndarray, X_CF: np.ndarray, p_F: np.ndarray) -> np.ndarray:
    p = np.asarray(p_F, dtype=np.float64)
    single = p.ndim == 1
    p = np.atleast_2d(p)
    if p.shape[-1] != 3:
        raise ValidationError(f"points have shape {np.shape(p_F)}", field="p", expected="shape (N, 3) or (3,)")
    pc = p @ X_CF[:3, :3].T + X_CF[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(pc[:, 2] > 1e-9, pc[:, 2], np.nan)
        uv = np.stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]], axis=1)
    return uv[0] if single else uv


def _backproject(K: np.ndarray, X_FC: np.ndarray, uv: np.ndarray, plane_z: float) -> np.ndarray:
    q = np.asarray(uv, dtype=np.float64)
    single = q.ndim == 1
    q = np.atleast_2d(q)
    if q.shape[-1] != 2:
        raise ValidationError(f"pixels have shape {np.shape(uv)}", field="uv", expected="shape (N, 2) or (2,)")
    d_C = np.stack([(q[:, 0] - K[0, 2]) / K[0, 0], (q[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(q))], axis=1)
    d_F = d_C @ X_FC[:3, :3].T
    o_F = X_FC[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (float(plane_z) - o_F[2]) / d_F[:, 2]
    t = np.where(np.isfinite(t) & (t > 0.0), t, np.nan)
    p = o_F + t[:, None] * d_F
    return p[0] if single else p


@dataclass(frozen=True)
class Workspace:
    """Where object centres may be placed (m, in W): an annulus about the base cut by a box.

    The default is the Panda's comfortable table workspace: 0.30..0.75 m from the base, x >= 0.25,
    |y| <= 0.45.
    """

    r_min: float = 0.30
    r_max: float = 0.75
    x_min: float = 0.25
    y_abs_max: float = 0.45

    def __post_init__(self) -> None:
        where = "workspace: "
        for f in ("r_min", "r_max", "x_min", "y_abs_max"):
            object.__setattr__(self, f, _finite_float(getattr(self, f), f, where))
        if not 0.0 <= self.r_min < self.r_max:
            raise ValidationError(f"{where}r_min = {self.r_min}, r_max = {self.r_max}", field="r_max",
                                  expected="0 <= r_min < r_max")
        if self.y_abs_max <= 0.0 or self.x_min >= self.r_max:
            raise ValidationError(f"{where}x_min = {self.x_min}, y_abs_max = {self.y_abs_max}",
                                  field="y_abs_max", expected="y_abs_max > 0 and x_min < r_max")

    def contains(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Whether points (x, y) (m, any matching shapes) lie in the workspace; bool array."""
        r = np.hypot(x, y)
        return (r >= self.r_min) & (r <= self.r_max) & (np.asarray(x) >= self.x_min) & (np.abs(y) <= self.y_abs_max)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True, eq=False)
class Scene:
    """A table, the objects on it and the camera that sees them.

    Attributes:
        table: the table (top at z = 0 of W).
        objects: placed objects, unique names.
        camera: intrinsics and hand-eye calibration ``X_BC``.
        X_WB: pose of the robot base in W (4x4, identity by default: W = B).
    """

    table: Table = field(default_factory=Table)
    objects: tuple[SceneObject, ...] = ()
    camera: Camera = field(default_factory=Camera)
    X_WB: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        if not isinstance(self.table, Table):
            raise ValidationError(f"table is {type(self.table).__name__}", field="table", expected="a Table")
        if not isinstance(self.camera, Camera):
            raise ValidationError(f"camera is {type(self.camera).__name__}", field="camera", expected="a Camera")
        objs = tuple(self.objects)
        seen: set[str] = set()
        for i, o in enumerate(objs):
            if not isinstance(o, SceneObject):
                raise ValidationError(f"objects[{i}] is {type(o).__name__}", field=f"objects[{i}]",
                                      expected="a SceneObject")
            if o.name in seen:
                raise ValidationError(f"two objects are named {o.name!r}", field=f"objects[{i}].spec.name",
                                      expected="unique object names")
            seen.add(o.name)
        object.__setattr__(self, "objects", objs)
        object.__setattr__(self, "X_WB", _pose(self.X_WB, "X_WB", "scene: "))

    # frames ------------------------------------------------------------------------------------------------
    @property
    def X_WC(self) -> np.ndarray:
        """Pose of the camera in W: ``X_WB @ camera.X_BC`` (4x4)."""
        return self.X_WB @ self.camera.X_BC

    def project(self, p_W: np.ndarray) -> np.ndarray:
        """Project points given in W (m, (N, 3) or (3,)) to pixels ((N, 2) or (2,)); NaN behind the camera."""
        return _project(self.camera.K, np.linalg.inv(self.X_WC), p_W)

    def backproject(self, uv: np.ndarray, plane_z: float = 0.0) -> np.ndarray:
        """Pixels ((N, 2) or (2,)) to points (m, in W) on the plane z = ``plane_z`` of W (0: the table top)."""
        return _backproject(self.camera.K, self.X_WC, uv, plane_z)

    # objects -----------------------------------------------------------------------------------------------
    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def object(self, name: str) -> SceneObject:
        """The object called ``name``."""
        for o in self.objects:
            if o.name == name:
                return o
        raise ValidationError(f"no object named {name!r} in the scene", field="name",
                              expected=f"one of {', '.join(self.object_names) or '(no objects)'}")

    def with_object_pose(self, name: str, x: float, y: float, yaw: float) -> Scene:
        """A new scene with object ``name`` moved to (x, y) m and ``yaw`` rad; everything else unchanged."""
        self.object(name)
        objs = tuple(dataclasses.replace(o, x=x, y=y, yaw=yaw) if o.name == name else o for o in self.objects)
        return dataclasses.replace(self, objects=objs)

    def overlapping_pairs(self, clearance: float = 0.0) -> list[tuple[str, str]]:
        """Pairs of objects whose footprint circles are closer than ``clearance`` (m)."""
        out = []
        for i, a in enumerate(self.objects):
            for b in self.objects[i + 1:]:
                if math.hypot(a.x - b.x, a.y - b.y) < a.spec.footprint_radius + b.spec.footprint_radius + clearance:
                    out.append((a.name, b.name))
        return out

    # serialisation -----------------------------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scene):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(self.to_json())

    def to_dict(self) -> dict[str, Any]:
        return {"format": SCENE_FORMAT, "version": SCENE_VERSION, "table": self.table.to_dict(),
                "objects": [o.to_dict() for o in self.objects], "camera": self.camera.to_dict(),
                "X_WB": _pose_to_list(self.X_WB)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, file: str | Path | None = None) -> Scene:
        """Build a scene from :meth:`to_dict` output. Errors name the field (e.g. ``objects[2].spec``)."""
        if not isinstance(d, Mapping):
            raise ValidationError("a scene is not a mapping", file=file, field="scene", expected="a JSON object")
        fmt = d.get("format", SCENE_FORMAT)
        if fmt != SCENE_FORMAT or d.get("version", SCENE_VERSION) != SCENE_VERSION:
            raise ValidationError(f"format {fmt!r} version {d.get('version')!r}", file=file, field="format",
                                  expected=f"{SCENE_FORMAT!r} version {SCENE_VERSION}")
        current = "table"
        try:
            table = Table.from_dict(d.get("table", {}))
            raw = d.get("objects", [])
            current = "objects"
            if not isinstance(raw, (list, tuple)):
                raise ValidationError("objects is not a list", expected="a list of objects")
            objs = []
            for i, od in enumerate(raw):
                current = f"objects[{i}]"
                objs.append(SceneObject.from_dict(od))
            current = "camera"
            camera = Camera.from_dict(d["camera"]) if "camera" in d else Camera()
            current = ""
            return cls(table=table, objects=tuple(objs), camera=camera, X_WB=d.get("X_WB", np.eye(4)))
        except ValidationError as e:
            if not current:  # scene-level field (X_WB, duplicate names) already names itself
                raise ValidationError(e.message, file=file, field=e.field, expected=e.expected) from None
            raise _prefixed(e, current, file) from None

    def to_json(self, indent: int | None = 2) -> str:
        """JSON text (floats written with full precision: the round trip is exact)."""
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_json(cls, text: str, *, file: str | Path | None = None) -> Scene:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValidationError(f"not valid JSON: {e}", file=file, field="scene", expected="a JSON object") from None
        return cls.from_dict(d, file=file)

    def save(self, path: str | Path) -> Path:
        """Write the scene as JSON to ``path``; returns the path."""
        p = Path(path)
        p.write_text(self.to_json() + "\n", encoding="utf-8")
        return p

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as e:
            raise ValidationError(f"cannot read scene: {e.strerror}", file=p, field="scene",
                                  expected="a readable JSON scene file") from None
        return cls.from_json(text, file=p)


# ---------------------------------------------------------------------------------------------------------
# distractor library
# ---------------------------------------------------------------------------------------------------------

_HALF = (-math.pi / 2, math.pi / 2)
_FULL = (-math.pi, math.pi)

#: Household clutter for the "com" (complex) scenario: distinct shapes, colours and textures, unrelated to
#: the tasks. Every entry has its own photo texture, so no two look alike or match each other.
DISTRACTOR_LIBRARY: tuple[ObjectSpec, ...] = (
    ObjectSpec("red_mug", "composite", (), 0.30, (0.85, 0.2, 0.15), "coffee", parts=(
        Part("cylinder", (0.040, 0.095), color=(0.9, 0.35, 0.3), texture="coffee"),
        Part("box", (0.030, 0.012, 0.060), xyz=(0.052, 0.0, 0.018), color=(0.85, 0.25, 0.2), texture="plain"),
    ), category="distractor"),
    ObjectSpec("soda_can", "cylinder", (0.033, 0.122), 0.35, (0.9, 0.9, 0.95), "coins_silver",
               category="distractor"),
    ObjectSpec("blue_book", "box", (0.21, 0.15, 0.035), 0.45, (0.6, 0.7, 1.0), "astronaut_suit",
               category="distractor"),
    ObjectSpec("green_book", "box", (0.18, 0.125, 0.028), 0.35, (0.7, 1.0, 0.7), "chelsea", category="distractor"),
    ObjectSpec("cereal_box", "box", (0.16, 0.06, 0.22), 0.40, (1.0, 0.95, 0.8), "rocket", category="distractor"),
    ObjectSpec("orange", "cylinder", (0.038, 0.070), 0.18, (1.0, 0.6, 0.2), "sponge", category="distractor",
               yaw_range=_FULL),
    ObjectSpec("green_apple", "cylinder", (0.040, 0.075), 0.20, (0.6, 0.95, 0.4), "grass", category="distractor"),
    ObjectSpec("water_bottle", "composite", (), 0.55, (0.7, 0.85, 1.0), "gravel_blue", parts=(
        Part("cylinder", (0.034, 0.19), color=(0.75, 0.9, 1.0), texture="gravel_blue"),
        Part("cylinder", (0.016, 0.045), xyz=(0.0, 0.0, 0.19), color=(0.95, 0.95, 0.95), texture="plain"),
    ), category="distractor"),
    ObjectSpec("tissue_box", "box", (0.22, 0.115, 0.09), 0.15, (1.0, 1.0, 1.0), "ihc_b", category="distractor"),
    ObjectSpec("notebook", "box", (0.24, 0.17, 0.012), 0.30, (1.0, 1.0, 1.0), "text_note", category="distractor"),
    ObjectSpec("tape_roll", "composite", (), 0.12, (0.95, 0.95, 0.9), "moon", parts=(
        Part("cylinder", (0.050, 0.048), color=(0.95, 0.95, 0.9), texture="moon"),
        Part("cylinder", (0.020, 0.050), color=(0.55, 0.4, 0.25), texture="cardboard"),
    ), category="distractor"),
    ObjectSpec("pen_holder", "composite", (), 0.40, (0.3, 0.3, 0.35), "brick_grey", parts=(
        Part("box", (0.14, 0.08, 0.03), color=(0.5, 0.5, 0.55), texture="brick_grey"),
        Part("cylinder", (0.025, 0.11), xyz=(-0.035, 0.0, 0.03), color=(0.3, 0.3, 0.4), texture="metal"),
        Part("cylinder", (0.018, 0.14), xyz=(0.040, 0.01, 0.03), rpy=(0.0, 0.0, 0.0), color=(0.9, 0.8, 0.2),
             texture="plain"),
    ), category="distractor"),
    ObjectSpec("jam_jar", "composite", (), 0.45, (0.8, 0.3, 0.4), "ihc", parts=(
        Part("cylinder", (0.042, 0.10), color=(0.85, 0.5, 0.55), texture="ihc"),
        Part("cylinder", (0.044, 0.018), xyz=(0.0, 0.0, 0.10), color=(0.9, 0.8, 0.3), texture="metal"),
    ), category="distractor"),
    ObjectSpec("photo_frame", "composite", (), 0.35, (0.4, 0.25, 0.15), "motorcycle_b", parts=(
        Part("box", (0.14, 0.03, 0.012), color=(0.45, 0.3, 0.2), texture="wood_dark"),
        Part("box", (0.13, 0.008, 0.10), xyz=(0.0, 0.005, 0.008), rpy=(-0.35, 0.0, 0.0), color=(1.0, 1.0, 1.0),
             texture="motorcycle_b"),
    ), category="distractor"),
    ObjectSpec("toy_blocks", "composite", (), 0.25, (0.9, 0.5, 0.2), "hubble_b", parts=(
        Part("box", (0.07, 0.07, 0.05), color=(1.0, 0.8, 0.5), texture="hubble_b"),
        Part("box", (0.05, 0.05, 0.045), xyz=(0.0, 0.0, 0.05), rpy=(0.0, 0.0, 0.6), color=(0.6, 0.8, 1.0),
             texture="retina"),
    ), category="distractor"),
)


# ---------------------------------------------------------------------------------------------------------
# layout sampling
# ---------------------------------------------------------------------------------------------------------

_BATCH = 64
# Generic part materials that distractors may share with task objects without looking alike.
_SHAREABLE_TEXTURES = frozenset({"plain", "metal", "wood_dark", "cardboard"})


def _place_one(spec: ObjectSpec, placed: list[tuple[float, float, float]], rng: np.random.Generator,
               ws: Workspace, table: Table, clearance: float, max_tries: int,
               reachable: Callable[[ObjectSpec, float, float, float], bool] | None,
               ) -> tuple[float, float, float] | None:
    """Try up to ``max_tries`` random poses for ``spec``; return (x, y, yaw) or None."""
    r = spec.footprint_radius
    x_lo, x_hi = ws.x_min, ws.r_max
    y_lo, y_hi = -ws.y_abs_max, ws.y_abs_max
    tx0, tx1, ty0, ty1 = table.bounds_xy
    P = np.array(placed, dtype=np.float64).reshape(-1, 3)
    tries = 0
    while tries < max_tries:
        n = min(_BATCH, max_tries - tries)
        xs = rng.uniform(x_lo, x_hi, n)
        ys = rng.uniform(y_lo, y_hi, n)
        yaws = rng.uniform(spec.yaw_range[0], spec.yaw_range[1], n)
        ok = ws.contains(xs, ys)
        ok &= (xs - r >= tx0) & (xs + r <= tx1) & (ys - r >= ty0) & (ys + r <= ty1)
        if len(P):
            dist = np.hypot(xs[:, None] - P[None, :, 0], ys[:, None] - P[None, :, 1])
            ok &= np.all(dist >= r + P[None, :, 2] + clearance, axis=1)
        for k in range(n):
            tries += 1
            if not ok[k]:
                continue
            x, y, yaw = float(xs[k]), float(ys[k]), float(yaws[k])
            if reachable is not None and not reachable(spec, x, y, yaw):
                continue
            return x, y, yaw
    return None


def sample_layout(
    task_objects: Sequence[ObjectSpec],
    scenario: str,
    rng: np.random.Generator,
    *,
    distractors: int | Sequence[ObjectSpec] | None = None,
    reachable: Callable[[ObjectSpec, float, float, float], bool] | None = None,
    fixed: Mapping[str, tuple[float, float, float]] | None = None,
    max_tries: int = 2000,
    restarts: int = 10,
    clearance: float = 0.03,
    workspace: Workspace | None = None,
    table: Table | None = None,
    camera: Camera | None = None,
) -> Scene:
    """Sample a random, collision-free table layout.

    Object centres are drawn uniformly in the workspace (default: 0.30..0.75 m from the base, x >= 0.25 m,
    |y| <= 0.45 m), yaw uniformly in each object's ``yaw_range``; footprint circles keep at least
    ``clearance`` (m) between them and lie on the table. Objects are placed largest first; when one cannot be
    placed in ``max_tries`` draws the whole layout is restarted (up to ``restarts`` times).

    Args:
        task_objects: the objects the task acts on (always placed; the scene lists them first, in order).
        scenario: "sim" — only the task objects; "com" — plus 3..6 distractors from
            :data:`DISTRACTOR_LIBRARY` (those sharing a name or a non-generic texture with a task object are
            skipped, so clutter never looks like a task object).
        rng: the only source of randomness; the same generator state gives the same scene.
        distractors: "com" only: an int (how many, drawn from the library) or explicit specs; None draws
            3..6 at random.
        reachable: optional check ``(spec, x, y, yaw) -> bool`` (e.g. robot IK for a grasp), applied to task
            objects; a pose it rejects is resampled.
        fixed: task-object name -> (x, y, yaw) for objects whose pose is prescribed (not checked against the
            workspace or ``reachable``, but others keep clear of them).
        max_tries: pose draws per object per attempt.
        restarts: whole-layout retries after a failure.
        clearance: minimum gap between footprint circles, m.
        workspace, table, camera: defaults are :class:`Workspace`, :class:`Table`, :meth:`Camera.default`.

    Returns:
        A :class:`Scene` with ``X_WB`` = identity.

    Raises:
        ValidationError: bad arguments, or an object that could not be placed (named, with the tries made).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"rng is {type(rng).__name__}", field="rng", expected="a numpy.random.Generator")
    _check_str(scenario, "scenario", "", SCENARIOS)
    ws = workspace or Workspace()
    table = table or Table()
    camera = camera or Camera.default()
    fixed = dict(fixed or {})
    clearance = _finite_float(clearance, "clearance", "")
    if clearance < 0.0:
        raise ValidationError(f"clearance is {clearance}", field="clearance", expected=">= 0 m")
    if int(max_tries) < 1 or int(restarts) < 0:
        raise ValidationError(f"max_tries = {max_tries}, restarts = {restarts}", field="max_tries",
                              expected="max_tries >= 1 and restarts >= 0")
    tasks = list(task_objects)
    names = [s.name for s in tasks]
    for i, s in enumerate(tasks):
        if not isinstance(s, ObjectSpec):
            raise ValidationError(f"task_objects[{i}] is {type(s).__name__}", field=f"task_objects[{i}]",
                                  expected="an ObjectSpec")
    if len(set(names)) != len(names):
        raise ValidationError(f"task object names repeat: {names}", field="task_objects", expected="unique names")
    for n in fixed:
        if n not in names:
            raise ValidationError(f"fixed pose for unknown object {n!r}", field="fixed",
                                  expected=f"names among the task objects: {', '.join(names)}")

    # distractors
    extra: list[ObjectSpec] = []
    if scenario == "sim":
        if distractors not in (None, 0) and not (isinstance(distractors, Sequence) and len(distractors) == 0):
            raise ValidationError("scenario 'sim' has only the task objects", field="distractors",
                                  expected="None or 0 for 'sim' (use scenario 'com' for clutter)")
    else:
        used_tex: set[str] = set().union(*(s.textures for s in tasks)) if tasks else set()
        pool = [s for s in DISTRACTOR_LIBRARY
                if s.name not in names and not ((s.textures - _SHAREABLE_TEXTURES) & used_tex)]
        if distractors is None or isinstance(distractors, (int, np.integer)):
            k = int(rng.integers(3, 7)) if distractors is None else int(distractors)
            if not 0 <= k <= len(pool):
                raise ValidationError(f"{k} distractors requested, {len(pool)} available", field="distractors",
                                      expected=f"0..{len(pool)} (library entries not sharing a name or texture "
                                               "with a task object)")
            idx = rng.choice(len(pool), size=k, replace=False)
            extra = [pool[int(i)] for i in idx]
        else:
            extra = list(distractors)
            for i, s in enumerate(extra):
                if not isinstance(s, ObjectSpec):
                    raise ValidationError(f"distractors[{i}] is {type(s).__name__}", field=f"distractors[{i}]",
                                          expected="an ObjectSpec")
            dn = [s.name for s in extra]
            if len(set(dn + names)) != len(dn) + len(names):
                raise ValidationError(f"distractor names {dn} repeat or clash with task objects {names}",
                                      field="distractors", expected="unique names")

    # an object that cannot fit anywhere: fail fast
    for s in tasks + extra:
        if s.name in fixed:
            continue
        r = s.footprint_radius
        if 2 * r > min(table.size) or r > ws.r_max:
            raise ValidationError(f"object {s.name!r} (footprint radius {r:.3f} m) cannot fit in the workspace",
                                  field="task_objects", expected="objects smaller than the workspace")

    fixed_placed: dict[str, tuple[float, float, float]] = {}
    for n, pose in fixed.items():
        x, y, yaw = _float_tuple(pose, 3, "fixed", f"object '{n}': ", what="(x, y, yaw)")
        spec = tasks[names.index(n)]
        for m, (x2, y2, _) in fixed_placed.items():
            r2 = tasks[names.index(m)].footprint_radius
            if math.hypot(x - x2, y - y2) < spec.footprint_radius + r2 + clearance:
                raise ValidationError(f"fixed poses of {n!r} and {m!r} overlap", field="fixed",
                                      expected=f"footprints at least {clearance} m apart")
        fixed_placed[n] = (x, y, yaw)

    # order: task objects (largest first), then distractors (largest first)
    free_tasks = sorted((s for s in tasks if s.name not in fixed), key=lambda s: -s.footprint_radius)
    order = [(s, True) for s in free_tasks] + [(s, False) for s in sorted(extra, key=lambda s: -s.footprint_radius)]
    last_fail: ObjectSpec | None = None
    for attempt in range(int(restarts) + 1):
        poses = dict(fixed_placed)
        placed = [(x, y, tasks[names.index(n)].footprint_radius) for n, (x, y, _) in fixed_placed.items()]
        for spec, is_task in order:
            pose = _place_one(spec, placed, rng, ws, table, clearance, int(max_tries),
                              reachable if is_task else None)
            if pose is None:
                last_fail = spec
                logger.debug("layout attempt %d: %r could not be placed", attempt, spec.name)
                break
            poses[spec.name] = pose
            placed.append((pose[0], pose[1], spec.footprint_radius))
        else:
            objs = [SceneObject(s, *poses[s.name]) for s in tasks] + [SceneObject(s, *poses[s.name]) for s in extra]
            logger.info("sampled %s layout: %d task objects, %d distractors (attempt %d)", scenario, len(tasks),
                        len(extra), attempt + 1)
            return Scene(table=table, objects=tuple(objs), camera=camera, X_WB=np.eye(4))
    assert last_fail is not None
    total = int(max_tries) * (int(restarts) + 1)
    raise ValidationError(
        f"could not place object {last_fail.name!r} (footprint radius {last_fail.footprint_radius:.3f} m) after "
        f"{int(max_tries)} tries in each of {int(restarts) + 1} attempts ({total} draws)",
        field="task_objects" if last_fail in tasks else "distractors",
        expected=f"a layout with >= {clearance} m between footprints inside the workspace"
                 + (" that the reachability check accepts" if reachable is not None else ""),
    )
