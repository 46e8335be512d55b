"""The RGB-only path: heights from the demonstration's keyframes, masks from colour, footprints of prisms
at a known height, and the registration of rendered scenes with known answers without depth."""

import math

import numpy as np
import pytest

from tbbf_planner.perception.planar import View
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.register import register_views
from tbbf_planner.perception.result import ObjectStatus
from tbbf_planner.perception.rgb_only import GRASP_BELOW_TOP, RGBOnlyBackend, at_height, prompt_heights
from tbbf_planner.therbligs import Segment, Therblig


def _no_depth(view):
    return View(view.rgb, None, view.camera, view.X_WB)


def _prompt(i, th, obj, xyz, force=None):
    return Prompt(i, th, 10 * i, tuple(xyz), (math.nan, math.nan), obj, force)


def test_prompt_heights():
    ps = [_prompt(0, Therblig.GRASP, "can", (0.5, 0.0, 0.07)),
          _prompt(1, Therblig.USE, "pad", (0.4, 0.1, 0.085), force=12.0),     # the can's bottom on the pad
          _prompt(2, Therblig.USE, "mug", (0.3, 0.1, 0.20), force=1.0),       # in the air
          _prompt(3, Therblig.RELEASE, "pad", (0.4, 0.1, 0.085), force=None)]  # no wrench given
    h = prompt_heights(ps)
    assert h[0] == pytest.approx(0.07 + GRASP_BELOW_TOP)
    assert h[1] == pytest.approx(0.015)
    assert h[2] is None and h[3] is None
    assert prompt_heights([_prompt(0, Therblig.USE, "pad", (0.4, 0.1, 0.085), force=12.0)]) == [None]  # nothing held


def test_keyframe_prompts_carry_the_contact_force(demo_scene):
    from tbbf_planner.perception.prompts import keyframe_prompts

    n = 30
    p = np.tile([0.5, 0.0, 0.2], (n, 1))
    p[12, 2] = 0.05
    wrench = np.zeros((n, 6))
    wrench[10:20, 2] = -np.linspace(0, 9, 10)
    segs = [Segment(Therblig.TRANSPORT_EMPTY, 0, 10), Segment(Therblig.USE, 10, 20, "pad")]
    (use,) = keyframe_prompts(p, segs, demo_scene.camera, wrench_E=wrench)
    assert use.frame == 12 and use.contact_force == pytest.approx(9.0)
    assert use.to_dict()["contact_force"] == pytest.approx(9.0)
    assert keyframe_prompts(p, segs, demo_scene.camera)[0].contact_force is None


@pytest.mark.parametrize("which", ["demo", "new"])
def test_prism_footprints_from_colour_alone(which, demo_scene, new_scene, demo_view, new_view):
    """Each object's footprint at its true height from the mask alone: centre within 3 mm, sides within
    1 cm (the new view has other lighting and hard shadows)."""
    scene, (view, _) = (demo_scene, demo_view) if which == "demo" else (new_scene, new_view)
    v = _no_depth(view)
    seg = RGBOnlyBackend().segment(v)
    assert len(seg.candidates) == len(scene.objects)
    assert np.isnan(seg.height).all()
    for o in scene.objects:
        c = min(seg.candidates, key=lambda c: math.hypot(c.footprint.x - o.x, c.footprint.y - o.y))
        fp = at_height(v, seg.plane, c, o.spec.height).footprint
        assert math.hypot(fp.x - o.x, fp.y - o.y) < 0.003, o.name
        if o.spec.shape == "box" and o.name != "clutter":  # the clutter box is square: a disc to its moments
            assert fp.kind == "box"
            assert sorted([fp.length, fp.width]) == pytest.approx(sorted(o.spec.size[:2]), abs=0.01), o.name


def test_registration_without_depth(demo_scene, new_scene, demo_view, new_view):
    b, c, pad = (demo_scene.object(n) for n in ("block", "can", "pad"))
    z_can = c.spec.height - 0.012
    prompts = [_prompt(0, Therblig.GRASP, "block", (b.x, b.y, b.spec.height - 0.012)),
               _prompt(1, Therblig.GRASP, "can", (c.x, c.y, z_can)),
               _prompt(2, Therblig.USE, "pad", (pad.x, pad.y, pad.spec.height + z_can), force=15.0)]
    reg = register_views(_no_depth(demo_view[0]), _no_depth(new_view[0]), prompts)
    assert reg.backend == "rgb_only" and any("RGB-only" in n for n in reg.notes)
    for o in reg.objects:
        t = new_scene.object(o.name)
        assert o.status == ObjectStatus.OK, (o.name, reg.notes)
        assert math.hypot(o.new_pose.x - t.x, o.new_pose.y - t.y) < 0.005, o.name
        assert o.new_pose.height == pytest.approx(t.spec.height, abs=0.005)
    assert reg.obstacles and all(math.isnan(ob.height) for ob in reg.obstacles)
    # a Use that touches nothing shows no height: that object is not registered without depth
    prompts[2] = _prompt(2, Therblig.USE, "pad", (pad.x, pad.y, 0.2), force=0.5)
    reg = register_views(_no_depth(demo_view[0]), _no_depth(new_view[0]), prompts)
    assert reg.object("pad").status == ObjectStatus.NOT_FOUND
    assert any("pad: no depth" in n for n in reg.notes)
    assert reg.object("block").status == ObjectStatus.OK
