"""The arm in Drake's image and the robot self-filter: the arm is drawn where the robot model puts it, the
perception masks it from the joint angles and the calibration alone, it is neither an object nor an
obstacle, an object it hides is seen as partly hidden, and registration on images with the arm in view
finds the objects. About 15 s (a few renders, one generated demonstration)."""

import math

import numpy as np
import pytest

pytest.importorskip("pydrake")

#: the TCP pose the hand hovers at, pointing down: above the can, hiding part of its top from the camera
HOVER = (0.52, -0.05, 0.22)


@pytest.fixture(scope="module")
def arm_case(new_scene):
    """(scene, q, render with the arm, render without it, view with the sensor's depth)."""
    from tbbf_planner.data.depth_sensor import simulate_depth_sensor
    from tbbf_planner.data.render_drake import render_drake
    from tbbf_planner.errors import ModelError
    from tbbf_planner.perception.planar import View
    from tbbf_planner.robot.kinematics import PandaKinematics

    kin = PandaKinematics()
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = np.diag([1.0, -1.0, -1.0]), HOVER
    ik = kin.ik(X, kin.q_nominal)
    assert ik.ok
    try:
        arm = render_drake(new_scene, rng=np.random.default_rng(5), robot_q=ik.q)
    except ModelError as exc:  # no EGL here
        pytest.skip(str(exc))
    plain = render_drake(new_scene, rng=np.random.default_rng(5))
    rng = np.random.default_rng(6)
    view = View(arm.rgb, simulate_depth_sensor(arm.depth, rng), new_scene.camera, new_scene.X_WB)
    return new_scene, ik.q, arm, plain, view, kin


def _uv(scene, p_W):
    from tbbf_planner.camera import project_points

    X_CW = np.linalg.inv(scene.X_WC)
    uv = np.asarray(project_points(scene.camera.K, X_CW, np.asarray(p_W, float))).ravel()
    return uv, float((X_CW[:3, :3] @ p_W + X_CW[:3, 3])[2])


def test_the_arm_is_drawn_where_the_model_puts_it(arm_case):
    scene, q, arm, plain, _, kin = arm_case
    assert plain.robot_mask is None and arm.robot_mask is not None
    H, W = arm.robot_mask.shape
    for frame in ("panda_hand", "panda_link0"):
        p = kin.frame_pose(q, frame)[:3, 3]
        uv, z = _uv(scene, p)
        u, v = int(round(uv[0])), int(round(uv[1]))
        assert 0 <= u < W and 0 <= v < H, (frame, uv)
        assert arm.robot_mask[v, u], (frame, uv)
        assert arm.labels[v, u] == 0  # no object's label
        # the arm's surface is seen at or in front of the link's origin (which lies inside the link)
        assert z - 0.15 < arm.depth[v, u] <= z + 0.005, (frame, arm.depth[v, u], z)
    for name, m in arm.masks.items():
        assert not (m & arm.robot_mask).any(), name
    # the hand hides part of the can's top, and nothing of it is drawn where the arm is
    seen, whole = arm.top_masks["can"].sum(), plain.top_masks["can"].sum()
    assert 0.2 * whole < seen < 0.8 * whole, (seen, whole)


def test_the_self_filter_draws_the_arm_from_its_joint_angles(arm_case):
    from tbbf_planner.perception.self_filter import PAD_PX, arm_mask

    scene, q, arm, _, view, kin = arm_case
    grown, core = arm_mask(view, q)
    iou = (core & arm.robot_mask).sum() / (core | arm.robot_mask).sum()
    assert iou > 0.97, iou
    assert grown.sum() > core.sum() and (grown | core).sum() == grown.sum()
    assert PAD_PX >= 3
    # other joint angles: another mask (the check can fail)
    other, _ = arm_mask(view, kin.q_nominal)
    assert (other & arm.robot_mask).sum() / (other | arm.robot_mask).sum() < 0.6


