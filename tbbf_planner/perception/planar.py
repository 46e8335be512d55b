"""Table-plane geometry of a calibrated view: the fitted table plane, rays onto planes parallel to it,
top-down (metric) warps and footprints fitted to a region of such a plane.

Frames: W the world (= robot base) frame, C the camera (OpenCV: z forward, x right, y down). A
:class:`View` is one RGB-D image with the camera that took it (intrinsics ``K`` and the pose ``X_WC``,
the hand-eye calibration). A :class:`TablePlane` is ``height(p) = n . p + d`` for points ``p`` in W, with
``n`` the unit normal pointing up: the table top is height 0 and an object's top face is the plane at its
height. Top-down images map pixel (col, row) to (x, y) = (x0 + col * res, y0 + row * res) of W on such a
plane (x along columns, y along rows; the same mapping in every view, so rotations read the same).
Only numpy at module level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tbbf_planner.camera import Camera

__all__ = ["View", "TablePlane", "Footprint2D", "ray_points", "pixel_areas", "fit_footprint",
           "topdown_homography", "wrap_angle"]


def wrap_angle(a: float, period: float = 2.0 * math.pi) -> float:
    """``a`` wrapped into [-period / 2, period / 2)."""
    return float((a + period / 2.0) % period - period / 2.0)


@dataclass(frozen=True, eq=False)
class View:
    """An RGB-D image and the calibrated camera that took it.

    Attributes:
        rgb: uint8 (H, W, 3).
        depth: float32 (H, W), z in C, m; NaN where the sensor read nothing; None for an RGB-only view.
        camera: intrinsics and the hand-eye calibration.
        X_WB: pose of the robot base in W (identity when W = B).
    """

    rgb: np.ndarray
    depth: np.ndarray | None
    camera: Camera
    X_WB: np.ndarray

    @property
    def X_WC(self) -> np.ndarray:
        return self.X_WB @ self.camera.X_BC

    def rays_W(self, uv: np.ndarray) -> np.ndarray:
        """Directions in W (not normalised; z = 1 in C) of the rays through pixels ``uv`` (N, 2)."""
        cam = self.camera
        d_C = np.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, np.ones(len(uv))], axis=1)
        return d_C @ self.X_WC[:3, :3].T

    def points_W(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) points in W of every pixel's depth reading (NaN where none) and the (H, W) valid mask."""
        cam = self.camera
        H, W = cam.height_px, cam.width_px
        z = self.depth.astype(np.float32)
        valid = np.isfinite(z)
        xs = ((np.arange(W) - cam.cx) / cam.fx).astype(np.float32)
        ys = ((np.arange(H) - cam.cy) / cam.fy).astype(np.float32)
        X = self.X_WC.astype(np.float32)
        p = np.empty((H, W, 3), np.float32)
        for i in range(3):  # p_W = R (x z, y z, z) + t, row by row of R
            p[..., i] = (X[i, 0] * xs[None, :] + X[i, 1] * ys[:, None] + X[i, 2]) * z + X[i, 3]
        return p, valid


@dataclass(frozen=True)
class TablePlane:
    """``height(p) = normal . p + offset`` (m) for points p in W; ``normal`` is the unit upward normal.

    Attributes:
        inlier_fraction: fraction of the sampled depth points within the fit's tolerance.
    """

    normal: tuple[float, float, float]
    offset: float
    inlier_fraction: float = 1.0

    @classmethod
    def horizontal(cls, z0: float = 0.0) -> TablePlane:
        """The plane z = z0 of W."""
        return cls((0.0, 0.0, 1.0), -float(z0))

    def height(self, p_W: np.ndarray) -> np.ndarray:
        return np.asarray(p_W) @ np.asarray(self.normal) + self.offset

    def to_dict(self) -> dict:
        return {"normal": [float(v) for v in self.normal], "offset": float(self.offset),
                "inlier_fraction": float(self.inlier_fraction)}


