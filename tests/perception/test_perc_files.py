"""Files of perception: the demonstration's depth, the new-scene image, and ``tbbf register`` end to end."""

import json

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.scene_image import SceneImage, render_new_scene


def test_scene_image_round_trip(new_scene, tmp_path):
    img = render_new_scene(new_scene, np.random.default_rng(4))
    assert img.depth is not None and np.isnan(img.depth).any()
    assert img.meta["lighting"]["direction_W"][0] < 0  # the light comes from the other side
    back = SceneImage.load(img.save(tmp_path / "new.npz"))
    assert np.array_equal(back.rgb, img.rgb)
    assert np.array_equal(np.isnan(back.depth), np.isnan(img.depth))
    assert np.allclose(back.depth[np.isfinite(back.depth)], img.depth[np.isfinite(img.depth)])
    assert back.camera == new_scene.camera and back.true_scene == new_scene.to_dict()
    again = render_new_scene(new_scene, np.random.default_rng(4))
    assert np.array_equal(again.rgb, img.rgb)


def test_scene_image_png_with_depth(new_scene, tmp_path):
    import cv2

    from tbbf_planner.data.depth_sensor import depth_to_mm

    img = render_new_scene(new_scene, np.random.default_rng(5))
    cv2.imwrite(str(tmp_path / "new.png"), img.rgb[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "new_depth.png"), depth_to_mm(img.depth))
    back = SceneImage.load(tmp_path / "new.png", camera=new_scene.camera)
    assert np.array_equal(back.rgb, img.rgb) and np.allclose(np.nan_to_num(back.depth), np.nan_to_num(img.depth))
    with pytest.raises(ValidationError, match="carries no camera"):
        SceneImage.load(tmp_path / "new.png")
    with pytest.raises(ValidationError, match="no such file"):
        SceneImage.load(tmp_path / "missing.npz")


