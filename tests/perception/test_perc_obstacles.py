"""Overlapping perceived obstacles are merged into one box that contains both (perception/obstacles.py)."""

import math

import numpy as np

from tbbf_planner._footprint import Footprint, overlap_depth
from tbbf_planner.perception.obstacles import merge_overlapping, obstacle_corners
from tbbf_planner.perception.result import Obstacle


def _box(cand, x, y, yaw, length, width, h):
    return Obstacle(cand, {"x": x, "y": y, "yaw": yaw, "kind": "box", "length": length, "width": width,
                           "radius": 0.0}, h)


def _disc(cand, x, y, r, h):
    return Obstacle(cand, {"x": x, "y": y, "yaw": 0.0, "kind": "cylinder", "length": 2 * r, "width": 2 * r,
                           "radius": r}, h)


def _inside(points, box_fp, tol=1e-6):
    """Every point within the merged box (in its own frame)."""
    c, s = math.cos(box_fp["yaw"]), math.sin(box_fp["yaw"])
    d = np.asarray(points) - [box_fp["x"], box_fp["y"]]
    u, v = d @ [c, s], d @ [-s, c]
    return bool(np.all(np.abs(u) <= box_fp["length"] / 2 + tol) and np.all(np.abs(v) <= box_fp["width"] / 2 + tol))


def test_a_bottle_and_its_cap_become_one_obstacle_containing_both():
    body, cap, far = _box(2, 0.389, 0.414, 1.32, 0.071, 0.047, 0.19), _disc(9, 0.381, 0.418, 0.016, 0.235), \
        _box(0, 0.595, 0.025, -1.41, 0.22, 0.116, 0.09)
    out = merge_overlapping([body, cap, far], 0.001)
    assert len(out) == 2 and out[1] is far
    m = out[0]
    assert m.candidate == 2 and m.height == 0.235 and m.footprint["merged_from"] == [2, 9]
    assert _inside(obstacle_corners(body.footprint), m.footprint)
    assert _inside(obstacle_corners(cap.footprint), m.footprint)
    assert m.footprint["length"] >= m.footprint["width"]


def test_chains_merge_until_nothing_overlaps_and_apart_obstacles_stay():
    a, b, c = _box(4, 0.428, -0.405, -1.46, 0.129, 0.064, 0.03), _box(6, 0.420, -0.440, -1.54, 0.092, 0.043, 0.14), \
        _disc(8, 0.403, -0.374, 0.0185, 0.17)
    apart = [_disc(1, 0.3, 0.3, 0.03, 0.1), _box(3, 0.5, 0.3, 0.0, 0.05, 0.05, 0.1)]
    out = merge_overlapping([a, b, c] + apart, 0.001)
    assert [o.candidate for o in out] == [4, 1, 3]
    assert out[1:] == apart
    fps = [Footprint(np.mean(obstacle_corners(o.footprint), axis=0), 0.0, obstacle_corners(o.footprint), (0, 1))
           for o in out]
    assert all(overlap_depth(fps[i], fps[j]) <= 0.001 for i in range(3) for j in range(i + 1, 3))
    for o in (a, b, c):
        assert _inside(obstacle_corners(o.footprint), out[0].footprint)
