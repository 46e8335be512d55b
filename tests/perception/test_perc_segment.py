"""The classical backend: table plane from depth, candidates, their top faces and footprints; the depth
sensor model; named errors for images it cannot use."""

import math

import numpy as np
import pytest

from tbbf_planner.data.depth_sensor import depth_from_mm, depth_to_mm, simulate_depth_sensor
from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.planar import View
from tbbf_planner.perception.segment import ClassicalBackend


def _match(seg, mask):
    """The candidate overlapping ``mask`` most, and its IoU."""
    best = max(seg.candidates, key=lambda c: (c.mask & mask).sum())
    return best, (best.mask & mask).sum() / (best.mask | mask).sum()


def test_candidates_have_the_true_footprints(demo_scene, demo_view, yaw_err):
    view, shot = demo_view
    seg = ClassicalBackend().segment(view)
    assert seg.plane.normal[2] > math.cos(math.radians(0.2)) and abs(seg.plane.offset) < 0.002
    assert len(seg.candidates) == len(demo_scene.objects)
    for obj in demo_scene.objects:
        c, iou = _match(seg, shot.masks[obj.name])
        assert iou > 0.75, obj.name
        fp = c.footprint
        assert math.hypot(fp.x - obj.x, fp.y - obj.y) < 0.003, obj.name
        assert abs(c.height - obj.spec.height) < 0.003, obj.name
        assert fp.kind == obj.spec.shape, obj.name
        if obj.spec.shape == "box":
            assert math.degrees(yaw_err(fp.yaw, obj.yaw)) < 1.5, obj.name
            assert fp.length == pytest.approx(obj.spec.size[0], abs=0.006)
            assert fp.width == pytest.approx(obj.spec.size[1], abs=0.006)
        else:
            assert fp.radius == pytest.approx(obj.spec.size[0], abs=0.004)


def test_a_sheet_without_height_is_found_by_colour(make_view, scene_of_fixture):
    from tbbf_planner.scene import ObjectSpec

    scene_of, _ = scene_of_fixture
    paper = ObjectSpec("paper", "box", (0.21, 0.15, 0.002), 0.005, (0.97, 0.97, 0.97), "paper")
    scene = scene_of({"paper": (0.5, 0.1, 0.2)}, (paper,))
    view, shot = make_view(scene, 3)
    seg = ClassicalBackend().segment(view)
    c, iou = _match(seg, shot.masks["paper"])
    assert iou > 0.85
    assert math.hypot(c.footprint.x - 0.5, c.footprint.y - 0.1) < 0.003


def test_depth_sensor_model():
    rng = np.random.default_rng(0)
    z = np.full((60, 80), 1.0, np.float32)
    z[20:40, 30:50] = 0.9  # a box 10 cm nearer
    out = simulate_depth_sensor(z, rng)
    ok = np.isfinite(out)
    assert 0.0 < (~ok).mean() < 0.1
    assert np.all(np.abs(out[ok] - z[ok]) < 0.01)
    assert np.allclose(out[ok] * 1000, np.round(out[ok] * 1000), atol=1e-3)  # whole millimetres
    # holes lie on the far side of the box's edges, never on the box
    assert ok[21:39, 31:49].mean() > 0.98
    ring = np.zeros_like(ok)
    ring[19:41, 29:51] = True
    ring[20:40, 30:50] = False
    assert (~ok[ring]).mean() > 0.4
    back = depth_from_mm(depth_to_mm(out))
    assert np.array_equal(np.isnan(back), np.isnan(out)) and np.allclose(back[ok], out[ok])
    assert simulate_depth_sensor(z, np.random.default_rng(0)).tobytes() == out.tobytes()


@pytest.mark.parametrize("what", ["size", "no_depth", "blank", "depth_size", "no_table"])
def test_unusable_images_are_named(demo_view, what):
    view, _ = demo_view
    rgb, depth = view.rgb, view.depth
    field = {"size": "rgb", "blank": "rgb", "no_depth": "depth", "depth_size": "depth", "no_table": "depth"}[what]
    if what == "size":
        rgb = rgb[:240, :320].copy()
    elif what == "blank":
        rgb = np.full_like(rgb, 128)
    elif what == "no_depth":
        depth = None
    elif what == "depth_size":
        depth = depth[:, :300].copy()
    elif what == "no_table":  # a wall 40 cm in front of the camera
        depth = np.full_like(depth, 0.4)
    with pytest.raises(ValidationError) as ei:
        ClassicalBackend().segment(View(rgb, depth, view.camera, view.X_WB))
    assert ei.value.field == field
    assert ei.value.expected
