"""The record-free front: segments bound on the objects the demonstration image shows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tbbf_planner.data.generator import generate_demonstration
from tbbf_planner.data.tasks import TASKS
from tbbf_planner.perception.demo_scene import (PERCEIVED_PREFIX, bind_on_demo_image, perceive_demo_scene,
                                                record_names)
from tbbf_planner.scene import ObjectSpec, Scene, SceneObject


def _without_record(demo):
    """The demonstration as a person's recording gives it: the camera's calibration, no list of objects."""
    scene = {k: v for k, v in demo.scene.items() if k != "objects"}
    return dataclasses.replace(demo, scene=scene, meta={k: v for k, v in demo.meta.items() if k != "segments"})


@pytest.mark.parametrize("task", sorted(TASKS))
def test_binding_on_the_image_matches_the_labels_of_every_task(task):
    demo = generate_demonstration(task, "com", 7011, index=0)
    truth = [s.obj for s in demo.segments]
    bound = bind_on_demo_image(demo.segments, demo)
    assert [s.obj for s in bound.segments] == truth
    for d in bound.decisions:
        if d.obj is not None:
            assert d.evidence["perceived_object"].startswith(PERCEIVED_PREFIX)
            assert d.evidence["named_from"] == "record"


def test_without_a_record_the_perceived_objects_are_bound_where_the_true_ones_are():
    demo = generate_demonstration("paper_stamping", "com", 7012, index=0)
    truth = demo.scene_obj()
    blind = _without_record(demo)
    assert blind.scene_obj() is None or not blind.scene_obj().objects
    bound = bind_on_demo_image(demo.segments, blind)
    seen = {o.name: o for o in perceive_demo_scene(blind).scene.objects}
    for s, t in zip(bound.segments, demo.segments):
        assert (s.obj is None) == (t.obj is None), (s, t)
        if s.obj is None:
            continue
        assert s.obj.startswith(PERCEIVED_PREFIX)  # no record: no names but the perceived ones
        p, q = seen[s.obj], truth.object(t.obj)
        assert np.hypot(p.x - q.x, p.y - q.y) < max(q.spec.footprint_radius, 0.01), (s.obj, t.obj)
    named = {d.evidence["named_from"] for d in bound.decisions if d.obj is not None}
    assert named == {"perception"}


def test_record_names_are_one_to_one_and_need_a_near_centre():
    box = ObjectSpec("a", "box", (0.05, 0.05, 0.02), 0.1)
    perceived = Scene(objects=(SceneObject(dataclasses.replace(box, name="object_0"), 0.50, 0.0, 0.0),
                               SceneObject(dataclasses.replace(box, name="object_1"), 0.505, 0.0, 0.0),
                               SceneObject(dataclasses.replace(box, name="object_2"), 0.70, 0.2, 0.0)))
    record = Scene(objects=(SceneObject(dataclasses.replace(box, name="stamp"), 0.501, 0.0, 0.0),))
    names = record_names(perceived, record)
    assert names == {"object_0": "stamp"}  # the nearest takes the name; the second is left unnamed
    assert record_names(perceived, record, wanted={"object_2"}) == {}  # 0.28 m away: not that object
    assert record_names(perceived, None) == {}


def test_a_blank_demonstration_image_is_a_named_error():
    from tbbf_planner.errors import ValidationError

    demo = generate_demonstration("paper_stamping", "sim", 7013, index=0)
    blank = dataclasses.replace(demo, image=np.zeros_like(demo.image), depth=None)
    with pytest.raises(ValidationError) as exc:
        bind_on_demo_image(demo.segments, blank)
    assert exc.value.field == "demo.rgb" and "blank" in exc.value.message


def test_a_new_image_problem_with_predicted_segments_needs_neither_labels_nor_record(tmp_path):
    """segments: predict -> bound on the demonstration image -> registration prompted by those segments: a
    demonstration without labels and without a record of its objects is enough."""
    import json

    import yaml

    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.stages import prepare_problem

    demo = generate_demonstration("paper_stamping", "sim", 7014, index=0)
    scene = demo.scene_obj()
    for name, pose in {"stamp": (0.42, -0.12, 0.0), "ink_pad": (0.60, 0.18, 1.2), "paper": (0.55, -0.25, 0.2)}.items():
        scene = scene.with_object_pose(name, *pose)
    render_new_scene(scene, np.random.default_rng(9)).save(tmp_path / "new.npz")
    _without_record(dataclasses.replace(demo, labels=None)).save(tmp_path / "demo.npz")
    (tmp_path / "p.yaml").write_text(yaml.safe_dump({"demo": {"file": "demo.npz"}, "new_image": "new.npz",
                                                     "segments": "predict"}))
    problem = prepare_problem(tmp_path / "p.yaml", tmp_path / "out")
    bindings = json.loads((tmp_path / "out" / "bindings.json").read_text())["bindings"]
    bound = [b for b in bindings if b["object"] is not None]
    assert bound and all(b["evidence"]["named_from"] == "perception" for b in bound)
    reg = json.loads((tmp_path / "out" / "registration.json").read_text())
    assert reg["status"] == "ok"
    names = {o["name"] for o in reg["objects"]}
    assert names == {b["object"] for b in bound} and all(n.startswith(PERCEIVED_PREFIX) for n in names)
    # each perceived task object lies where one of the true task objects was moved to
    for n in names:
        X = problem.X_WO_new[n]
        d = min(np.hypot(X[0, 3] - scene.object(t).x, X[1, 3] - scene.object(t).y)
                for t in ("stamp", "ink_pad", "paper"))
        assert d < 0.005, n
    assert problem.true_scene is not None and problem.perceived
