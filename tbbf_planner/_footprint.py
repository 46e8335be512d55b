"""Footprints of objects on the table plane, and the separating-axis test between them.

A :class:`Footprint` is the region one primitive (box or cylinder) of a placed object covers when projected
on the table plane (xy of W) together with the height range it spans: a disc for an upright cylinder, else
a convex polygon (a box's corners rotated by its yaw, or the convex hull of a tilted primitive's corners
and rims). An object's footprint is the union of its primitives'. Two convex footprints overlap by the
smallest overlap of their projections on the separating axes (edge normals; for a disc, also the axis to
the polygon's nearest vertex); a negative or zero depth means they are apart or touch. Only numpy is
imported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Footprint", "LayoutProblem", "primitive_footprint", "overlap_depth", "outside_depth", "layout_problems"]

_RIM_SAMPLES = 64
# |R[2, 2]| above this: a cylinder's axis counts as vertical (its footprint is a disc).
_UPRIGHT = 1.0 - 1e-9


@dataclass(frozen=True)
class Footprint:
    """The table-plane region of one primitive, in W.

    Attributes:
        center: ``(2,)`` m, the disc's centre (for a polygon, the mean of its vertices).
        radius: m, the disc's radius; 0 for a polygon.
        vertices: ``(k, 2)`` m, the polygon's vertices counter-clockwise, or None for a disc.
        z: (lowest, highest) m above the table plane.
    """

    center: np.ndarray
    radius: float
    vertices: np.ndarray | None
    z: tuple[float, float]


@dataclass(frozen=True)
class LayoutProblem:
    """One finding of :meth:`tbbf_planner.scene.Scene.layout_problems`.

    Attributes:
        kind: ``"off_table"`` (an object's footprint leaves the table top) or ``"overlap"`` (two objects'
            footprints overlap).
        objects: the object name(s), in scene order.
        indices: their indices in ``Scene.objects``.
        depth: m, how far the footprint reaches past the table's edge, or how deep the two overlap.
        message: one sentence saying what is wrong.
        expected: what a valid layout has instead.
    """

    kind: str
    objects: tuple[str, ...]
    indices: tuple[int, ...]
    depth: float
    message: str
    expected: str

    @property
    def field(self) -> str:
        """The scene field the finding is about, e.g. ``objects[2]`` or ``objects[0], objects[1]``."""
        return ", ".join(f"objects[{i}]" for i in self.indices)


def _convex_hull(p: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2D points ``(n, 2)`` (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in np.round(p, 12)})
    if len(pts) <= 2:
        return np.array(pts)

    def half(seq):
        out: list[tuple[float, float]] = []
        for q in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (q[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0])) <= 0.0:
                out.pop()
            out.append(q)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def primitive_footprint(shape: str, size: Sequence[float], X_WP: np.ndarray) -> Footprint:
    """The footprint of a box (``size`` = sx, sy, sz) or cylinder (radius, height) whose frame P (bottom
    face centre, z along the primitive's axis) is posed at ``X_WP`` (4x4) in W."""
    R, p = X_WP[:3, :3], X_WP[:3, 3]
    if shape == "cylinder" and abs(R[2, 2]) > _UPRIGHT:
        r, h = size
        z = (float(p[2]), float(p[2] + R[2, 2] * h))
        return Footprint(p[:2].copy(), float(r), None, (min(z), max(z)))
    if shape == "box":
        sx, sy, sz = size
        xs, ys, zs = np.meshgrid([-sx / 2, sx / 2], [-sy / 2, sy / 2], [0.0, sz], indexing="ij")
        local = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)
    else:  # a tilted cylinder: its two rims, on the circumscribed polygon (conservative)
        r, h = size
        a = np.linspace(0.0, 2.0 * math.pi, _RIM_SAMPLES, endpoint=False)
        rr = r / math.cos(math.pi / _RIM_SAMPLES)
        ring = np.stack([rr * np.cos(a), rr * np.sin(a)], axis=1)
        local = np.concatenate([np.c_[ring, np.zeros(len(a))], np.c_[ring, np.full(len(a), h)]])
    pts = local @ R.T + p
    hull = _convex_hull(pts[:, :2])
    return Footprint(hull.mean(axis=0), 0.0, hull, (float(pts[:, 2].min()), float(pts[:, 2].max())))


