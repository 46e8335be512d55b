"""Shared scenes of the perception tests: hand-placed objects rendered with the project's renderer."""

import math

import numpy as np
import pytest

from tbbf_planner.scene import ObjectSpec, Scene, SceneObject

BOX = ObjectSpec("block", "box", (0.12, 0.07, 0.05), 0.2, (0.9, 0.8, 0.7), "hubble")
CYL = ObjectSpec("can", "cylinder", (0.04, 0.09), 0.2, (0.8, 0.5, 0.3), "rocket")
SHEET = ObjectSpec("pad", "box", (0.20, 0.14, 0.012), 0.1, (0.9, 0.9, 0.9), "camera")
CLUTTER = ObjectSpec("clutter", "box", (0.10, 0.10, 0.12), 0.3, (0.3, 0.3, 0.9), "coffee")


def scene_of(poses, specs=(BOX, CYL, SHEET)):
    """A scene with each spec at its (x, y, yaw) of ``poses`` (by name)."""
    scene = Scene(objects=tuple(SceneObject(s, *poses[s.name]) for s in specs if s.name in poses))
    scene.check_layout()
    return scene


DEMO_POSES = {"block": (0.40, -0.22, 0.3), "can": (0.62, 0.20, 0.0), "pad": (0.48, 0.0, -0.2)}
NEW_POSES = {"block": (0.55, 0.20, 1.9), "can": (0.38, -0.05, 0.0), "pad": (0.62, -0.20, 0.6),
             "clutter": (0.35, 0.25, 0.4)}


@pytest.fixture(scope="session")
def demo_scene():
    return scene_of(DEMO_POSES)


@pytest.fixture(scope="session")
def new_scene():
    return scene_of(NEW_POSES, (BOX, CYL, SHEET, CLUTTER))


def _views(scene, seed, *, new_light=False):
    """(View, RenderResult) of ``scene``: seeded noise, the depth sensor model."""
    from tbbf_planner.data.depth_sensor import simulate_depth_sensor
    from tbbf_planner.data.render import Lighting, render
    from tbbf_planner.perception.planar import View
    from tbbf_planner.perception.scene_image import NEW_LIGHTING

    rng = np.random.default_rng(seed)
    light = Lighting(**NEW_LIGHTING) if new_light else Lighting()
    shot = render(scene, rng=rng, lighting=light)
    return View(shot.rgb, simulate_depth_sensor(shot.depth, rng), scene.camera, scene.X_WB), shot


def _yaw_err(a, b, period=math.pi):
    return abs((a - b + period / 2) % period - period / 2)


@pytest.fixture(scope="session")
def make_view():
    """``make_view(scene, seed, new_light=False) -> (View, RenderResult)``."""
    return _views


@pytest.fixture(scope="session")
def yaw_err():
    """``yaw_err(a, b, period=pi)``: |a - b| modulo ``period``, rad."""
    return _yaw_err


@pytest.fixture(scope="session")
def demo_view(demo_scene):
    return _views(demo_scene, 11)


@pytest.fixture(scope="session")
def new_view(new_scene):
    return _views(new_scene, 12, new_light=True)


@pytest.fixture(scope="session")
def scene_of_fixture():
    """``scene_of(poses, specs)`` and the specs (BOX, CYL, SHEET, CLUTTER)."""
    return scene_of, {"BOX": BOX, "CYL": CYL, "SHEET": SHEET, "CLUTTER": CLUTTER}


#: (x, y, yaw) of a water bottle standing between the camera and the arm's base at home (its cap in front of
#: the arm): the self-filter and tall-part cases
BOTTLE_BEFORE_ARM = (0.3272, 0.0131, 0.0)


def _bottle_before_arm(camera_fault_seed=None):
    """``(scene, shot, view, q)``: the water bottle at :data:`BOTTLE_BEFORE_ARM`, rendered by Drake with the
    arm at home (``q``) and the depth sensor's noise; with ``camera_fault_seed``, the image taken from where a
    calibration error puts the camera (the view keeps the calibrated one). Skips where Drake cannot render."""
    import dataclasses

    from tbbf_planner.data.depth_sensor import simulate_depth_sensor
    from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY
    from tbbf_planner.data.render_drake import render_drake
    from tbbf_planner.errors import ModelError
    from tbbf_planner.perception.faults import miscalibrated_camera
    from tbbf_planner.perception.planar import View
    from tbbf_planner.robot.kinematics import PandaKinematics

    spec = next(s for s in DISTRACTOR_LIBRARY if s.name == "water_bottle")
    scene = Scene(objects=(SceneObject(spec, *BOTTLE_BEFORE_ARM),))
    real = scene
    if camera_fault_seed is not None:
        real = dataclasses.replace(scene, camera=miscalibrated_camera(scene.camera, "calib",
                                                                       np.random.default_rng(camera_fault_seed)))
    q = PandaKinematics().q_nominal
    try:
        shot = render_drake(real, rng=np.random.default_rng(3), robot_q=q)
    except ModelError as exc:  # no EGL here
        pytest.skip(str(exc))
    view = View(shot.rgb, simulate_depth_sensor(shot.depth, np.random.default_rng(4)), scene.camera, scene.X_WB)
    return scene, shot, view, q


@pytest.fixture(scope="session")
def bottle_before_arm():
    """:func:`_bottle_before_arm`: ``bottle_before_arm(camera_fault_seed=None) -> (scene, shot, view, q)``."""
    return _bottle_before_arm
