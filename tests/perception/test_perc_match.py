"""Matching pieces with known answers: the top-down homography, the rigid RANSAC, footprint fits."""

import math

import numpy as np
import pytest

from tbbf_planner.camera import Camera
from tbbf_planner.perception.match import ransac_rigid
from tbbf_planner.perception.planar import TablePlane, View, fit_footprint, topdown_homography


def test_topdown_homography_maps_plane_points_to_their_pixels():
    cam = Camera.default()
    view = View(np.zeros((480, 640, 3), np.uint8), None, cam, np.eye(4))
    plane = TablePlane((0.0, 0.0, 1.0), -0.0)
    H = topdown_homography(view, plane, 0.05, (0.3, -0.2), 0.002)
    col_row = np.array([[0.0, 0.0], [100.0, 40.0], [250.0, 180.0]])
    uv_h = np.c_[col_row, np.ones(3)] @ H.T
    uv = uv_h[:, :2] / uv_h[:, 2:]
    p_W = np.c_[0.3 + 0.002 * col_row[:, 0], -0.2 + 0.002 * col_row[:, 1], np.full(3, 0.05)]
    assert np.allclose(uv, cam.project(p_W), atol=1e-9)


def test_ransac_rigid_recovers_a_motion_among_outliers():
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.05, 0.05, (40, 2))
    th, t = 0.7, np.array([0.12, -0.3])
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    q = p @ R.T + t + rng.normal(0, 0.0005, p.shape)
    q[:15] = rng.uniform(-0.3, 0.3, (15, 2))  # 15 wrong matches
    th_hat, t_hat, inl = ransac_rigid(p, q, seed=1)
    assert th_hat == pytest.approx(th, abs=math.radians(0.5))
    assert np.allclose(t_hat, t, atol=0.001)
    assert not inl[:15].any() and inl[15:].mean() > 0.9
    assert ransac_rigid(p[:1], q[:1])[2].sum() == 0


@pytest.mark.parametrize("kind, size", [("box", (0.12, 0.05)), ("box", (0.09, 0.07)), ("cylinder", (0.04,))])
def test_fit_footprint_of_sampled_regions(kind, size):
    g = np.arange(-0.1, 0.1, 0.001) + 0.0005
    x, y = np.meshgrid(g, g)
    xy = np.c_[x.ravel(), y.ravel()]
    yaw = 0.4
    c, s = math.cos(yaw), math.sin(yaw)
    loc = xy @ np.array([[c, -s], [s, c]])  # coordinates in the object's axes
    inside = (np.abs(loc[:, 0]) < size[0] / 2) & (np.abs(loc[:, 1]) < size[1] / 2) if kind == "box" else \
        np.hypot(xy[:, 0], xy[:, 1]) < size[0]
    pts = xy[inside] + [0.5, -0.1]
    fp = fit_footprint(pts, np.full(len(pts), 1e-6))
    assert fp.kind == kind
    assert (fp.x, fp.y) == pytest.approx((0.5, -0.1), abs=2e-4)
    if kind == "box":
        assert fp.yaw == pytest.approx(yaw, abs=math.radians(0.3))
        assert (fp.length, fp.width) == pytest.approx(size, abs=0.002)
    else:
        assert fp.radius == pytest.approx(0.04, abs=0.001)
