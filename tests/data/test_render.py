"""Tests of the synthetic textures and the OpenCV renderer."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from tbbf_planner.data.layouts import sample_layout
from tbbf_planner.data.render import Lighting, RenderResult, render
from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import ObjectSpec, Scene, SceneObject
from tbbf_planner.textures import MATERIAL_TEXTURES, TEXTURE_NAMES, get_texture

TASK = [
    ObjectSpec("stamp", "box", (0.06, 0.04, 0.07), 0.1, (0.9, 0.9, 0.9), "astronaut", category="tool"),
    ObjectSpec("sponge", "box", (0.10, 0.07, 0.035), 0.05, (1.0, 1.0, 1.0), "sponge", category="tool"),
    ObjectSpec("tray", "box", (0.30, 0.20, 0.02), 0.5, texture="paper", category="surface"),
    ObjectSpec("cup", "cylinder", (0.045, 0.10), 0.2, texture="motorcycle", category="container"),
]


@pytest.fixture(scope="module")
def scene() -> Scene:
    return sample_layout(TASK, "com", np.random.default_rng(0), distractors=6)


@pytest.fixture(scope="module")
def result(scene: Scene) -> RenderResult:
    return render(scene, rng=np.random.default_rng(5))


# --------------------------------------------------------------------------------------------------------
# textures
# --------------------------------------------------------------------------------------------------------


def test_textures_build_and_are_cached() -> None:
    assert len(TEXTURE_NAMES) >= 25 and len(set(TEXTURE_NAMES)) == len(TEXTURE_NAMES)
    assert set(MATERIAL_TEXTURES) <= set(TEXTURE_NAMES) and "wood" in TEXTURE_NAMES
    for name in TEXTURE_NAMES:
        t = get_texture(name, (48, 64))
        assert t.shape == (48, 64, 3) and t.dtype == np.uint8
    a = get_texture("astronaut", 64)
    assert a is get_texture("astronaut", 64)
    assert not a.flags.writeable
    with pytest.raises(ValidationError) as e:
        get_texture("no_such", 64)
    assert e.value.field == "texture" and "astronaut" in str(e.value)
    with pytest.raises(ValidationError) as e:
        get_texture("wood", (0, 10))
    assert e.value.field == "size_px"


def test_photo_textures_are_distinct_and_feature_rich() -> None:
    photos = [n for n in TEXTURE_NAMES if n not in MATERIAL_TEXTURES]
    imgs = {n: get_texture(n, 96).astype(np.float32) for n in photos}
    for i, a in enumerate(photos):
        for b in photos[i + 1:]:
            assert np.abs(imgs[a] - imgs[b]).mean() > 10.0, (a, b)
    sift = cv2.SIFT_create()
    for n in ("astronaut", "coffee", "chelsea", "motorcycle", "ihc", "coins"):
        kp = sift.detect(cv2.cvtColor(get_texture(n, 256), cv2.COLOR_RGB2GRAY), None)
        assert len(kp) >= 50, n


# --------------------------------------------------------------------------------------------------------
# renderer
# --------------------------------------------------------------------------------------------------------


def test_image_shape_and_annotations(scene: Scene, result: RenderResult) -> None:
    H, W = scene.camera.height_px, scene.camera.width_px
    assert result.rgb.shape == (H, W, 3) and result.rgb.dtype == np.uint8
    assert result.depth is not None and result.depth.shape == (H, W) and result.depth.dtype == np.float32
    assert result.labels.shape == (H, W)
    assert set(result.masks) == set(scene.object_names)
    stack = np.stack([result.masks[n] for n in scene.object_names])
    assert stack.dtype == bool and stack.shape == (len(scene.objects), H, W)
    assert stack.sum(axis=0).max() <= 1, "masks of different objects overlap"
    for k, name in enumerate(scene.object_names, start=1):
        np.testing.assert_array_equal(result.masks[name], result.labels == k)
        assert not np.any(result.top_masks[name] & ~result.masks[name])
    # the image is neither blank nor saturated
    assert 40 < result.rgb.mean() < 220 and result.rgb.std() > 15


def test_every_unoccluded_object_is_found_where_projected(scene: Scene, result: RenderResult) -> None:
    for o in scene.objects:
        m = result.masks[o.name]
        assert m.any(), o.name
        x0, y0, x1, y1 = result.boxes_px[o.name]
        vs, us = np.nonzero(m)
        assert x0 == us.min() and x1 == us.max() + 1 and y0 == vs.min() and y1 == vs.max() + 1
        assert not m[:, :x0].any() and not m[:, x1:].any() and not m[:y0].any() and not m[y1:].any()
        if o.spec.shape == "composite" or result.visible_fraction[o.name] < 1.0:
            continue
        top = scene.project(np.array([o.x, o.y, o.spec.height]))
        assert m[int(round(top[1])), int(round(top[0]))], o.name
        tv, tu = np.nonzero(result.top_masks[o.name])
        tol = 1.0 + 0.06 * math.sqrt(len(tu))  # a large face's centroid shifts towards the camera in perspective
        assert math.hypot(tu.mean() - top[0], tv.mean() - top[1]) < tol, o.name
        # the depth image agrees with the camera
        d = result.depth[int(round(top[1])), int(round(top[0]))]
        assert d == pytest.approx(float(scene.camera.depth(np.array([o.x, o.y, o.spec.height]))), abs=0.01)


def test_occlusion_is_handled() -> None:
    flat = ObjectSpec("flat", "box", (0.12, 0.12, 0.01), 0.1, texture="coffee")
    tall = ObjectSpec("tall", "box", (0.12, 0.04, 0.25), 0.3, texture="chelsea")
    alone = render(Scene(objects=(SceneObject(flat, 0.45, 0.0, 0.0),)))
    # the camera looks along -x: an object at larger x stands between it and the flat one
    both_scene = Scene(objects=(SceneObject(flat, 0.45, 0.0, 0.0), SceneObject(tall, 0.56, 0.0, 0.0)))
    both = render(both_scene)
    assert alone.visible_fraction["flat"] == 1.0
    assert 0.0 < both.visible_fraction["flat"] < 0.9
    assert both.masks["flat"].sum() < alone.masks["flat"].sum()
    assert not np.any(both.masks["flat"] & both.masks["tall"])
    assert both.visible_fraction["tall"] == 1.0
    # the occluded pixels belong to the occluder
    hidden = alone.masks["flat"] & ~both.masks["flat"]
    assert np.all(both.masks["tall"][hidden])


def test_same_seed_same_image_and_nominal_render_is_deterministic(scene: Scene, result: RenderResult) -> None:
    again = render(scene, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(again.rgb, result.rgb)
    other = render(scene, rng=np.random.default_rng(6))
    assert not np.array_equal(other.rgb, result.rgb)
    for n in scene.object_names:  # lighting and noise change pixels, not geometry
        np.testing.assert_array_equal(other.masks[n], result.masks[n])
    a, b = render(scene), render(scene)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert a.lighting == Lighting()


def test_lighting_changes_brightness(scene: Scene) -> None:
    dim = render(scene, lighting=Lighting(brightness=0.7))
    bright = render(scene, lighting=Lighting(brightness=1.1))
    assert bright.rgb.mean() > dim.rgb.mean() + 15
    with pytest.raises(ValidationError) as e:
        Lighting(direction_W=(0.0, 0.0, -1.0))
    assert e.value.field == "lighting.direction_W"
    with pytest.raises(ValidationError) as e:
        render("not a scene")  # type: ignore[arg-type]
    assert e.value.field == "scene"
    with pytest.raises(ValidationError):
        render(scene, noise_std=-1.0)


def _rectified(scene: Scene, rgb: np.ndarray, mask: np.ndarray, z: float, res: float = 0.001):
    """Bird's-eye view of the plane z (m) around x 0.35..0.65, y -0.1..0.2 at ``res`` m/px: col = x, row = y."""
    X = np.array([[0.35, -0.1, z], [0.65, -0.1, z], [0.65, 0.2, z], [0.35, 0.2, z]])
    src = scene.project(X).astype(np.float32)
    dst = np.float32([[(x - 0.35) / res, (y + 0.1) / res] for x, y, _ in X])
    H = cv2.getPerspectiveTransform(src, dst)
    g = cv2.warpPerspective(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), H, (300, 300))
    m = cv2.warpPerspective(mask.astype(np.uint8) * 255, H, (300, 300), flags=cv2.INTER_NEAREST)
    return g, m


