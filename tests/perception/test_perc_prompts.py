"""Keyframe prompts: the TCP at each Grasp / Use / Release keyframe, projected through the calibration."""

import numpy as np
import pytest

from tbbf_planner.camera import Camera
from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.prompts import keyframe_prompts
from tbbf_planner.therbligs import Segment, Therblig


def _path(n=60):
    p = np.tile([0.4, 0.0, 0.3], (n, 1))
    p[:, 2] += 0.1 * np.linspace(0, 1, n)
    return p


def test_keyframe_is_lowest_tcp_and_projects_through_the_camera():
    cam = Camera.default()  # at (1.15, 0, 0.85) looking at (0.5, 0, 0)
    p = _path()
    p[12] = [0.5, 0.0, 0.0]      # the Grasp's lowest point: the camera's target -> the principal point
    p[33] = [0.5, 0.1, 0.0]      # the Use's lowest point: 10 cm to +y (image x is +y of W here)
    segs = [Segment(Therblig.TRANSPORT_EMPTY, 0, 10), Segment(Therblig.GRASP, 10, 20, "a"),
            Segment(Therblig.TRANSPORT_LOADED, 20, 30), Segment(Therblig.USE, 30, 40, "b"),
            Segment(Therblig.RELEASE, 40, 60, "a")]
    prompts = keyframe_prompts(p, segs, cam)
    assert [(q.segment, q.therblig, q.frame, q.obj) for q in prompts] == [
        (1, Therblig.GRASP, 12, "a"), (3, Therblig.USE, 33, "b"), (4, Therblig.RELEASE, 40, "a")]
    assert prompts[0].uv == pytest.approx((cam.cx, cam.cy), abs=1e-9)
    # a point 0.1 m to the side at the target's depth: u = cx + fx * 0.1 / z, z = |eye - target|
    z = float(np.linalg.norm(np.array([1.15, 0.0, 0.85]) - [0.5, 0.0, 0.0]))
    assert prompts[1].uv[0] == pytest.approx(cam.cx + cam.fx * 0.1 / z, rel=1e-9)
    assert prompts[1].uv[1] == pytest.approx(cam.cy, abs=1e-9)
    assert prompts[1].p_WE == pytest.approx((0.5, 0.1, 0.0))


def test_base_pose_moves_the_prompt():
    cam = Camera.default()
    p = _path()
    p[5] = [0.5, 0.0, 0.0]
    X_WB = np.eye(4)
    X_WB[1, 3] = -0.1  # the base (and the camera on it) 10 cm to -y: the point appears 10 cm to +y
    q = keyframe_prompts(p, [Segment(Therblig.GRASP, 0, 10)], cam, X_WB)[0]
    z = float(np.linalg.norm(np.array([1.15, 0.0, 0.85]) - [0.5, 0.0, 0.0]))
    assert q.uv[0] == pytest.approx(cam.cx + cam.fx * 0.1 / z, rel=1e-9)


def test_bad_segments_are_named():
    cam = Camera.default()
    with pytest.raises(ValidationError, match="no Grasp, Use or Release"):
        keyframe_prompts(_path(), [Segment(Therblig.REST, 0, 60)], cam)
    with pytest.raises(ValidationError, match="segments\\[0\\]"):
        keyframe_prompts(_path(), [Segment(Therblig.GRASP, 50, 70)], cam)
