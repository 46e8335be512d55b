"""A perceived obstacle covers what the view shows of its object (perception/obstacles.covering_obstacles):
clutter wider below its top (toy blocks, a pen holder's base), a leaning photo frame, a low book beside a
tall box. Checked against the renderer's own visible pixels of each object (exact depth, true labels)."""

import math

import numpy as np
import pytest

from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY
from tbbf_planner.perception.obstacles import covering_obstacles, merge_overlapping, obstacle_corners
from tbbf_planner.perception.result import Obstacle
from tbbf_planner.scene import LAYOUT_TOLERANCE, Scene, SceneObject

_SPECS = {s.name: s for s in DISTRACTOR_LIBRARY}
#: (x, y, yaw) of the clutter: apart from each other, except the notebook beside the cereal box
POSES = {"toy_blocks": (0.42, 0.26, 0.7), "photo_frame": (0.50, -0.05, 0.9), "pen_holder": (0.36, -0.28, 0.3),
         "cereal_box": (0.66, 0.18, 2.1), "notebook": (0.66, -0.25, 1.5), "red_mug": (0.62, 0.42, 0.4)}
TOL = 0.0025  # m: the sensor's noise and half a pixel


def _outside(xy, fp):
    """m, how far each point of ``xy`` lies outside the footprint ``fp`` (0 inside)."""
    d = xy - [fp["x"], fp["y"]]
    if fp.get("kind") == "cylinder":
        return np.maximum(np.hypot(d[:, 0], d[:, 1]) - fp["radius"], 0.0)
    c, s = math.cos(fp["yaw"]), math.sin(fp["yaw"])
    u, v = np.abs(d @ [c, s]) - fp["length"] / 2, np.abs(d @ [-s, c]) - fp["width"] / 2
    return np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))


def _shortfall(p, obstacles):
    """m, the largest distance of a true point (n, 3) outside the nearest prism (footprint and height) of
    the obstacles (of their parts, where they have parts)."""
    out = np.stack([np.hypot(_outside(p[:, :2], fp), np.maximum(p[:, 2] - h, 0.0))
                    for o in obstacles for fp, h in o.prisms()])
    return float(out.min(axis=0).max())


@pytest.fixture(scope="module")
def seen(make_view):
    """(scene, view's render, segmentation, covering obstacles, top-face obstacles) of the clutter scene."""
    from tbbf_planner.perception.segment import ClassicalBackend

    scene = Scene(objects=tuple(SceneObject(_SPECS[n], *p) for n, p in POSES.items()))
    scene.check_layout()
    view, shot = make_view(scene, 11, new_light=True)
    seg = ClassicalBackend().segment(view)
    cover = merge_overlapping(covering_obstacles(seg, set()), LAYOUT_TOLERANCE)
    tops = merge_overlapping([Obstacle(c.index, c.footprint.to_dict(), c.height) for c in seg.candidates],
                             LAYOUT_TOLERANCE)
    return scene, view, shot, seg, cover, tops


def _visible_points(view, shot, name):
    """(n, 3) m: the true surface points of ``name`` the camera sees (exact depth, the renderer's mask)."""
    vs, us = np.nonzero(shot.masks[name] & np.isfinite(shot.depth))
    z = shot.depth[vs, us].astype(np.float64)
    return view.rays_W(np.stack([us, vs], axis=1).astype(np.float64)) * z[:, None] + view.X_WC[:3, 3]


@pytest.mark.parametrize("name", sorted(POSES))
def test_every_seen_point_of_an_object_is_inside_its_obstacle(seen, name):
    scene, view, shot, _, cover, _ = seen
    p = _visible_points(view, shot, name)
    assert len(p) > 200, name
    assert _shortfall(p, cover) <= TOL, name


def test_the_top_face_alone_leaves_wide_bases_and_leaning_panels_out(seen):
    """The check above can fail: the top faces' fits (what obstacles were before) leave centimetres of the
    toy blocks' base, the frame's panel and base and the pen holder's base outside."""
    scene, view, shot, _, _, tops = seen
    for name in ("toy_blocks", "photo_frame", "pen_holder"):
        assert _shortfall(_visible_points(view, shot, name), tops) > 0.008, name


