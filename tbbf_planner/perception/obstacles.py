"""Perceived obstacles made into a layout the planner accepts: overlapping fits merged into one.

The registration fits each candidate of the new image that no prompt names with a box or a disc
(:class:`~tbbf_planner.perception.result.Obstacle`). One object can give several candidates (a bottle's
body and its cap of another colour; two objects that touch), and their fits then overlap on the table,
which a problem's layout check refuses (two solid objects cannot share the table). For the planner an
obstacle is a volume to keep out of, so overlapping fits are merged into the smallest rectangle around
both (``cv2.minAreaRect`` of their corners) as tall as the taller: the merged volume contains every
fitted one, so no collision the separate fits would have caught is lost. Merging repeats until no two
obstacles overlap by more than ``tolerance``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from tbbf_planner._footprint import Footprint, overlap_depth
from tbbf_planner.perception.result import Obstacle

__all__ = ["obstacle_corners", "merge_overlapping"]

log = logging.getLogger(__name__)

_DISC_SAMPLES = 24


def obstacle_corners(fp: dict) -> np.ndarray:
    """``(k, 2)`` m: the fitted footprint's outline on the table (a box's corners counter-clockwise, or a
    disc's rim sampled at :data:`_DISC_SAMPLES` points)."""
    x, y = float(fp["x"]), float(fp["y"])
    if fp.get("kind") == "cylinder":
        a = np.linspace(0.0, 2.0 * math.pi, _DISC_SAMPLES, endpoint=False)
        r = float(fp["radius"])
        return np.c_[x + r * np.cos(a), y + r * np.sin(a)]
    c, s = math.cos(float(fp["yaw"])), math.sin(float(fp["yaw"]))
    hl, hw = float(fp["length"]) / 2.0, float(fp["width"]) / 2.0
    local = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def _footprint(ob: Obstacle) -> Footprint:
    fp = ob.footprint
    z = (0.0, float(ob.height) if np.isfinite(ob.height) else math.inf)
    if fp.get("kind") == "cylinder":
        return Footprint(np.array([fp["x"], fp["y"]], float), float(fp["radius"]), None, z)
    v = obstacle_corners(fp)
    return Footprint(v.mean(axis=0), 0.0, v, z)


def _merged(a: Obstacle, b: Obstacle) -> Obstacle:
    """One box around ``a`` and ``b``: the minimum-area rectangle of their outlines, the taller height."""
    import cv2

    pts = np.vstack([obstacle_corners(a.footprint), obstacle_corners(b.footprint)]).astype(np.float32)
    (cx, cy), (w, h), deg = cv2.minAreaRect(pts)
    length, width, yaw = (w, h, math.radians(deg)) if w >= h else (h, w, math.radians(deg) + math.pi / 2)
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    heights = [v for v in (a.height, b.height) if np.isfinite(v)]
    fp = {"x": float(cx), "y": float(cy), "yaw": yaw, "kind": "box", "length": float(length),
          "width": float(width), "radius": 0.0, "area": float(length * width),
          "elongation": float(length / max(width, 1e-9)),
          "merged_from": sorted({*a.footprint.get("merged_from", [a.candidate]),
                                 *b.footprint.get("merged_from", [b.candidate])})}
    return Obstacle(min(a.candidate, b.candidate), fp, max(heights) if heights else math.nan)


def merge_overlapping(obstacles: Sequence[Obstacle], tolerance: float) -> list[Obstacle]:
    """``obstacles`` with every pair whose footprints overlap by more than ``tolerance`` (m) merged
    (module docstring); order kept by first candidate. The input is not changed."""
    out = list(obstacles)
    changed = True
    while changed:
        changed = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                d = overlap_depth(_footprint(out[i]), _footprint(out[j]))
                if d > tolerance:
                    log.info("perceived obstacles %d and %d overlap by %.1f mm: merged", out[i].candidate,
                             out[j].candidate, d * 1e3)
                    out[i] = _merged(out[i], out[j])
                    del out[j]
                    changed = True
                    break
            if changed:
                break
    return out
