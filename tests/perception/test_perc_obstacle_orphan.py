"""An object that stands clearly above the table becomes an obstacle even where the segmenter gives it no
candidate: a water bottle seen from the side (plate_scrubbing com seed 1411's, 0.87 m in front of the
camera's foot) shows a 2300-pixel silhouette but a top face (its cap) of about 40 pixels, under the
segmenter's minimum (perception/segment.py), so no candidate and, before, no obstacle at all; its unclaimed
pixels are now an obstacle of their own (perception/obstacles.orphan_obstacles) that covers the bottle.
The arm reaching over the table (also under a calibration fault) and the depth noise of an empty table give
none. About 5 s (three renders)."""

import math

import numpy as np
import pytest

pytest.importorskip("pydrake")

#: (x, y, yaw) of plate_scrubbing com seed 1411's water bottle
BOTTLE = (0.3064, -0.2153, -0.5538)
#: m: the bottle body's radius and the cap's top (the library's water bottle)
RADIUS, TOP = 0.034, 0.235
#: the TCP pose the hand hovers at, pointing down, over the table
HOVER = (0.52, -0.05, 0.22)


def _view(objects, q, seed, fault=None):
    """(render, self-filtered view); ``fault``: (calibration fault, seed) the image is taken under."""
    import dataclasses

    from tbbf_planner.data.depth_sensor import simulate_depth_sensor
    from tbbf_planner.data.render_drake import render_drake
    from tbbf_planner.errors import ModelError
    from tbbf_planner.perception.faults import miscalibrated_camera
    from tbbf_planner.perception.planar import View
    from tbbf_planner.perception.self_filter import self_filtered
    from tbbf_planner.scene import Scene

    scene = Scene(objects=tuple(objects))
    real = scene if fault is None else dataclasses.replace(
        scene, camera=miscalibrated_camera(scene.camera, fault[0], np.random.default_rng(fault[1])))
    try:
        shot = render_drake(real, rng=np.random.default_rng(seed), robot_q=q)
    except ModelError as exc:  # no EGL here
        pytest.skip(str(exc))
    view = View(shot.rgb, simulate_depth_sensor(shot.depth, np.random.default_rng(seed + 1)), scene.camera,
                scene.X_WB)
    return shot, self_filtered(view, q)


def _obstacles(view):
    from tbbf_planner.perception.obstacles import covering_obstacles, merge_overlapping
    from tbbf_planner.perception.segment import ClassicalBackend
    from tbbf_planner.scene import LAYOUT_TOLERANCE

    seg = ClassicalBackend().segment(view)
    return seg, merge_overlapping(covering_obstacles(seg, set()), LAYOUT_TOLERANCE)


def test_a_bottle_without_a_candidate_is_an_obstacle_that_covers_it():
    from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY
    from tbbf_planner.perception.obstacles import _outside
    from tbbf_planner.robot.kinematics import PandaKinematics
    from tbbf_planner.scene import SceneObject

    spec = next(s for s in DISTRACTOR_LIBRARY if s.name == "water_bottle")
    shot, view = _view([SceneObject(spec, *BOTTLE)], PandaKinematics().q_nominal, 11)
    seg, obs = _obstacles(view)
    bottle = shot.masks["water_bottle"]
    assert bottle.sum() > 1500  # fully in view, a large silhouette ...
    assert not any((c.mask & bottle).sum() > 0.5 * c.mask.sum() for c in seg.candidates)  # ... and no candidate
    assert len(obs) == 1, [(o.footprint["x"], o.footprint["y"], o.height) for o in obs]
    ob = obs[0]
    a = np.linspace(0.0, 2 * math.pi, 72, endpoint=False)
    rim = np.c_[BOTTLE[0] + RADIUS * np.cos(a), BOTTLE[1] + RADIUS * np.sin(a)]
    assert float(_outside(rim, ob.footprint).max()) <= 0.002, ob.footprint
    assert ob.footprint["area"] <= math.pi * (RADIUS + 0.006) ** 2, ob.footprint  # not the bottle's shadow
    assert TOP - 0.004 <= ob.height <= TOP + 0.005, ob.height


def test_the_arm_over_an_empty_table_and_its_noise_are_no_obstacle():
    from tbbf_planner.robot.kinematics import PandaKinematics

    kin = PandaKinematics()
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = np.diag([1.0, -1.0, -1.0]), HOVER
    ik = kin.ik(X, kin.q_nominal)
    assert ik.ok
    # also under the benchmark's large calibration fault (2-3 degrees here), which moves the arm's image
    # past the self-filter's pad: its parts outside the mask were three obstacles of their own
    for fault in (None, ("calib_large", 202)):
        shot, view = _view([], ik.q, 21, fault)
        assert shot.robot_mask.sum() > 10000  # the arm reaches well into the image
        seg, obs = _obstacles(view)
        assert obs == [], (fault, [(o.footprint, o.height) for o in obs])
