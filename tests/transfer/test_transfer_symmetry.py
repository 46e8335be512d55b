"""Symmetry-aware retargeting: an object's shape decides which new headings are the same grasp."""

import math

import numpy as np
import pytest

from tbbf_planner.scene import ObjectSpec, Part
from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer.problem import _generated, make_problem
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.symmetry import symmetric_frame, yaw_symmetry


def test_symmetry_comes_from_the_shape():
    assert yaw_symmetry(ObjectSpec("b", "box", (0.12, 0.06, 0.05), 0.1)) == pytest.approx(math.pi)
    assert yaw_symmetry(ObjectSpec("s", "box", (0.06, 0.06, 0.05), 0.1)) == pytest.approx(math.pi / 2)
    assert yaw_symmetry(ObjectSpec("c", "cylinder", (0.03, 0.1), 0.1)) == 0.0
    coaxial = ObjectSpec("mug", "composite", (), 0.1, parts=(Part("cylinder", (0.04, 0.1)),
                                                              Part("cylinder", (0.02, 0.02), xyz=(0, 0, 0.1))))
    assert yaw_symmetry(coaxial) == 0.0
    handle = ObjectSpec("mug", "composite", (), 0.1, parts=(Part("cylinder", (0.04, 0.1)),
                                                             Part("box", (0.02, 0.01, 0.06), xyz=(0.05, 0, 0.02))))
    assert yaw_symmetry(handle) == pytest.approx(2 * math.pi)
    two = ObjectSpec("t", "composite", (), 0.1, parts=(Part("box", (0.02, 0.02, 0.02), xyz=(0.05, 0, 0)),
                                                        Part("box", (0.02, 0.02, 0.02), xyz=(-0.05, 0, 0))))
    assert yaw_symmetry(two) == pytest.approx(math.pi)


def test_symmetric_frame_is_nearest_the_demo_heading():
    box = ObjectSpec("b", "box", (0.12, 0.06, 0.05), 0.1)
    from tbbf_planner.scene import pose_from_xy_yaw

    X_demo = pose_from_xy_yaw(0.4, 0.1, 0.2)
    X, turn = symmetric_frame(box, pose_from_xy_yaw(0.5, 0.0, 0.2 + 2.5), X_demo)
    assert turn == pytest.approx(-math.pi)
    assert math.atan2(X[1, 0], X[0, 0]) == pytest.approx(0.2 + 2.5 - math.pi)
    np.testing.assert_allclose(X[:3, 3], [0.5, 0.0, 0.0])
    X, turn = symmetric_frame(box, pose_from_xy_yaw(0.5, 0.0, 0.2 + 1.0), X_demo)
    assert turn == 0.0


@pytest.mark.parametrize("dyaw", [0.0, 0.7])
def test_box_rotated_by_pi_gives_the_same_grasp_keyframes(dyaw):
    demo = _generated("plate_scrubbing", "sim", 0, 0, 60.0)
    o = demo.scene_obj().object("scrub_brush")
    assert yaw_symmetry(o.spec) == pytest.approx(math.pi)
    x, y = o.x + 0.05, o.y - 0.04
    p0 = build_plan(make_problem(demo, {"scrub_brush": [x, y, o.yaw + dyaw]}))
    p1 = build_plan(make_problem(demo, {"scrub_brush": [x, y, o.yaw + dyaw + math.pi]}))
    g = [i for i, s in enumerate(p0.segments) if s.therblig is Therblig.GRASP][0]
    ks = [k for k in p0.keyframes if p0.seg[k] == g]
    assert len(ks) >= 2
    for k in ks:
        np.testing.assert_allclose(p1.X_ref[k], p0.X_ref[k], atol=1e-9, rtol=0)
    # and the hand turns by no more than the shape requires (a quarter turn at most)
    for k in ks:
        R = p1.X_ref[k][:3, :3] @ p1.X_demo[k][:3, :3].T
        assert abs(math.atan2(R[1, 0], R[0, 0])) <= math.pi / 2 + 1e-9
