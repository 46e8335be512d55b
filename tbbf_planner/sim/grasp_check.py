"""Whether a parallel-jaw grasp holds: the fingers' closing line against the object's geometry.

At a close event the simulation asks :func:`check_grasp` whether the Franka Hand's two fingertip pads,
closing along the hand's y axis through the TCP (the point between the pads), clamp the object as it
lies in the simulation. The closing line is cast against the object's primitives (boxes and cylinders,
in the object frame O):

* contact: the line through the pad centres must pass through the object (both pads then meet it),
  and the object's width along the line must fit the hand's stroke (``max_opening``);
* tilt: where each pad meets the object, the surface normal must lie within the friction cone of the
  closing line, ``atan(pad_friction)``: a parallel-jaw grip on faces tilted beyond it is squeezed out of
  the fingers. The pads are flat (the Franka Hand's fingertip pads, ``pad_width`` x ``pad_height``), so
  each meets the object first where the object comes nearest it: of a 5 x 5 grid of lines over the pad
  rectangle, the line entering the object first for one pad and leaving it last for the other, and the
  normal there is the contact's. A cylinder gripped off its axis holds while the pad still reaches within
  ``r sin(atan mu)`` of the axis; a block gripped 1 mm inside its end face, its side faces turned 5 deg,
  holds on those side faces though the centre line leaves through the end face at 85 deg (that one line
  had refused a demonstrated foam-block grasp: foam sim 1412).

Reported per grasp (:class:`GraspCheck`): the offset of the object's centre from the closing line
across the pad,
the tilt of the worse contact normal, the miss distance, and the pads' coverage (the share of a 5 x 5
grid of lines over the pad rectangle that meets the object). Only numpy is imported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GraspCheck", "check_grasp"]


@dataclass(frozen=True)
class GraspCheck:
    """The verdict on one grasp.

    Attributes:
        held: whether the grasp holds. reason: why not ("" when held): "contact", "width" or "tilt".
        offset: m, distance of the object's hull centre from the closing line across the pad (along
            the TCP frame's x; along its z is the grasp's height).
        tilt_deg: deg, the larger over the two pads of the angle between the contact normal where the pad
            meets the object first and the closing line (nan without contact).
        tilt_max_deg: deg, the friction cone's half angle it is checked against.
        miss: m, how far the closing line passes outside the object's hull box (0 when it meets it).
        width: m, the object's width along the closing line (nan without contact).
        coverage: share of the pad rectangle whose lines meet the object.
    """

    held: bool
    reason: str
    offset: float
    tilt_deg: float
    tilt_max_deg: float
    miss: float
    width: float
    coverage: float

    def to_dict(self) -> dict:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"held": self.held, "reason": self.reason, "offset": num(self.offset), "tilt_deg": num(self.tilt_deg),
                "tilt_max_deg": num(self.tilt_max_deg), "miss": num(self.miss), "width": num(self.width),
                "coverage": num(self.coverage)}


def _slab(p: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Entry/exit parameters and axes of the line ``p + s d`` through the box ``[lo, hi]`` (None: misses)."""
    s_in, s_out, ax_in, ax_out = -math.inf, math.inf, None, None
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if p[k] < lo[k] or p[k] > hi[k]:
                return None
            continue
        a, b = (lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]
        na = np.zeros(3)
        na[k] = -1.0 if d[k] > 0 else 1.0  # outward normal of the face entered first
        if a > b:
            a, b = b, a
        if a > s_in:
            s_in, ax_in = a, na
        if b < s_out:
            s_out, ax_out = b, -na
    if s_in > s_out:
        return None
    return s_in, s_out, ax_in, ax_out


def _cylinder(p: np.ndarray, d: np.ndarray, r: float, h: float):
    """Entry/exit of the line through the cylinder of radius r, axis z from 0 to h (None: misses)."""
    hits = []
    a = d[0] ** 2 + d[1] ** 2
    if a > 1e-12:
        b = 2 * (p[0] * d[0] + p[1] * d[1])
        c = p[0] ** 2 + p[1] ** 2 - r * r
        disc = b * b - 4 * a * c
        if disc >= 0:
            for s in ((-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)):
                q = p + s * d
                if 0.0 <= q[2] <= h:
                    hits.append((s, np.array([q[0], q[1], 0.0]) / r))
    if abs(d[2]) > 1e-12:
        for z, nz in ((0.0, -1.0), (h, 1.0)):
            s = (z - p[2]) / d[2]
            q = p + s * d
            if q[0] ** 2 + q[1] ** 2 <= r * r:
                hits.append((s, np.array([0.0, 0.0, nz])))
    if len(hits) < 2:
        return None
    hits.sort(key=lambda x: x[0])
    return hits[0][0], hits[-1][0], hits[0][1], hits[-1][1]


