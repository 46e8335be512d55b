"""The perceived problem's task objects: shapes and demonstration poses fitted in the demonstration image,
not read from its scene record (tbbf_planner.perception.geometry)."""

import dataclasses
import math

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError


@pytest.fixture(scope="module")
def registered():
    """(demonstration, its true scene record, registration) of paper_stamping sim 7, the stamp moved."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.perception.api import register_demonstration
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.scene import Scene

    demo = generate_demonstration("paper_stamping", "sim", 7)
    true = Scene.from_dict(demo.scene).with_object_pose("stamp", 0.45, 0.30, 0.4)
    reg = register_demonstration(demo, render_new_scene(true, np.random.default_rng(5)))
    assert reg.status.value == "ok", reg.notes
    return demo, Scene.from_dict(demo.scene), reg


def _corrupted(demo):
    """``demo`` whose scene record lies about every task object: 1.6x its size, 7 cm off, turned 0.5 rad,
    three times its mass (the images are the true ones)."""
    record = dict(demo.scene)
    objs = []
    for o in record["objects"]:
        spec = dict(o["spec"])
        spec["size"] = [1.6 * s for s in spec["size"]]
        spec["mass"] = 3.0 * spec["mass"]
        objs.append({**o, "spec": spec, "x": o["x"] + 0.07, "y": o["y"] - 0.07, "yaw": o["yaw"] + 0.5})
    record["objects"] = objs
    return dataclasses.replace(demo, scene=record)


def _task(demo_p):
    from tbbf_planner.perception.api import OBSTACLE_PREFIX
    from tbbf_planner.scene import SceneObject

    return {o["spec"]["name"]: SceneObject.from_dict(o) for o in demo_p.scene["objects"]
            if not o["spec"]["name"].startswith(OBSTACLE_PREFIX)}


def _size_err(spec, true_spec):
    """m, the largest difference of the fitted size from the true one (box sides sorted: a footprint's
    length is its longer side)."""
    if spec.shape == "box":
        return float(np.max(np.abs(np.r_[np.sort(spec.size[:2]), spec.size[2]]
                                   - np.r_[np.sort(true_spec.size[:2]), true_spec.size[2]])))
    return float(np.max(np.abs(np.asarray(spec.size) - true_spec.size)))


def test_task_objects_are_the_fitted_shapes_not_the_record(registered):
    from tbbf_planner.perception.api import perceived_inputs
    from tbbf_planner.transfer.symmetry import yaw_symmetry

    demo, true_demo, reg = registered
    lying = _corrupted(demo)
    demo_p, poses = perceived_inputs(reg, lying, geometry="perceived")
    assert demo_p.meta["perceived_scene"]["geometry"] == "perceived"
    task = _task(demo_p)
    assert set(task) == {"stamp", "ink_pad", "paper"}
    for name, obj in task.items():
        t = true_demo.object(name)
        o = reg.object(name)
        assert obj.spec.shape == o.shape == t.spec.shape, name
        # the fitted size and pose: near the truth the images show, far from the record's lie (>= 7 cm)
        assert _size_err(obj.spec, t.spec) < 0.012, (name, obj.spec.size, t.spec.size)
        assert np.hypot(obj.x - t.x, obj.y - t.y) < 0.005, name
        assert (obj.x, obj.y, obj.yaw) == (o.demo_pose.x, o.demo_pose.y, o.demo_pose.yaw)
        assert poses[name][:2] == pytest.approx([o.new_pose.x, o.new_pose.y], abs=1e-5)
        assert poses[name][2] == pytest.approx(math.remainder(o.new_pose.yaw, 2 * math.pi), abs=1e-5)
        # what no image shows comes from the record (here the lying one)
        assert obj.spec.mass == pytest.approx(3.0 * t.spec.mass) and obj.spec.category == t.spec.category
        # the symmetry is the fitted shape's
        assert yaw_symmetry(obj.spec) == (0.0 if obj.spec.shape == "cylinder" else math.pi)
    assert task["stamp"].spec.size[1] == pytest.approx(0.08, abs=0.01)
    # the recorded geometry is the record's (the lie), which the perceived one above is not
    rec_p, _ = perceived_inputs(reg, lying, geometry="recorded")
    rec = _task(rec_p)
    assert rec_p.meta["perceived_scene"]["geometry"] == "recorded"
    for name in task:
        assert _size_err(rec[name].spec, true_demo.object(name).spec) > 0.012
        assert np.hypot(rec[name].x - true_demo.object(name).x, rec[name].y - true_demo.object(name).y) > 0.09


def test_an_object_without_a_record_gets_the_default_mass(registered):
    from tbbf_planner.perception.api import perceived_inputs
    from tbbf_planner.perception.geometry import DEFAULT_MASS

    demo, _, reg = registered
    record = dict(demo.scene)
    record["objects"] = [o for o in record["objects"] if o["spec"]["name"] != "stamp"]
    bare = dataclasses.replace(demo, scene=record)
    demo_p, _ = perceived_inputs(reg, bare, geometry="perceived")
    assert demo_p.meta["perceived_scene"]["recordless"] == ["stamp"]
    stamp = _task(demo_p)["stamp"]
    assert stamp.spec.mass == DEFAULT_MASS and stamp.spec.category == "object"
    with pytest.raises(ValidationError, match="not in the demonstration's scene record") as exc:
        perceived_inputs(reg, bare, geometry="recorded")
    assert exc.value.field == "scene.objects"


def test_an_unknown_geometry_is_a_named_error(registered):
    from tbbf_planner.perception.api import perceived_inputs

    demo, _, reg = registered
    with pytest.raises(ValidationError) as exc:
        perceived_inputs(reg, demo, geometry="true")
    assert exc.value.field == "geometry" and "perceived" in exc.value.expected