def _axes(poly: np.ndarray) -> np.ndarray:
    """Unit outward normals of a counter-clockwise polygon's edges, ``(k, 2)``."""
    e = np.roll(poly, -1, axis=0) - poly
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    norm = np.linalg.norm(n, axis=1)
    return n[norm > 0] / norm[norm > 0, None]


def _extent(fp: Footprint, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of ``fp`` projected on each axis, ``(k,)`` each."""
    if fp.vertices is None:
        c = axes @ fp.center
        return c - fp.radius, c + fp.radius
    proj = fp.vertices @ axes.T
    return proj.min(axis=0), proj.max(axis=0)


def overlap_depth(a: Footprint, b: Footprint) -> float:
    """How deep (m) two footprints overlap on the table plane: the smallest overlap of their projections on
    the separating axes; <= 0 when they are apart or touch. The height ranges are not compared."""
    if a.vertices is None and b.vertices is None:
        return a.radius + b.radius - float(np.linalg.norm(a.center - b.center))
    axes = [_axes(fp.vertices) for fp in (a, b) if fp.vertices is not None and len(fp.vertices) >= 3]
    for disc, poly in ((a, b), (b, a)):
        if disc.vertices is None and poly.vertices is not None:
            d = poly.vertices - disc.center
            v = d[int(np.argmin(np.linalg.norm(d, axis=1)))]
            if np.linalg.norm(v) > 0:
                axes.append((v / np.linalg.norm(v))[None])
    if not axes:
        return 0.0
    ax = np.concatenate(axes)
    lo_a, hi_a = _extent(a, ax)
    lo_b, hi_b = _extent(b, ax)
    return float(np.min(np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b)))


def outside_depth(fp: Footprint, bounds: tuple[float, float, float, float]) -> float:
    """How far (m) ``fp`` reaches past the rectangle ``bounds`` = (x_min, x_max, y_min, y_max); <= 0
    when it lies inside."""
    x0, x1, y0, y1 = bounds
    if fp.vertices is None:
        (cx, cy), r = fp.center, fp.radius
        lo, hi = np.array([cx - r, cy - r]), np.array([cx + r, cy + r])
    else:
        lo, hi = fp.vertices.min(axis=0), fp.vertices.max(axis=0)
    return float(max(x0 - lo[0], y0 - lo[1], hi[0] - x1, hi[1] - y1))


def layout_problems(named: Sequence[tuple[str, Sequence[Footprint]]], bounds: tuple[float, float, float, float],
                    supports: frozenset[frozenset[str]], tolerance: float) -> list[LayoutProblem]:
    """The findings of :meth:`tbbf_planner.scene.Scene.layout_problems` for objects given as (name, the
    footprints of their primitives), in scene order, on a table top ``bounds`` = (x_min, x_max, y_min,
    y_max): footprints reaching past the edge by more than ``tolerance`` (m), then pairs overlapping by
    more than ``tolerance`` where their height ranges meet (except the pairs in ``supports``)."""
    x0, x1, y0, y1 = bounds
    out = []
    for i, (name, fps) in enumerate(named):
        d = max(outside_depth(fp, bounds) for fp in fps)
        if d > tolerance:
            out.append(LayoutProblem(
                "off_table", (name,), (i,), d, f"object {name!r} reaches {d * 100:.1f} cm past the table's edge",
                f"its footprint on the table top, x in [{x0:.3f}, {x1:.3f}] m and y in [{y0:.3f}, {y1:.3f}] m"))
    for i, (name_a, fa) in enumerate(named):
        for j in range(i + 1, len(named)):
            name_b, fb = named[j]
            if frozenset((name_a, name_b)) in supports:
                continue
            d = max((overlap_depth(a, b) for a in fa for b in fb
                     if min(a.z[1], b.z[1]) - max(a.z[0], b.z[0]) > tolerance), default=0.0)
            if d > tolerance:
                out.append(LayoutProblem(
                    "overlap", (name_a, name_b), (i, j), d,
                    f"objects {name_a!r} and {name_b!r} overlap by {d * 100:.1f} cm on the table",
                    f"objects apart (touching is fine, within {tolerance * 1000:.0f} mm); one may rest on another "
                    "only where the task says so"))
    return out
