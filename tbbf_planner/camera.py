"""A pinhole camera fixed in the robot base frame, and the projections of points and pixels.

Frames (Drake monogram notation, SI units, poses as 4x4 homogeneous numpy arrays): B — the robot base;
C — the camera frame, OpenCV convention: z forward along the optical axis, x right, y down in the image.
``Camera.X_BC`` is the eye-to-hand calibration (camera fixed in the base frame). A :class:`Camera` is a
frozen dataclass validated on construction; ``to_dict``/``from_dict`` round-trip exactly through JSON.
Only numpy is imported.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tbbf_planner._validate import check_pose, finite_float, pose_to_list, require
from tbbf_planner.errors import ValidationError

__all__ = ["Camera", "look_at", "project_points", "backproject_to_plane"]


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
            hand-eye calibration. Methods here work in B; :class:`tbbf_planner.scene.Scene` maps W through
            ``Scene.X_WB``.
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
            v = finite_float(getattr(self, f), f, where)
            if v <= 0.0:
                raise ValidationError(f"{where}{f} is {v}", field=f, expected="a focal length > 0 px")
            object.__setattr__(self, f, v)
        for f in ("cx", "cy"):
            object.__setattr__(self, f, finite_float(getattr(self, f), f, where))
        object.__setattr__(self, "X_BC", check_pose(self.X_BC, "X_BC", where))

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

    def project(self, p_B: np.ndarray) -> np.ndarray:
        """Project points given in the base frame into the image.

        Args:
            p_B: positions in B, m, shape (N, 3) or (3,).

        Returns:
            pixel coordinates (u, v) (u right, v down, pixel centres at integers), shape (N, 2) or (2,).
            Points at or behind the camera plane give NaN.
        """
        return project_points(self.K, np.linalg.inv(self.X_BC), p_B)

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
        return backproject_to_plane(self.K, self.X_BC, uv, plane_z)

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
                "cx": self.cx, "cy": self.cy, "X_BC": pose_to_list(self.X_BC)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Camera:
        return cls(**{k: require(d, k, "") for k in ("width_px", "height_px", "fx", "fy", "cx", "cy")},
                   X_BC=require(d, "X_BC", ""))


def project_points(K: np.ndarray, X_CF: np.ndarray, p_F: np.ndarray) -> np.ndarray:
    """Pixels (u, v) of points ``p_F`` given in a frame F ((N, 3) or (3,)), through intrinsics ``K`` and the
    pose ``X_CF`` of F in the camera frame; NaN for points at or behind the camera plane."""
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


def backproject_to_plane(K: np.ndarray, X_FC: np.ndarray, uv: np.ndarray, plane_z: float) -> np.ndarray:
    """Points (in a frame F) where the viewing rays of pixels ``uv`` ((N, 2) or (2,)) meet the plane
    z = ``plane_z`` of F, for a camera posed at ``X_FC``; NaN where a ray is parallel to the plane or meets
    it behind the camera."""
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
