"""The robot self-filter masks the arm, not what stands between the camera and the arm: the arm is rendered
with its depth, and a pixel measured clearly nearer than the arm (perception/self_filter.FRONT_MARGIN) stays
in the scene. A water bottle in front of the arm's base (paper_stamping com seed 1413's) keeps its pixels,
so its obstacle holds the whole bottle; the arm stays masked, also under the calibration fault. About 5 s
(three renders)."""

import math

import numpy as np
import pytest

pytest.importorskip("pydrake")

#: (x, y, yaw): the bottle seen in front of the arm's base
BOTTLE = (0.3272, 0.0131, 0.0)
#: m: the bottle body's radius (the library's water bottle)
RADIUS = 0.034


@pytest.fixture(scope="module")
def front_case(bottle_before_arm):
    return bottle_before_arm()


def test_the_bottle_in_front_of_the_arm_is_not_masked(front_case):
    from tbbf_planner.perception.self_filter import self_filtered

    scene, shot, view, q = front_case
    bottle, arm = shot.masks["water_bottle"], shot.robot_mask
    fv = self_filtered(view, q)
    assert bottle.sum() > 1500 and arm.sum() > 3000
    # the arm drawn alone covers a good part of the bottle (the old filter masked 363 of its 2302 pixels)
    from tbbf_planner.data.render_robot import robot_label_image

    alone = robot_label_image(scene.camera, np.asarray(scene.camera.X_BC, float), q)
    assert (alone & bottle).sum() > 150, (alone & bottle).sum()
    # ... the filter masks almost none of them (its edge, where the sensor mixes bottle and arm), all the arm
    assert (fv.robot_mask & bottle).sum() <= 0.01 * bottle.sum(), ((fv.robot_mask & bottle).sum(), bottle.sum())
    assert (fv.robot_core & bottle).sum() <= 10
    assert (arm & ~fv.robot_mask).sum() == 0 and (arm & ~fv.robot_core).sum() <= 0.002 * arm.sum()


def test_the_bottles_obstacle_holds_the_whole_bottle(front_case):
    from tbbf_planner.perception.obstacles import _outside, covering_obstacles, merge_overlapping
    from tbbf_planner.perception.segment import ClassicalBackend
    from tbbf_planner.perception.self_filter import self_filtered
    from tbbf_planner.scene import LAYOUT_TOLERANCE

    scene, shot, view, q = front_case
    seg = ClassicalBackend().segment(self_filtered(view, q))
    obs = merge_overlapping(covering_obstacles(seg, set()), LAYOUT_TOLERANCE)
    assert len(obs) == 1, [(o.footprint["x"], o.footprint["y"], o.height) for o in obs]  # no arm, no noise
    ob = obs[0]
    a = np.linspace(0.0, 2 * math.pi, 72, endpoint=False)
    rim = np.c_[BOTTLE[0] + RADIUS * np.cos(a), BOTTLE[1] + RADIUS * np.sin(a)]
    # the old filter's mask cut the bottle's far half off its obstacle (a 68 x 36 mm box: 30.6 mm short)
    assert float(_outside(rim, ob.footprint).max()) <= 0.002, ob.footprint
    assert max(ob.footprint["length"], ob.footprint["width"]) <= 2 * RADIUS + 0.01, ob.footprint
    assert 0.235 - 0.004 <= ob.height <= 0.235 + 0.005, ob.height


def test_the_arm_stays_masked_under_the_calibration_fault(bottle_before_arm):
    from tbbf_planner.perception.self_filter import self_filtered

    for seed in (101, 103):
        scene, shot, view, q = bottle_before_arm(seed)
        fv = self_filtered(view, q)
        arm, bottle = shot.robot_mask, shot.masks["water_bottle"]
        assert (arm & ~fv.robot_mask).sum() <= 0.001 * arm.sum(), (seed, (arm & ~fv.robot_mask).sum())
        assert (fv.robot_mask & bottle).sum() <= 0.02 * bottle.sum(), (seed, (fv.robot_mask & bottle).sum())