def _demo(image, depth):
    from tbbf_planner.demo import NUM_FEATURES, Demonstration

    states = np.zeros((3, NUM_FEATURES))
    states[:, :7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    return Demonstration(states=states, t=np.arange(3) / 10.0, image=image, depth=depth)


def test_demonstration_depth_is_validated():
    img = np.zeros((4, 5, 3), np.uint8)
    _demo(img, np.full((4, 5), 1.0, np.float32)).validate()
    for bad in (np.full((4, 6), 1.0, np.float32), np.full((4, 5), -1.0, np.float32), np.zeros((4, 5), np.int32),
                np.full((4, 5), np.inf, np.float32)):
        with pytest.raises(ValidationError) as ei:
            _demo(img, bad).validate()
        assert ei.value.field == "depth"


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A generated paper-stamping demonstration (with its depth) saved to disk, and a new-scene image of
    its objects moved."""
    from tbbf_planner.data.generator import generate_demonstration

    out = tmp_path_factory.mktemp("gen")
    demo = generate_demonstration("paper_stamping", "sim", 424242, index=0)
    path = demo.save(out / "demo.npz")
    scene = demo.scene_obj()
    for name, pose in {"stamp": (0.42, -0.12, 0.0), "ink_pad": (0.60, 0.18, 1.2), "paper": (0.55, -0.25, 0.2)}.items():
        scene = scene.with_object_pose(name, *pose)
    new = render_new_scene(scene, np.random.default_rng(9)).save(out / "new.npz")
    return demo, path, new, scene


def test_generated_demonstration_carries_depth(generated):
    from tbbf_planner.demo import Demonstration

    demo, path, _, _ = generated
    assert demo.depth is not None and demo.depth.shape == demo.image.shape[:2]
    back = Demonstration.load(path)
    assert np.array_equal(np.isnan(back.depth), np.isnan(demo.depth))
    assert np.array_equal(back.depth[np.isfinite(back.depth)], demo.depth[np.isfinite(demo.depth)])


def test_tbbf_register_writes_registration_overlay_and_problem(generated, tmp_path):
    import math

    import yaml

    from tbbf_planner.cli import main

    _, demo_path, new_path, scene = generated
    rc = main(["register", str(demo_path), str(new_path), "-o", str(tmp_path / "reg")])
    assert rc == 0
    doc = json.loads((tmp_path / "reg" / "registration.json").read_text())
    assert doc["status"] == "ok" and {o["name"] for o in doc["objects"]} == {"stamp", "ink_pad", "paper"}
    assert (tmp_path / "reg" / "overlay.png").stat().st_size > 10_000
    prob = yaml.safe_load((tmp_path / "reg" / "problem.yaml").read_text())
    assert (tmp_path / "reg" / prob["demo"]["file"]).resolve() == demo_path.resolve()
    assert (tmp_path / "reg" / prob["new_image"]["file"]).resolve() == new_path.resolve()
    assert prob["new_image"]["corrector"] == "local" and "new_poses" not in prob
    # the problem file is ready for tbbf solve: registered again, the perceived poses, judged in the true scene
    from tbbf_planner.stages import prepare_problem

    problem = prepare_problem(tmp_path / "reg" / "problem.yaml")
    assert problem.perceived and problem.true_scene is not None
    for name in ("stamp", "ink_pad", "paper"):
        X, t = problem.X_WO_new[name], scene.object(name)
        assert math.hypot(X[0, 3] - t.x, X[1, 3] - t.y) < 0.004, name


def test_a_registered_problem_keeps_the_corrector_and_sees_the_obstacles(tmp_path):
    import yaml

    from tbbf_planner.cli import main
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.stages import prepare_problem

    demo = generate_demonstration("paper_stamping", "com", 424243, index=0)
    demo_path = demo.save(tmp_path / "demo.npz")
    new_path = render_new_scene(demo.scene_obj(), np.random.default_rng(3)).save(tmp_path / "new.npz")
    assert main(["register", str(demo_path), str(new_path), "-o", str(tmp_path / "reg"), "--corrector", "none"]) == 0
    prob = yaml.safe_load((tmp_path / "reg" / "problem.yaml").read_text())
    assert prob["new_image"]["corrector"] == "none"
    problem = prepare_problem(tmp_path / "reg" / "problem.yaml")
    reg = json.loads((tmp_path / "reg" / "registration.json").read_text())
    assert reg["obstacles"], "a cluttered scene shows obstacles"
    from tbbf_planner.perception.api import OBSTACLE_PREFIX

    assert any(n.startswith(OBSTACLE_PREFIX) for n in problem.X_WO_new), "the obstacles reach the planner"


def test_a_new_image_mapping_with_a_bad_corrector_is_named(tmp_path):
    from tbbf_planner.stages import new_image_field

    assert new_image_field("a.npz") == ("a.npz", "local")
    assert new_image_field({"file": "a.npz", "corrector": "none"}) == ("a.npz", "none")
    for bad, field in (({"file": "a.npz", "corrector": "gpt"}, "new_image.corrector"),
                       ({"file": "a.npz", "light": 1}, "new_image.light"), ({"corrector": "local"}, "new_image"),
                       (3, "new_image")):
        with pytest.raises(ValidationError) as ei:
            new_image_field(bad, "p.yaml")
        assert ei.value.field == field and ei.value.file == "p.yaml"


def test_tbbf_register_bad_input_exit_status(generated, tmp_path):
    from tbbf_planner.cli import main

    _, demo_path, _, scene = generated
    blank = SceneImage(np.zeros((480, 640, 3), np.uint8), np.ones((480, 640), np.float32), scene.camera)
    rc = main(["register", str(demo_path), str(blank.save(tmp_path / "blank.npz")), "-o", str(tmp_path / "r")])
    assert rc == 2


def test_an_image_from_another_camera_is_refused(generated):
    from tbbf_planner.camera import Camera
    from tbbf_planner.perception.api import register_demonstration

    demo, _, new_path, _ = generated
    img = SceneImage.load(new_path)
    other = SceneImage(img.rgb, img.depth, Camera.looking_at((1.1, 0.1, 0.9), (0.5, 0.0, 0.0)))
    with pytest.raises(ValidationError) as ei:
        register_demonstration(demo, other)
    assert ei.value.field == "camera_json" and "another camera" in ei.value.message


def test_registered_problem_file_loads(generated, tmp_path):
    import math

    from tbbf_planner.perception.api import register_demonstration, write_registration
    from tbbf_planner.transfer.problem import load_problem

    demo, demo_path, new_path, scene = generated
    reg = register_demonstration(demo, SceneImage.load(new_path))
    paths = write_registration(reg, tmp_path / "out", demo_path, demo)
    problem = load_problem(paths["problem"])
    for name in ("stamp", "ink_pad", "paper"):
        X = problem.X_WO_new[name]
        assert abs(X[0, 3] - scene.object(name).x) < 0.004 and abs(X[1, 3] - scene.object(name).y) < 0.004
    # a box's yaw turns with it from its demonstration yaw: the full turn where SIFT saw its texture (the
    # paper), modulo its half-turn symmetry where it has too little texture (the gravel ink pad)
    for name in ("ink_pad", "paper"):
        X = problem.X_WO_new[name]
        yaw = math.atan2(X[1, 0], X[0, 0])
        period = 2 * math.pi if reg.object(name).method == "sift" else math.pi
        assert abs(math.remainder(yaw - scene.object(name).yaw, period)) < math.radians(2.0), name
    assert reg.object("paper").method == "sift"