def _cast(spec, p_O: np.ndarray, d_O: np.ndarray):
    """The first entry and last exit of the line over the object's primitives: ``(s_in, s_out, n_in, n_out)``
    (outward normals in O), or None."""
    best = None
    for shape, size, X_OP, *_ in spec.primitives():
        X_OP = np.asarray(X_OP, dtype=float)
        R, t = X_OP[:3, :3], X_OP[:3, 3]
        p, d = R.T @ (p_O - t), R.T @ d_O
        if shape == "box":
            half = 0.5 * np.asarray(size[:2], dtype=float)
            hit = _slab(p, d, np.r_[-half, 0.0], np.r_[half, size[2]])
        else:
            hit = _cylinder(p, d, float(size[0]), float(size[1]))
        if hit is None:
            continue
        s_in, s_out, n_in, n_out = hit
        n_in, n_out = R @ n_in, R @ n_out
        if best is None:
            best = [s_in, s_out, n_in, n_out]
        else:
            if s_in < best[0]:
                best[0], best[2] = s_in, n_in
            if s_out > best[1]:
                best[1], best[3] = s_out, n_out
    return best


def check_grasp(spec, X_OE: np.ndarray, *, pad_width: float, pad_height: float, max_opening: float,
                pad_friction: float) -> GraspCheck:
    """Whether the pads closing along the y axis of the TCP frame E (posed ``X_OE`` in the object frame)
    clamp the :class:`~tbbf_planner.scene.ObjectSpec` ``spec`` (module docstring). ``pad_width`` m along
    E's x, ``pad_height`` m along E's z; ``max_opening`` m, the hand's stroke; ``pad_friction`` the
    Coulomb friction between pad and object."""
    X_OE = np.asarray(X_OE, dtype=float)
    p, R = X_OE[:3, 3], X_OE[:3, :3]
    d = R[:, 1]
    hull = spec.hull_points_O()
    lo, hi = hull.min(axis=0), hull.max(axis=0)
    c = 0.5 * (lo + hi)
    offset = abs(float((c - p) @ R[:, 0]))
    tilt_max = math.degrees(math.atan(pad_friction))
    lines = []
    for u in np.linspace(-0.5, 0.5, 5):
        for v in np.linspace(-0.5, 0.5, 5):
            h = _cast(spec, p + u * pad_width * R[:, 0] + v * pad_height * R[:, 2], d)
            if h is not None:
                lines.append(h)
    coverage = len(lines) / 25.0
    hit = _cast(spec, p, d)
    if hit is None:
        box = _slab(p, d, lo, hi)
        miss = 0.0 if box is not None else _miss(p, d, lo, hi)
        return GraspCheck(False, "contact", offset, math.nan, tilt_max, miss, math.nan, coverage)
    s_in, s_out, n_in, n_out = hit
    width = float(s_out - s_in)
    # each flat pad touches first where the object comes nearest it: the line entering first, leaving last
    first = min(lines, key=lambda h: (round(h[0], 9), _tilt(-h[2], d)))
    last = max(lines, key=lambda h: (round(h[1], 9), -_tilt(h[3], d)))
    tilt = max(_tilt(-first[2], d), _tilt(last[3], d))
    if width > max_opening:
        return GraspCheck(False, "width", offset, tilt, tilt_max, 0.0, width, coverage)
    if tilt > tilt_max:
        return GraspCheck(False, "tilt", offset, tilt, tilt_max, 0.0, width, coverage)
    return GraspCheck(True, "", offset, tilt, tilt_max, 0.0, width, coverage)


def _tilt(n: np.ndarray, d: np.ndarray) -> float:
    """deg, the angle between the contact normal ``n`` (turned to face along the closing line) and ``d``."""
    return math.degrees(math.acos(float(np.clip(n @ d, -1.0, 1.0))))


def _miss(p: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """m, the smallest distance between the line ``p + s d`` and the box ``[lo, hi]`` (sampled along the
    line over the box's extent)."""
    span = float(np.linalg.norm(hi - lo)) + float(np.linalg.norm(p - 0.5 * (lo + hi)))
    s = np.linspace(-span, span, 401)
    q = p + s[:, None] * d
    gap = np.maximum(0.0, np.maximum(lo - q, q - hi))
    return float(np.linalg.norm(gap, axis=1).min())