def test_the_arm_is_neither_an_object_nor_an_obstacle(arm_case):
    from tbbf_planner.perception.segment import ClassicalBackend
    from tbbf_planner.perception.self_filter import self_filtered

    scene, q, arm, _, view, _ = arm_case
    backend = ClassicalBackend()
    on_arm = [c.mask[arm.robot_mask].sum() / c.area_px for c in backend.segment(view).candidates]
    assert max(on_arm) > 0.5  # unfiltered, the arm is a candidate (an obstacle to be)
    seg = backend.segment(self_filtered(view, q))
    for c in seg.candidates:
        assert c.mask[arm.robot_mask].sum() <= 0.02 * c.area_px, (c.index, c.bbox_px)
    # each object is one candidate at its place; the can, half hidden by the hand, is seen as hidden
    found = {}
    for o in scene.objects:
        d = [math.hypot(c.footprint.x - o.x, c.footprint.y - o.y) for c in seg.candidates]
        found[o.name] = seg.candidates[int(np.argmin(d))]
        assert min(d) < (0.04 if o.name == "can" else 0.01), (o.name, min(d))
    assert len(seg.candidates) == len(scene.objects)
    assert seg.hidden_fraction(found["can"]) > 0.1
    assert seg.hidden_fraction(found["pad"]) < 0.05


def test_registration_with_the_arm_in_both_images():
    """A generated demonstration (its image by Drake, the arm at its first state) registered in a new
    scene rendered by Drake (the arm at home): every object found, within the issue's pose targets."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.render_drake import DEFAULT_RENDERER
    from tbbf_planner.data.tasks import get_task, task_objects
    from tbbf_planner.perception.api import register_demonstration
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.perception.self_filter import demo_robot_q, image_robot_q

    demo = generate_demonstration("foam_block_flipping", "sim", 71_900)
    if DEFAULT_RENDERER != "drake":
        pytest.skip("the default renderer is not Drake's")
    assert np.allclose(demo_robot_q(demo), demo.states[0, :7])
    rng = np.random.default_rng(np.random.SeedSequence([71_900, 21]))
    new = sample_layout(task_objects(get_task("foam_block_flipping")), "sim", rng)
    img = render_new_scene(new, rng)
    assert img.meta["renderer"] == "drake" and image_robot_q(img) is not None
    reg = register_demonstration(demo, img)
    assert reg.objects
    for o in reg.objects:
        assert o.status.value == "ok", (o.name, o.status)
        t = new.object(o.name)
        assert math.hypot(o.new_pose.x - t.x, o.new_pose.y - t.y) < 0.005, o.name
        if o.shape == "box":
            assert abs((o.new_pose.yaw - t.yaw + math.pi / 2) % math.pi - math.pi / 2) < math.radians(3), o.name
    for ob in reg.obstacles:  # every obstacle is a real object of the scene, none is the arm
        fp = ob.footprint
        assert min(math.hypot(fp["x"] - t.x, fp["y"] - t.y) for t in new.objects) < 0.03, fp


def test_only_an_image_that_records_its_arm_is_filtered(new_scene):
    """The ray caster draws no arm and its image records no joint angles: nothing is filtered; joint
    angles that are not 7 numbers are a named error."""
    import dataclasses

    from tbbf_planner.errors import ValidationError
    from tbbf_planner.perception.planar import View
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.perception.self_filter import image_robot_q, self_filtered

    img = render_new_scene(new_scene, np.random.default_rng(2), renderer="raycast")
    assert img.meta["renderer"] == "raycast" and image_robot_q(img) is None
    view = View(img.rgb, img.depth, img.camera, img.X_WB)
    assert self_filtered(view, image_robot_q(img)) is view
    bad = dataclasses.replace(img, meta={**img.meta, "robot_q": [0.0, 1.0]})
    with pytest.raises(ValidationError) as ei:
        image_robot_q(bad)
    assert ei.value.field == "meta.robot_q"
