"""The perception wired into problems and the pipeline: ``new_image:`` problem files, the perceived scene
the planner gets, the true scene the simulation judges in."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
EXAMPLE = PROBLEMS / "images" / "paper_stamping_sim.yaml"
IMAGE = PROBLEMS / "images" / "paper_stamping_sim.npz"


def _example_copy(tmp_path, **changes):
    """The bundled image problem copied into ``tmp_path`` with top-level keys changed (None: removed)."""
    import yaml

    raw = yaml.safe_load(EXAMPLE.read_text())
    shutil.copy(EXAMPLE.parent / raw["new_image"], tmp_path / raw["new_image"])
    for k, v in changes.items():
        if v is None:
            raw.pop(k, None)
        else:
            raw[k] = v
    path = tmp_path / "problem.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.fixture(scope="module")
def example_problem(tmp_path_factory):
    from tbbf_planner.stages import prepare_problem

    out = tmp_path_factory.mktemp("prep")
    return prepare_problem(EXAMPLE, out), out


def test_the_bundled_image_is_small_and_carries_its_truth():
    from tbbf_planner.perception.scene_image import SceneImage

    f = IMAGE
    assert f.stat().st_size < 400_000
    img = SceneImage.load(f)
    assert img.rgb.shape == (480, 640, 3) and img.depth is not None and img.true_scene is not None


def test_a_new_image_problem_is_built_on_the_perceived_poses(example_problem):
    from tbbf_planner.scene import Scene

    problem, out = example_problem
    assert problem.perceived and isinstance(problem.true_scene, Scene)
    assert (out / "registration.json").is_file() and (out / "overlay.png").is_file()
    assert json.loads((out / "registration.json").read_text())["status"] == "ok"
    for o in problem.true_scene.objects:  # perceived within a few mm of the truth, but not the truth itself
        X = problem.X_WO_new[o.name]
        err = float(np.hypot(X[0, 3] - o.x, X[1, 3] - o.y))
        assert 0.0 < err < 0.005, (o.name, err)


def test_new_image_with_new_poses_is_a_named_error(tmp_path):
    from tbbf_planner.stages import prepare_problem

    path = _example_copy(tmp_path, new_poses={"stamp": [0.5, 0.2, 0.0]})
    with pytest.raises(ValidationError) as exc:
        prepare_problem(path)
    assert exc.value.field == "new_image" and exc.value.file == str(path) and "new_poses" in exc.value.expected


def test_a_missing_image_is_a_named_error(tmp_path):
    from tbbf_planner.stages import prepare_problem

    path = _example_copy(tmp_path, new_image="nowhere.npz")
    with pytest.raises(ValidationError) as exc:
        prepare_problem(path)
    assert exc.value.field.startswith("new_image") and "nowhere.npz" in exc.value.field
    assert exc.value.file == str(path) and exc.value.expected


def test_an_image_of_another_camera_is_a_named_error(tmp_path):
    import dataclasses

    from tbbf_planner.perception.scene_image import SceneImage
    from tbbf_planner.stages import prepare_problem

    img = SceneImage.load(IMAGE)
    other = dataclasses.replace(img, camera=dataclasses.replace(img.camera, fx=img.camera.fx * 1.2))
    other.save(tmp_path / "other.npz", jpeg_quality=90)
    path = _example_copy(tmp_path, new_image="other.npz")
    with pytest.raises(ValidationError) as exc:
        prepare_problem(path)
    assert "camera" in exc.value.message and "camera_json" in exc.value.field and exc.value.file == str(path)


def test_perceived_inputs_replace_the_clutter_by_obstacles():
    """ComScenario: the planner's scene holds the task objects and one fitted obstacle per other object of
    the image, none of the demonstration's recorded clutter."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.perception.api import OBSTACLE_PREFIX, perceived_inputs, register_demonstration
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.scene import Scene

    demo = generate_demonstration("paper_stamping", "com", 3)
    true = Scene.from_dict(demo.scene).with_object_pose("stamp", 0.45, 0.30, 0.4)
    reg = register_demonstration(demo, render_new_scene(true, np.random.default_rng(5)))
    demo_p, poses = perceived_inputs(reg, demo)
    names = [o["spec"]["name"] for o in demo_p.scene["objects"]]
    task = {"stamp", "ink_pad", "paper"}
    obstacles = [n for n in names if n.startswith(OBSTACLE_PREFIX)]
    assert set(names) - set(obstacles) == task and len(obstacles) == len(reg.obstacles)
    assert len(obstacles) >= len(true.objects) - len(task) - 1  # at most one clutter object hidden
    assert set(poses) == set(names)
    assert np.hypot(poses["stamp"][0] - 0.45, poses["stamp"][1] - 0.30) < 0.005
    for name in obstacles:  # each obstacle lies on a true clutter object
        x, y, _ = poses[name]
        d = {o.name: np.hypot(o.x - x, o.y - y) for o in true.objects}
        assert min(d, key=d.get) not in task


def test_the_handoff_judges_in_the_true_scene():
    from tbbf_planner.handoff import Handoff
    from tbbf_planner.perception.scene_image import SceneImage
    from tbbf_planner.scene import Scene

    seen = Scene().to_dict()
    true = Scene.from_dict(SceneImage.load(IMAGE).true_scene)
    ho = Handoff(None, None, None, "paper_stamping", seen, {}, (), 0.01, 0.005, perceived=True)
    assert ho.judge_scene()[1] == "perceived"
    ho_t = Handoff(None, None, None, "paper_stamping", seen, {}, (), 0.01, 0.005, true_scene=true.to_dict(),
                   perceived=True)
    assert Handoff.from_dict(ho_t.to_dict()) == ho_t
    judged, where = ho_t.judge_scene()
    assert where == "true" and judged == true and judged != Scene.from_dict(seen)
    assert Handoff(None, None, None, None, seen, {}, (), 0.01, 0.005).judge_scene()[1] == "given"


def test_tbbf_solve_runs_the_bundled_image_problem(tmp_path):
    """``tbbf solve`` on a ``new_image`` problem registers, plans on the perceived scene and keeps the true
    one for the judge (planned and retimed only: the simulation takes minutes)."""
    from tbbf_planner.cli import main

    out = tmp_path / "out"
    assert main(["solve", str(EXAMPLE), "-o", str(out), "--no-sim", "--no-plots", "-q"]) == 0
    for f in ("registration.json", "overlay.png", "segments.json", "bindings.json", "scene_new.json",
              "scene_true.json", "joint_path.npz", "trajectory.npz", "summary.json"):
        assert (out / f).is_file(), f
    new = json.loads((out / "scene_new.json").read_text())
    true = json.loads((out / "scene_true.json").read_text())
    assert {o["spec"]["name"] for o in new["objects"]} == {o["spec"]["name"] for o in true["objects"]}
    assert new != true  # planned on what was perceived
    assert json.loads((out / "summary.json").read_text())["verdict"] == "planned"


def test_the_transfer_loader_alone_names_the_missing_registration_step():
    from tbbf_planner.transfer.problem import load_problem

    with pytest.raises(ValidationError) as exc:
        load_problem(EXAMPLE)
    assert exc.value.field == "new_image" and "registration" in exc.value.message
