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
* C — the camera frame, OpenCV convention (:class:`tbbf_planner.camera.Camera`, whose ``X_BC`` is the
  eye-to-hand calibration).

Every class is a frozen dataclass validated on construction; ``to_dict``/``from_dict`` round-trip exactly
through JSON. :meth:`Scene.layout_problems` / :meth:`Scene.check_layout` check that the layout makes
physical sense: every object's real footprint (:mod:`tbbf_planner._footprint`) on the table top, no two
overlapping (except an object resting on another where the task says so). This module imports only numpy
(and the package's numpy-only camera, footprints, field validators and texture-name table), so it is cheap
to import.
Random layouts of a task's objects and clutter: :func:`tbbf_planner.data.layouts.sample_layout`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner._footprint import Footprint, LayoutProblem, layout_problems, primitive_footprint
from tbbf_planner._validate import (check_pose, check_str, finite_float, float_tuple, json_seq, pose_to_list,
                                    prefixed, require)
from tbbf_planner.camera import Camera, backproject_to_plane, project_points
from tbbf_planner.errors import ValidationError
from tbbf_planner.textures import TEXTURE_NAMES

__all__ = [
    "SHAPES",
    "PRIMITIVE_SHAPES",
    "SCENARIOS",
    "SCENE_FORMAT",
    "Part",
    "ObjectSpec",
    "SceneObject",
    "Table",
    "Workspace",
    "Scene",
    "Footprint",
    "LayoutProblem",
    "LAYOUT_TOLERANCE",
    "pose_from_xyz_rpy",
    "pose_from_xy_yaw",
]

SHAPES: tuple[str, ...] = ("box", "cylinder", "composite")
PRIMITIVE_SHAPES: tuple[str, ...] = ("box", "cylinder")
SCENARIOS: tuple[str, ...] = ("sim", "com")
SCENE_FORMAT = "tbbf.scene"
SCENE_VERSION = 1

_TWO_PI = 2.0 * math.pi
#: m: how far a footprint may reach past the table's edge, or into another object's, before
#: :meth:`Scene.layout_problems` reports it (objects that merely touch are fine).
LAYOUT_TOLERANCE = 1e-3
# Points sampled on each rim of a cylinder to bound its footprint; divided by cos(pi/N) to stay conservative.
_RIM_SAMPLES = 128


# ---------------------------------------------------------------------------------------------------------
# pose helpers
# ---------------------------------------------------------------------------------------------------------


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
        return float_tuple(size, 3, "size", where, positive=True, what="(sx, sy, sz) > 0 in m for a box")
    if shape == "cylinder":
        return float_tuple(size, 2, "size", where, positive=True, what="(radius, height) > 0 in m for a cylinder")
    vals = float_tuple(size, None, "size", where)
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
        texture: a name from :data:`tbbf_planner.textures.TEXTURE_NAMES`.
    """

    shape: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    texture: str = "plain"

    def __post_init__(self) -> None:
        where = "part: "
        check_str(self.shape, "shape", where, PRIMITIVE_SHAPES)
        object.__setattr__(self, "size", _check_size(self.shape, self.size, where))
        object.__setattr__(self, "xyz", float_tuple(self.xyz, 3, "xyz", where, what="(x, y, z) in m"))
        object.__setattr__(self, "rpy", float_tuple(self.rpy, 3, "rpy", where, what="(roll, pitch, yaw) in rad"))
        object.__setattr__(self, "color", float_tuple(self.color, 3, "color", where, lo=0.0, hi=1.0,
                                                       what="(r, g, b) in 0..1"))
        check_str(self.texture, "texture", where, TEXTURE_NAMES)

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
        return cls(shape=require(d, "shape", ""), size=json_seq(require(d, "size", "")),
                   xyz=json_seq(d.get("xyz", (0.0, 0.0, 0.0))), rpy=json_seq(d.get("rpy", (0.0, 0.0, 0.0))),
                   color=json_seq(d.get("color", (0.8, 0.8, 0.8))), texture=d.get("texture", "plain"))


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
        check_str(self.name, "name", "object: ")
        where = f"object '{self.name}': "
        for fld, what in (("contact_modulus", "a modulus > 0 in Pa, or null"),
                          ("friction", "a friction coefficient > 0, or null")):
            v = getattr(self, fld)
            if v is not None:
                e = finite_float(v, fld, where)
                if e <= 0.0:
                    raise ValidationError(f"{where}{fld} is {e}", field=fld, expected=what)
                object.__setattr__(self, fld, e)
        check_str(self.shape, "shape", where, SHAPES)
        object.__setattr__(self, "size", _check_size(self.shape, self.size, where))
        mass = finite_float(self.mass, "mass", where)
        if mass <= 0.0:
            raise ValidationError(f"{where}mass is {mass}", field="mass", expected="a mass > 0 in kg")
        object.__setattr__(self, "mass", mass)
        object.__setattr__(self, "color", float_tuple(self.color, 3, "color", where, lo=0.0, hi=1.0,
                                                       what="(r, g, b) in 0..1"))
        check_str(self.texture, "texture", where, TEXTURE_NAMES)
        check_str(self.category, "category", where)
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
        yr = float_tuple(self.yaw_range, 2, "yaw_range", where, what="(lo, hi) rad with lo <= hi <= lo + 2 pi")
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
                raise prefixed(e, f"parts[{i}]") from None
        return cls(name=require(d, "name", ""), shape=require(d, "shape", ""),
                   size=json_seq(require(d, "size", "")), mass=require(d, "mass", ""),
                   color=json_seq(d.get("color", (0.8, 0.8, 0.8))), texture=d.get("texture", "plain"),
                   parts=tuple(parts), category=d.get("category", "object"),
                   yaw_range=json_seq(d.get("yaw_range", (-math.pi, math.pi))),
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
            object.__setattr__(self, f, finite_float(getattr(self, f), f, where))

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def X_WO(self) -> np.ndarray:
        """Pose of the object frame O in W (4x4)."""
        return pose_from_xy_yaw(self.x, self.y, self.yaw)

    def footprints(self) -> tuple[Footprint, ...]:
        """The footprint on the table plane of each primitive of the object, in W."""
        X_WO = self.X_WO
        return tuple(primitive_footprint(shape, size, X_WO @ X_OP)
                     for shape, size, X_OP, _, _ in self.spec.primitives())

    def to_dict(self) -> dict[str, Any]:
        return {"spec": self.spec.to_dict(), "x": self.x, "y": self.y, "yaw": self.yaw}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SceneObject:
        try:
            spec = ObjectSpec.from_dict(require(d, "spec", ""))
        except ValidationError as e:
            raise e if e.field == "spec" else prefixed(e, "spec") from None
        return cls(spec=spec, x=require(d, "x", ""), y=require(d, "y", ""), yaw=require(d, "yaw", ""))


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
        object.__setattr__(self, "size", float_tuple(self.size, 2, "size", where, positive=True,
                                                      what="(length_x, width_y) > 0 in m"))
        object.__setattr__(self, "center_xy", float_tuple(self.center_xy, 2, "center_xy", where,
                                                           what="(x, y) in m"))
        hb = finite_float(self.height_below, "height_below", where)
        if hb <= 0.0:
            raise ValidationError(f"{where}height_below is {hb}", field="height_below", expected="> 0 m")
        object.__setattr__(self, "height_below", hb)
        object.__setattr__(self, "color", float_tuple(self.color, 3, "color", where, lo=0.0, hi=1.0,
                                                       what="(r, g, b) in 0..1"))
        check_str(self.texture, "texture", where, TEXTURE_NAMES)
        check_str(self.floor_texture, "floor_texture", where, TEXTURE_NAMES)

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
        return cls(size=json_seq(d.get("size", default.size)),
                   center_xy=json_seq(d.get("center_xy", default.center_xy)),
                   height_below=d.get("height_below", default.height_below),
                   color=json_seq(d.get("color", default.color)), texture=d.get("texture", default.texture),
                   floor_texture=d.get("floor_texture", default.floor_texture))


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
            object.__setattr__(self, f, finite_float(getattr(self, f), f, where))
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
        object.__setattr__(self, "X_WB", check_pose(self.X_WB, "X_WB", "scene: "))

    # frames ------------------------------------------------------------------------------------------------
    @property
    def X_WC(self) -> np.ndarray:
        """Pose of the camera in W: ``X_WB @ camera.X_BC`` (4x4)."""
        return self.X_WB @ self.camera.X_BC

    def project(self, p_W: np.ndarray) -> np.ndarray:
        """Project points given in W (m, (N, 3) or (3,)) to pixels ((N, 2) or (2,)); NaN behind the camera."""
        return project_points(self.camera.K, np.linalg.inv(self.X_WC), p_W)

    def backproject(self, uv: np.ndarray, plane_z: float = 0.0) -> np.ndarray:
        """Pixels ((N, 2) or (2,)) to points (m, in W) on the plane z = ``plane_z`` of W (0: the table top)."""
        return backproject_to_plane(self.camera.K, self.X_WC, uv, plane_z)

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

    def layout_problems(self, supports: Iterable[tuple[str, str]] = (), *,
                        tolerance: float = LAYOUT_TOLERANCE) -> list[LayoutProblem]:
        """What makes the layout physically impossible: objects whose footprint (box corners rotated by the
        yaw, a cylinder's disc, a composite's parts) reaches past the table top's edge, and pairs of objects
        whose footprints overlap where their heights meet; each by more than ``tolerance`` m.

        Args:
            supports: pairs ``(upper, lower)`` of objects the task lets rest one on the other (their
                overlap is allowed, no other): :func:`tbbf_planner.data.supports.task_supports`.
            tolerance: m; objects that touch (or overlap by less) are fine.
        """
        allowed = frozenset(frozenset(p) for p in supports)
        return layout_problems([(o.name, o.footprints()) for o in self.objects], self.table.bounds_xy, allowed,
                               tolerance)

    def check_layout(self, supports: Iterable[tuple[str, str]] = (), *, file: str | Path | None = None,
                     tolerance: float = LAYOUT_TOLERANCE) -> Scene:
        """``self`` if :meth:`layout_problems` finds nothing, else a :class:`ValidationError` naming ``file``,
        the object (``objects[2]``) and what was expected; it lists every finding."""
        found = self.layout_problems(supports, tolerance=tolerance)
        if found:
            first = found[0]
            more = "".join(f"; {p.message}" for p in found[1:])
            raise ValidationError(first.message + more, file=file, field=first.field, expected=first.expected)
        return self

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
                "X_WB": pose_to_list(self.X_WB)}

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
            raise prefixed(e, current, file) from None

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
