"""Tests of the scene model (tbbf_planner.scene), its serialisation and the camera (tbbf_planner.camera)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tbbf_planner.camera import Camera, look_at
from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY
from tbbf_planner.data.layouts import sample_layout
from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import ObjectSpec, Part, Scene, SceneObject, Table, Workspace

STAMP = ObjectSpec("stamp", "box", (0.06, 0.04, 0.07), 0.1, (0.9, 0.9, 0.9), "astronaut", category="tool")
SPONGE = ObjectSpec("sponge", "box", (0.10, 0.07, 0.035), 0.05, (1.0, 1.0, 1.0), "sponge", category="tool",
                    yaw_range=(-math.pi / 2, math.pi / 2))
TRAY = ObjectSpec("tray", "box", (0.30, 0.20, 0.02), 0.5, texture="paper", category="surface")
CUP = ObjectSpec("cup", "cylinder", (0.045, 0.10), 0.2, texture="motorcycle", category="container")
MUG = ObjectSpec("mug", "composite", (), 0.3, (0.8, 0.2, 0.2), "chelsea", parts=(
    Part("cylinder", (0.04, 0.09), texture="chelsea"),
    Part("box", (0.03, 0.012, 0.05), xyz=(0.05, 0.0, 0.02), texture="plain"),
), category="container")
TASK = [STAMP, SPONGE, TRAY, CUP]


def _scene(seed: int = 0, scenario: str = "com") -> Scene:
    return sample_layout(TASK, scenario, np.random.default_rng(seed))


# --------------------------------------------------------------------------------------------------------
# model and serialisation
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spec", [STAMP, CUP, MUG, *DISTRACTOR_LIBRARY[:3]])
def test_object_spec_dict_roundtrip(spec: ObjectSpec) -> None:
    d = spec.to_dict()
    assert json.loads(json.dumps(d)) == d
    again = ObjectSpec.from_dict(json.loads(json.dumps(d)))
    assert again == spec
    assert again.to_dict() == d


def test_object_spec_material_roundtrip() -> None:
    soft = ObjectSpec("pad", "box", (0.1, 0.05, 0.03), 0.1, contact_modulus=3e4, friction=0.5)
    d = soft.to_dict()
    assert d["contact_modulus"] == 3e4 and d["friction"] == 0.5
    assert ObjectSpec.from_dict(json.loads(json.dumps(d))) == soft
    plain = ObjectSpec("block", "box", (0.1, 0.05, 0.03), 0.1)
    assert "contact_modulus" not in plain.to_dict() and "friction" not in plain.to_dict()
    assert ObjectSpec.from_dict(plain.to_dict()).contact_modulus is None


def test_scene_json_roundtrip_is_exact(tmp_path) -> None:
    scene = _scene(3)
    text = scene.to_json()
    again = Scene.from_json(text)
    assert again == scene
    assert again.to_dict() == scene.to_dict()
    assert again.to_json() == text
    for a, b in zip(scene.objects, again.objects):
        assert np.array_equal(a.X_WO, b.X_WO)
    assert np.array_equal(again.camera.X_BC, scene.camera.X_BC)
    path = scene.save(tmp_path / "scene.json")
    assert Scene.load(path) == scene


def test_footprint_and_height() -> None:
    box = ObjectSpec("b", "box", (0.3, 0.4, 0.1), 1.0)
    assert box.footprint_radius == pytest.approx(0.25)
    assert box.height == pytest.approx(0.1)
    cyl = ObjectSpec("c", "cylinder", (0.05, 0.2), 1.0)
    assert cyl.footprint_radius == pytest.approx(0.05, rel=1e-3)
    assert cyl.footprint_radius >= 0.05  # conservative bound
    assert cyl.height == pytest.approx(0.2)
    # mug: handle box reaches x = 0.05 + 0.015, y = +-0.006
    assert MUG.footprint_radius == pytest.approx(math.hypot(0.065, 0.006), rel=1e-6)
    assert MUG.height == pytest.approx(0.09)
    assert MUG.textures == {"chelsea", "plain"}


def test_X_WO_places_object_frame() -> None:
    o = SceneObject(STAMP, 0.5, -0.1, math.pi / 2)
    X = o.X_WO
    assert X.shape == (4, 4)
    # the object's +x axis points along +y of W after a quarter turn
    np.testing.assert_allclose(X @ [1.0, 0.0, 0.0, 1.0], [0.5, 0.9, 0.0, 1.0], atol=1e-12)


def test_with_object_pose_returns_new_scene() -> None:
    scene = _scene(1)
    moved = scene.with_object_pose("cup", 0.6, 0.2, 1.0)
    assert moved.object("cup").x == 0.6 and moved.object("cup").yaw == 1.0
    assert scene.object("cup").x != 0.6
    assert moved.object("stamp") == scene.object("stamp")
    with pytest.raises(ValidationError) as e:
        scene.object("no_such_thing")
    assert e.value.field == "name" and "cup" in str(e.value)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"size": (0.1, -0.1, 0.1)}, "size"),
        ({"size": (0.1, 0.1)}, "size"),
        ({"shape": "sphere"}, "shape"),
        ({"mass": 0.0}, "mass"),
        ({"color": (1.2, 0.0, 0.0)}, "color"),
        ({"texture": "no_such_texture"}, "texture"),
        ({"category": ""}, "category"),
        ({"yaw_range": (1.0, -1.0)}, "yaw_range"),
        ({"parts": (Part("box", (0.1, 0.1, 0.1)),)}, "parts"),
        ({"name": ""}, "name"),
        ({"contact_modulus": -1.0}, "contact_modulus"),
        ({"friction": 0.0}, "friction"),
    ],
)
def test_object_spec_validation_names_the_field(kwargs, field) -> None:
    args = {"name": "x", "shape": "box", "size": (0.1, 0.1, 0.1), "mass": 0.1} | kwargs
    with pytest.raises(ValidationError) as e:
        ObjectSpec(**args)
    assert e.value.field == field
    assert e.value.expected


def test_composite_validation() -> None:
    with pytest.raises(ValidationError) as e:
        ObjectSpec("c", "composite", (), 0.1)
    assert e.value.field == "parts"
    with pytest.raises(ValidationError) as e:
        ObjectSpec("c", "composite", (), 0.1, parts=(Part("box", (0.1, 0.1, 0.1), xyz=(0, 0, -0.05)),))
    assert e.value.field == "parts[0].xyz"
    with pytest.raises(ValidationError) as e:
        ObjectSpec("c", "composite", (0.1, 0.1, 0.1), 0.1, parts=(Part("box", (0.1, 0.1, 0.1)),))
    assert e.value.field == "size"
    with pytest.raises(ValidationError) as e:
        Part("composite", ())
    assert e.value.field == "shape"


def test_camera_and_scene_validation() -> None:
    with pytest.raises(ValidationError) as e:
        Camera(fx=-1.0)
    assert e.value.field == "fx"
    with pytest.raises(ValidationError) as e:
        Camera(width_px=0)
    assert e.value.field == "width_px"
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValidationError) as e:
        Camera(X_BC=bad)
    assert e.value.field == "X_BC" and "rotation" in e.value.message
    with pytest.raises(ValidationError) as e:
        Scene(X_WB=np.eye(3))
    assert e.value.field == "X_WB"
    with pytest.raises(ValidationError) as e:
        Table(size=(1.0, 0.0))
    assert e.value.field == "size"
    o = SceneObject(STAMP, 0.5, 0.0, 0.0)
    with pytest.raises(ValidationError) as e:
        Scene(objects=(o, SceneObject(STAMP, 0.6, 0.0, 0.0)))
    assert e.value.field == "objects[1].spec.name"
    with pytest.raises(ValidationError) as e:
        SceneObject(STAMP, float("nan"), 0.0, 0.0)
    assert e.value.field == "x"


def test_from_dict_errors_give_the_path(tmp_path) -> None:
    d = _scene(0).to_dict()
    d["objects"][2]["spec"]["size"] = [0.1, 0.2]
    with pytest.raises(ValidationError) as e:
        Scene.from_dict(d, file="s.json")
    assert e.value.field == "objects[2].spec.size"
    assert e.value.file == "s.json"
    assert "s.json" in str(e.value) and "objects[2].spec.size" in str(e.value)

    d = _scene(0).to_dict()
    del d["objects"][0]["spec"]["mass"]
    with pytest.raises(ValidationError) as e:
        Scene.from_dict(d)
    assert e.value.field == "objects[0].spec.mass"

    d = _scene(0).to_dict()
    del d["camera"]["fx"]
    with pytest.raises(ValidationError) as e:
        Scene.from_dict(d)
    assert e.value.field == "camera.fx"

    d = _scene(0).to_dict()
    d["objects"][1]["x"] = "left"
    with pytest.raises(ValidationError) as e:
        Scene.from_dict(d)
    assert e.value.field == "objects[1].x"

    with pytest.raises(ValidationError) as e:
        Scene.from_json("{not json", file="broken.json")
    assert e.value.file == "broken.json"

    p = tmp_path / "missing.json"
    with pytest.raises(ValidationError) as e:
        Scene.load(p)
    assert e.value.file == str(p)


# --------------------------------------------------------------------------------------------------------
# camera
# --------------------------------------------------------------------------------------------------------


def test_camera_project_backproject_roundtrip_on_table() -> None:
    cam = Camera.default()
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(0.25, 0.8, 200), rng.uniform(-0.45, 0.45, 200), np.zeros(200)]
    uv = cam.project(p)
    assert uv.shape == (200, 2)
    np.testing.assert_allclose(cam.backproject(uv), p, atol=1e-9)
    # a single point keeps its shape; a plane above the table works too
    q = np.array([0.5, 0.1, 0.07])
    np.testing.assert_allclose(cam.backproject(cam.project(q), plane_z=0.07), q, atol=1e-9)
    assert cam.project(q).shape == (2,)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(0.25, 0.8), y=st.floats(-0.45, 0.45), z=st.floats(0.0, 0.3))
def test_camera_roundtrip_property(x: float, y: float, z: float) -> None:
    cam = Camera.default()
    p = np.array([x, y, z])
    np.testing.assert_allclose(cam.backproject(cam.project(p), plane_z=z), p, atol=1e-8)


def test_camera_intrinsics_and_look_at() -> None:
    cam = Camera.looking_at((1.0, 0.2, 0.9), (0.4, -0.1, 0.0))
    K = cam.K
    assert K.shape == (3, 3) and K[0, 0] == cam.fx and K[1, 2] == cam.cy
    # the target projects to the principal point; points behind the camera give NaN
    np.testing.assert_allclose(cam.project(np.array([0.4, -0.1, 0.0])), [cam.cx, cam.cy], atol=1e-9)
    assert np.all(np.isnan(cam.project(np.array([2.0, 0.6, 1.8]))))
    # OpenCV convention: image "down" is world "down" for a camera looking at the table
    R = look_at((1.0, 0.0, 1.0), (0.0, 0.0, 0.0))[:3, :3]
    assert R[:, 1] @ [0.0, 0.0, 1.0] < 0
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # rays above the horizon never meet the table
    up_pixel = cam.project(np.array([0.4, -0.1, 0.0])) - [0.0, 10000.0]
    assert np.all(np.isnan(cam.backproject(up_pixel)))


def test_default_camera_sees_the_workspace_from_above() -> None:
    cam = Camera.default()
    xs, ys = np.meshgrid(np.linspace(0.25, 0.8, 23), np.linspace(-0.45, 0.45, 37))
    ws = Workspace()
    inside = ws.contains(xs, ys)
    for z in (0.0, 0.25):
        p = np.c_[xs[inside], ys[inside], np.full(inside.sum(), z)]
        assert np.all(cam.in_image(cam.project(p), margin_px=5))
    # and the whole rectangle x in [0.25, 0.8], |y| <= 0.45 on the table plane
    p = np.c_[xs.ravel(), ys.ravel(), np.zeros(xs.size)]
    assert np.all(cam.in_image(cam.project(p)))
    # mostly from above: the optical axis points more than 45 deg downward
    assert cam.X_BC[2, 2] < -math.sqrt(0.5)
    assert np.all(cam.depth(p) > 0.5)


def test_scene_projection_goes_through_X_WB() -> None:
    X_WB = np.eye(4)
    X_WB[:3, 3] = [0.2, -0.1, 0.0]
    c, s = math.cos(0.3), math.sin(0.3)
    X_WB[:2, :2] = [[c, -s], [s, c]]
    scene = Scene(X_WB=X_WB)
    p_B = np.array([[0.5, 0.1, 0.0], [0.6, -0.2, 0.05]])
    p_W = p_B @ X_WB[:3, :3].T + X_WB[:3, 3]
    np.testing.assert_allclose(scene.project(p_W), scene.camera.project(p_B), atol=1e-9)
    np.testing.assert_allclose(scene.X_WC, X_WB @ scene.camera.X_BC)
    np.testing.assert_allclose(scene.backproject(scene.project(p_W[:1])), p_W[:1], atol=1e-9)



def test_scene_imports_nothing_from_data() -> None:
    code = "import sys, tbbf_planner.scene; print(sorted(m for m in sys.modules if m.startswith('tbbf_planner.data')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
