"""ActionREG on rendered scenes with known answers: identity, pose, ambiguity, the wrong scene, the result."""

import json
import math

import numpy as np
import pytest

from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.register import RegisterConfig, register_views
from tbbf_planner.perception.result import ObjectStatus, RegistrationStatus
from tbbf_planner.therbligs import Therblig


def _prompts(scene):
    """A Grasp on the block (1 cm below its top), a Use over the pad (5 cm above it, 2 cm off its centre),
    a Grasp and a Release on the can: what a demonstration's keyframes give."""
    out = []
    for i, (name, th, dz, dx) in enumerate([("block", Therblig.GRASP, -0.01, 0.0), ("pad", Therblig.USE, 0.05, 0.02),
                                            ("can", Therblig.GRASP, -0.02, 0.0), ("can", Therblig.RELEASE, -0.02, 0.005)]):
        o = scene.object(name)
        out.append(Prompt(i, th, 10 * i, (o.x + dx, o.y, o.spec.height + dz), (math.nan, math.nan), name))
    return out


@pytest.fixture(scope="module")
def registration(demo_scene, demo_view, new_view):
    return register_views(demo_view[0], new_view[0], _prompts(demo_scene))


def test_objects_found_with_their_poses(registration, demo_scene, new_scene, yaw_err):
    reg = registration
    assert reg.status == RegistrationStatus.OK, reg.notes
    assert {o.name for o in reg.objects} == {"block", "pad", "can"}
    for o in reg.objects:
        true_new, true_demo = new_scene.object(o.name), demo_scene.object(o.name)
        assert o.status == ObjectStatus.OK
        assert len(o.prompts) == (2 if o.name == "can" else 1)
        assert math.hypot(o.new_pose.x - true_new.x, o.new_pose.y - true_new.y) < 0.003, o.name
        assert math.hypot(o.demo_pose.x - true_demo.x, o.demo_pose.y - true_demo.y) < 0.003, o.name
        assert abs(o.new_pose.height - true_new.spec.height) < 0.003
        assert o.shape == true_new.spec.shape
        if o.shape == "box":
            assert o.symmetry == pytest.approx(math.pi)
            assert math.degrees(yaw_err(o.new_pose.yaw, true_new.yaw)) < 1.5, o.name
        else:
            assert o.symmetry == 0.0
    block = reg.object("block")
    # identity by SIFT: its inliers pass the threshold and no other candidate has any support
    assert block.method == "sift" and block.match["inliers"] >= RegisterConfig().min_inliers
    assert all(a["inliers"] < 3 for a in block.alternatives if a["candidate"] != block.candidate)
    # the textured block's full turn comes from SIFT (its rotation picks the half turn; the yaw itself is
    # the footprint's, checked above): the rotation is within a few degrees of the true turn
    true_turn = new_scene.object("block").yaw - demo_scene.object("block").yaw
    assert math.degrees(yaw_err(block.match["rotation"], true_turn, 2 * math.pi)) < 4.0
    assert math.degrees(yaw_err(block.new_pose.yaw, new_scene.object("block").yaw, 2 * math.pi)) < 1.5
    assert len(reg.obstacles) == 1  # the clutter box
    ob = reg.obstacles[0]
    assert math.hypot(ob.footprint["x"] - 0.35, ob.footprint["y"] - 0.25) < 0.004
    assert abs(ob.height - 0.12) < 0.004


def test_result_is_json_and_has_an_overlay(registration, tmp_path):
    from tbbf_planner.perception.overlay import overlay_image

    path = registration.save(tmp_path / "registration.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "tbbf.registration" and doc["status"] == "ok"
    assert {o["name"] for o in doc["objects"]} == {"block", "pad", "can"}
    assert set(doc["objects"][0]["new_pose"]) == {"x", "y", "yaw", "height", "footprint"}
    assert len(doc["obstacles"]) == 1
    poses = registration.new_poses()
    assert set(poses) == {"block", "pad", "can"} and all(len(v) == 3 for v in poses.values())
    img = overlay_image(registration)
    assert img.shape == (480, 1280, 3) and img.dtype == np.uint8
    assert (img != np.concatenate([registration.segmentations[0].view.rgb,
                                   registration.segmentations[1].view.rgb], axis=1)).any(axis=2).sum() > 500


def test_two_equal_candidates_are_reported_as_ambiguous(demo_scene, demo_view, make_view, scene_of_fixture):
    import dataclasses

    scene_of, specs = scene_of_fixture
    twin = dataclasses.replace(specs["BOX"], name="block_twin")
    new = scene_of({"block": (0.55, 0.20, 1.9), "block_twin": (0.40, -0.15, -0.7)}, (specs["BOX"], twin))
    view, _ = make_view(new, 21, new_light=True)
    reg = register_views(demo_view[0], view, _prompts(demo_scene)[:1])
    o = reg.object("block")
    assert reg.status == RegistrationStatus.AMBIGUOUS and o.status == ObjectStatus.AMBIGUOUS
    assert o.confidence == 0.0 and "block" not in reg.new_poses()
    with_pose = [a for a in o.alternatives if "pose" in a]
    assert len(with_pose) == 1 and with_pose[0]["candidate"] != o.candidate
    found = sorted([(o.new_pose.x, o.new_pose.y), (with_pose[0]["pose"]["x"], with_pose[0]["pose"]["y"])])
    assert np.allclose(found, [(0.40, -0.15), (0.55, 0.20)], atol=0.004)
    assert any("ambiguous" in n for n in reg.notes)


def test_the_wrong_scene_finds_nothing(demo_scene, demo_view, make_view, scene_of_fixture):
    scene_of, specs = scene_of_fixture
    other = scene_of({"clutter": (0.5, 0.0, 0.3)}, (specs["CLUTTER"],))
    view, _ = make_view(other, 22, new_light=True)
    reg = register_views(demo_view[0], view, _prompts(demo_scene))
    assert reg.status == RegistrationStatus.INCOMPLETE
    assert all(o.status == ObjectStatus.NOT_FOUND and o.new_pose is None for o in reg.objects)
    assert reg.new_poses() == {} and len(reg.obstacles) == 1


def test_a_prompt_over_bare_table_selects_nothing(demo_view, new_view):
    p = Prompt(0, Therblig.GRASP, 3, (0.75, -0.35, 0.02), (math.nan, math.nan), "ghost")
    reg = register_views(demo_view[0], new_view[0], [p])
    assert reg.object("ghost").status == ObjectStatus.NOT_IN_DEMO
    assert reg.status == RegistrationStatus.INCOMPLETE and "ghost" in reg.notes[0]


def test_bad_new_image_names_which_image(demo_scene, demo_view, new_view):
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.perception.planar import View

    from tbbf_planner.perception.segment import ClassicalBackend

    v = new_view[0]
    # without depth the default takes the RGB-only path (tests/perception/test_perc_rgb_only.py); a depth
    # backend asked for by name still refuses the image, and names it
    with pytest.raises(ValidationError) as ei:
        register_views(demo_view[0], View(v.rgb, None, v.camera, v.X_WB), _prompts(demo_scene), files=("d", "n.npz"),
                       backend=ClassicalBackend())
    assert ei.value.field == "new_image.depth" and ei.value.file == "n.npz"
