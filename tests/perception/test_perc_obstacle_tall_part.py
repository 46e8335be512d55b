"""A perceived obstacle is as tall as the highest part of its object the view shows, also where a mask
holds that part out of every candidate (perception/obstacles.covering_obstacle, its rising part): a water
bottle's cap, which Drake's image shows in front of the arm's base, masked by the arm drawn alone without
its depth test (front_margin infinite: the mask the self-filter made before it rendered the arm's depth;
the self-filter itself now keeps the cap, tests/perception/test_perc_self_filter_front.py). About 3 s
(one render)."""

import math

import numpy as np
import pytest

pytest.importorskip("pydrake")

#: (x, y, yaw): where the cap is seen in front of the arm's base (paper_stamping com seed 1413's bottle)
BOTTLE = (0.3272, 0.0131, 0.0)


@pytest.fixture(scope="module")
def bottle_case(bottle_before_arm):
    from tbbf_planner.perception.self_filter import FilteredView, arm_mask

    scene, shot, view, q = bottle_before_arm()
    spec = scene.objects[0].spec
    grown, core = arm_mask(view, q, front_margin=math.inf)  # every pixel the arm drawn alone covers
    return scene, spec, shot, FilteredView(view.rgb, view.depth, view.camera, view.X_WB, grown, core)


def test_the_cap_the_arms_mask_covers_is_in_the_bottles_obstacle(bottle_case):
    from tbbf_planner.perception.obstacles import covering_obstacles, merge_overlapping
    from tbbf_planner.perception.self_filter import robot_mask_of
    from tbbf_planner.perception.segment import ClassicalBackend
    from tbbf_planner.scene import LAYOUT_TOLERANCE

    scene, spec, shot, view = bottle_case
    assert (shot.masks["water_bottle"] & robot_mask_of(view)).sum() > 100  # the case: the cap under the mask
    seg = ClassicalBackend().segment(view)
    obs = merge_overlapping(covering_obstacles(seg, set()), LAYOUT_TOLERANCE)
    mine = [o for o in obs if math.hypot(o.footprint["x"] - BOTTLE[0], o.footprint["y"] - BOTTLE[1]) < 0.04]
    assert len(mine) == 1, [(o.footprint["x"], o.footprint["y"]) for o in obs]
    true_h = spec.height  # the cap's top: 0.235 m
    assert abs(true_h - 0.235) < 1e-9
    assert true_h - 0.004 <= mine[0].height <= true_h + 0.005, (mine[0].height, true_h)
    # what the planner keeps clear of (its prisms, parts where it has them) holds the cap's top too
    from tbbf_planner.transfer.retarget import object_prisms

    so = scene.object("water_bottle")
    cap = np.array([[so.x + 0.016 * math.cos(a), so.y + 0.016 * math.sin(a), true_h - 0.004]
                    for a in np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)] + [[so.x, so.y, true_h - 0.004]])
    from tbbf_planner.perception.api import obstacle_spec
    from tbbf_planner.scene import SceneObject

    f0 = mine[0].footprint
    X = SceneObject(obstacle_spec(mine[0], "ob"), f0["x"], f0["y"], f0["yaw"]).X_WO
    depth = np.min([p.signed_distance(cap) for p in object_prisms(obstacle_spec(mine[0], "ob"), X)], axis=0)
    assert depth.max() <= 0.003, depth
    # the footprint stays the body's (the cap stands inside it): no wider than the bottle's disc
    fp = mine[0].footprint
    assert max(fp["length"], fp["width"]) <= 2 * 0.034 + 0.006, fp