def _reference(so):
    """The true object's footprint as the planner models a known object: the smaller (in area) of its
    minimum-area rectangle and its smallest circle (a footprint dict)."""
    import cv2

    pts = so.spec.hull_points_O()
    c, s = math.cos(so.yaw), math.sin(so.yaw)
    xy = (pts[:, :2] @ np.array([[c, s], [-s, c]]) + [so.x, so.y]).astype(np.float32)
    (cx, cy), (w, h), deg = cv2.minAreaRect(xy)
    (ex, ey), r = cv2.minEnclosingCircle(xy)
    if math.pi * r * r < w * h:
        return {"x": ex, "y": ey, "kind": "cylinder", "radius": r}
    return {"x": cx, "y": cy, "yaw": math.radians(deg), "kind": "box", "length": w, "width": h}


@pytest.mark.parametrize("name", sorted(POSES))
def test_an_obstacle_is_not_much_larger_than_its_object(seen, name):
    """An obstacle is about as large as the object it covers, as the planner models a known object (a
    rectangle's orientation around a round object is loose, so its corners may stand out: its area is
    bounded, and its corners by the object's circumscribed circle), and a taller neighbour's side, shared
    out to a low face, is not the low object's (the notebook beside the cereal box); none is lower than
    the object's top by more than the noise, nor much higher."""
    scene, _, _, _, cover, _ = seen
    so = scene.object(name)
    ref = _reference(so)
    mine = [o for o in cover if _outside(np.array([[ref["x"], ref["y"]]]), o.footprint)[0] == 0.0]
    assert len(mine) == 1, name
    ob = mine[0]
    fp = ob.footprint
    area = math.pi * fp["radius"] ** 2 if fp["kind"] == "cylinder" else fp["length"] * fp["width"]
    ref_area, ref_rim = ((math.pi * ref["radius"] ** 2, 2 * math.pi * ref["radius"]) if ref["kind"] == "cylinder"
                         else (ref["length"] * ref["width"], 2 * (ref["length"] + ref["width"])))
    assert area <= 1.15 * ref_area + ref_rim * TOL, (name, area, ref_area)
    rim = {"x": so.x, "y": so.y, "kind": "cylinder", "radius": so.spec.footprint_radius}
    assert float(_outside(obstacle_corners(fp), rim).max()) <= 0.008, name
    assert so.spec.height - TOL <= ob.height <= so.spec.height + 0.005, (name, ob.height)


def test_a_view_without_depth_keeps_the_top_face_fit(seen):
    import dataclasses

    from tbbf_planner.perception.obstacles import covering_obstacle
    from tbbf_planner.perception.planar import View

    _, view, _, seg, _, _ = seen
    flat = dataclasses.replace(seg, view=View(view.rgb, None, view.camera, view.X_WB))
    c = seg.candidates[0]
    ob = covering_obstacle(flat, c)
    assert ob.footprint == c.footprint.to_dict() and ob.height == c.height


def test_a_pen_holder_is_its_tray_and_its_pens(seen):
    """The pens' sides, seen over the tray and so in the tray's mask, are the pens' own obstacles: the
    merged obstacle is the tray as tall as the tray and each pen as tall as itself (before: one prism of the
    tray's footprint as tall as the tallest pen), and the space over the tray beside the pens is free."""
    scene, view, shot, _, cover, _ = seen
    so = scene.object("pen_holder")
    mine = [o for o in cover if _outside(np.array([[so.x, so.y]]), o.footprint)[0] == 0.0]
    assert len(mine) == 1
    prisms = mine[0].prisms()
    assert len(prisms) >= 3, prisms
    assert min(h for _, h in prisms) <= 0.03 + 0.005
    # 3 cm over the tray (6 cm over the table), beside the pens, is free: of a grid over the tray's top, a
    # quarter of it is inside the pens (their true discs), a little more is kept clear of; the one prism
    # before kept all of it
    u, v = np.meshgrid(np.linspace(-0.065, 0.065, 27), np.linspace(-0.035, 0.035, 15))
    grid = np.c_[u.ravel(), v.ravel(), np.full(u.size, 0.06), np.ones(u.size)] @ so.X_WO.T
    free = np.array([_shortfall(p[None, :3], [mine[0]]) > 0.0 for p in grid])
    assert free.mean() > 0.3, free.mean()
    assert _shortfall(_visible_points(view, shot, "pen_holder"), [mine[0]]) <= TOL