def ray_points(view: View, plane: TablePlane, uv: np.ndarray, h: float) -> np.ndarray:
    """Points in W where the rays of pixels ``uv`` (N, 2) meet the plane at height ``h`` above ``plane``."""
    n = np.asarray(plane.normal)
    o = view.X_WC[:3, 3]
    r = view.rays_W(np.asarray(uv, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (h - plane.offset - n @ o) / (r @ n)
    s = np.where(np.isfinite(s) & (s > 0.0), s, np.nan)
    return o + s[:, None] * r


def pixel_areas(view: View, plane: TablePlane, uv: np.ndarray, h: float) -> np.ndarray:
    """Area (m^2) each pixel of ``uv`` (N, 2) covers on the plane at height ``h``."""
    uv = np.asarray(uv, dtype=np.float64)
    du = ray_points(view, plane, uv + [0.5, 0.0], h) - ray_points(view, plane, uv - [0.5, 0.0], h)
    dv = ray_points(view, plane, uv + [0.0, 0.5], h) - ray_points(view, plane, uv - [0.0, 0.5], h)
    return np.linalg.norm(np.cross(du, dv), axis=1)


@dataclass(frozen=True)
class Footprint2D:
    """A region of a plane parallel to the table, as perceived: its centroid, axes and fitted shape.

    Attributes:
        x, y: area-weighted centroid in W, m.
        yaw: direction of the major axis (a side of the smallest enclosing rectangle, the one nearest the
            second moments' major axis), rad in [-pi/2, pi/2).
        kind: "box" (a rectangle fits best) or "cylinder" (a disc fits best).
        length, width: m, the rectangle with the region's second moments (box: side lengths along and
            across the major axis; cylinder: the disc's diameter twice).
        radius: m, the disc with the region's second moments (cylinder), else 0.
        area: m^2.
        elongation: major / minor standard deviation (1 for a disc or a square).
    """

    x: float
    y: float
    yaw: float
    kind: str
    length: float
    width: float
    radius: float
    area: float
    elongation: float

    def to_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "yaw": self.yaw, "kind": self.kind, "length": self.length,
                "width": self.width, "radius": self.radius, "area": self.area, "elongation": self.elongation}

    def corners(self) -> np.ndarray:
        """(4, 2) corners of the fitted rectangle (for a cylinder, its bounding square) in W, m."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        a, b = (self.length / 2, self.width / 2) if self.kind == "box" else (self.radius, self.radius)
        loc = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
        return loc @ np.array([[c, s], [-s, c]]) + [self.x, self.y]


#: a near-isotropic region filling less than this fraction of its smallest enclosing rectangle is a disc
#: (a disc fills pi / 4 = 0.785 of its square, a rectangle all of it)
_DISC_FILL = 0.88


def _min_rect(xy: np.ndarray, area: float) -> tuple[float, float]:
    """(fill, angle): ``area`` over the area of the smallest rectangle enclosing the points ``xy`` (grown by
    the mean sample spacing, since the points are pixel centres), and the direction of one of its sides, rad."""
    import cv2

    c = xy.mean(axis=0)
    (_, _), (w, h), ang = cv2.minAreaRect(((xy - c) * 1000.0).astype(np.float32))  # mm: float32 keeps precision
    pad = math.sqrt(area / max(len(xy), 1))
    return area / max((w / 1000.0 + pad) * (h / 1000.0 + pad), 1e-12), math.radians(ang)


def fit_footprint(xy: np.ndarray, w: np.ndarray) -> Footprint2D:
    """The :class:`Footprint2D` of the plane region sampled by points ``xy`` (N, 2) of areas ``w`` (N,).

    A rectangle of sides L, W has second moments L^2 / 12 and W^2 / 12 along its axes; a disc of radius
    r has r^2 / 4 along every axis. The region is a disc when its moments are nearly isotropic and it
    fills clearly less than its smallest enclosing rectangle, else a box. A box's yaw is the side of that
    smallest rectangle nearest the moments' major axis.
    """
    w = np.asarray(w, dtype=np.float64)
    area = float(w.sum())
    c = (xy * w[:, None]).sum(axis=0) / area
    d = xy - c
    cov = (d * w[:, None]).T @ d / area
    evals, evecs = np.linalg.eigh(cov)
    lam_min, lam_max = (max(float(v), 1e-12) for v in evals)
    major = evecs[:, 1]
    yaw = wrap_angle(math.atan2(major[1], major[0]), math.pi)
    length, width = math.sqrt(12.0 * lam_max), math.sqrt(12.0 * lam_min)
    elong = math.sqrt(lam_max / lam_min)
    r = 2.0 * math.sqrt(math.sqrt(lam_max * lam_min))
    fill, side = _min_rect(xy, area)
    is_disc = elong < 1.15 and fill < _DISC_FILL
    # the rectangle's side nearest the major axis: edges fix the direction far better than the moments of
    # a nearly square region (0.2 deg against 1 deg median for a 9 x 7 cm face)
    yaw = wrap_angle(side + (math.pi / 2) * round((yaw - side) / (math.pi / 2)), math.pi)
    if is_disc:
        return Footprint2D(float(c[0]), float(c[1]), 0.0, "cylinder", 2 * r, 2 * r, r, area, elong)
    return Footprint2D(float(c[0]), float(c[1]), yaw, "box", length, width, 0.0, area, elong)


def topdown_homography(view: View, plane: TablePlane, h: float, origin_xy: tuple[float, float],
                       res: float) -> np.ndarray:
    """3x3 homography from top-down pixels (col, row) to image pixels (u, v) for the plane at height
    ``h`` above ``plane``: (col, row) is the point (x0 + col res, y0 + row res) of W on that plane."""
    n = np.asarray(plane.normal)
    # on the plane: z = (h - offset - n_x x - n_y y) / n_z, linear in (x, y)
    a, b, c0 = -n[0] / n[2], -n[1] / n[2], (h - plane.offset) / n[2]
    x0, y0 = origin_xy
    M = np.array([[res, 0.0, x0], [0.0, res, y0], [a * res, b * res, a * x0 + b * y0 + c0], [0.0, 0.0, 1.0]])
    X_CW = np.linalg.inv(view.X_WC)
    P = view.camera.K @ X_CW[:3, :]
    return P @ M