@pytest.mark.parametrize(("shape", "size", "texture"), [("box", (0.12, 0.09, 0.03), "astronaut"),
                                                         ("cylinder", (0.05, 0.08), "motorcycle")])
def test_texture_turns_with_yaw_and_sift_recovers_it(shape, size, texture) -> None:
    spec = ObjectSpec("obj", shape, size, 0.2, (1.0, 1.0, 1.0), texture)
    yaw = math.radians(40.0)
    views = []
    for k, a in enumerate((0.0, yaw)):
        s = Scene(objects=(SceneObject(spec, 0.5, 0.05, a),))
        r = render(s, rng=np.random.default_rng(10 + k))
        views.append(_rectified(s, r.rgb, r.top_masks["obj"], spec.height))
    sift = cv2.SIFT_create()
    (g1, m1), (g2, m2) = views
    k1, d1 = sift.detectAndCompute(g1, m1)
    k2, d2 = sift.detectAndCompute(g2, m2)
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 5}, {"checks": 50})
    good = [p[0] for p in flann.knnMatch(d1, d2, k=2) if len(p) == 2 and p[0].distance < 0.75 * p[1].distance]
    assert len(good) >= 10
    p1 = np.float32([k1[m.queryIdx].pt for m in good])
    p2 = np.float32([k2[m.trainIdx].pt for m in good])
    M, inliers = cv2.estimateAffinePartial2D(p1, p2, method=cv2.RANSAC, ransacReprojThreshold=2.0)
    assert int(inliers.sum()) >= 8
    angle = math.degrees(math.atan2(M[1, 0], M[0, 0]))
    assert angle == pytest.approx(40.0, abs=3.0)
    # the rotation is about the object's centre: it maps to itself
    c = np.array([(0.5 - 0.35) / 0.001, (0.05 + 0.1) / 0.001])
    np.testing.assert_allclose(M[:, :2] @ c + M[:, 2], c, atol=3.0)


def test_render_is_fast(scene: Scene) -> None:
    """A loose bound on this process's CPU time (the wall clock of a shared machine says little): a render
    well within the perception's 0.5 s per scene; the figures themselves come from the perception
    benchmark."""
    render(scene, rng=np.random.default_rng(0))  # warm the texture caches
    times = []
    for i in range(5):
        t0 = time.process_time()
        render(scene, rng=np.random.default_rng(i))
        times.append(time.process_time() - t0)
    assert len(scene.objects) == 10
    assert float(np.median(times)) < 0.5
