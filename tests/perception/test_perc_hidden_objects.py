"""An object no candidate of the new image matches: the note names the taller objects that could hide it
(:func:`~tbbf_planner.perception.occlusion.hiding_places`), and tells a hidden object from an absent one by
the pieces of a face at its height seen along the occluder's edge. Rendered scenes with known answers."""

import math

import pytest

from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.register import register_views
from tbbf_planner.perception.result import ObjectStatus
from tbbf_planner.scene import ObjectSpec
from tbbf_planner.therbligs import Therblig

#: a tall wall nearer the camera than the block behind it
WALL = ObjectSpec("wall", "box", (0.08, 0.20, 0.26), 0.3, (0.3, 0.3, 0.9), "coffee")


@pytest.fixture(scope="module")
def block_prompt(demo_scene):
    o = demo_scene.object("block")
    return [Prompt(0, Therblig.GRASP, 0, (o.x, o.y, o.spec.height - 0.01), (math.nan, math.nan), "block")]


def _register(scene_of_fixture, make_view, demo_view, prompts, poses):
    scene_of, specs = scene_of_fixture
    new = scene_of(poses, (specs["BOX"], specs["CYL"], WALL))
    view, shot = make_view(new, 12, new_light=True)
    return register_views(demo_view[0], view, prompts), shot


def _wall(reg):
    seg = reg.segmentations[1]
    (wall,) = [c for c in seg.candidates if abs(c.height - 0.26) < 0.01]
    return wall.index


def test_an_object_all_but_hidden_is_reported_behind_its_occluder(scene_of_fixture, make_view, demo_view,
                                                                  block_prompt):
    # the block's corner shows beside the wall (about a sixth of its top), too little to be a candidate
    reg, shot = _register(scene_of_fixture, make_view, demo_view, block_prompt,
                          {"block": (0.36, -0.17, 0.3), "wall": (0.50, -0.05, 0.0), "can": (0.60, 0.25, 0.0)})
    scene_of, specs = scene_of_fixture
    alone = make_view(scene_of({"block": (0.36, -0.17, 0.3)}, (specs["BOX"],)), 12, new_light=True)[1]
    assert 0.05 < shot.top_masks["block"].sum() / alone.top_masks["block"].sum() < 0.3  # the scene is as said
    o = reg.object("block")
    assert o.status == ObjectStatus.NOT_FOUND and o.new_pose is None
    places = o.match["hidden_behind"]
    assert places[0]["candidates"] == [_wall(reg)] and places[0]["pieces_px"] >= 50
    assert places[0]["hidden_area"] > o.demo_pose.footprint["area"] and places[0]["parts"] == []
    assert any(n.startswith("block: no candidate") and f"hidden behind candidate(s) [{_wall(reg)}]" in n
               for n in reg.notes), reg.notes


def test_an_absent_object_shows_no_pieces_behind_the_wall(scene_of_fixture, make_view, demo_view, block_prompt):
    reg, _ = _register(scene_of_fixture, make_view, demo_view, block_prompt,
                       {"wall": (0.50, -0.05, 0.0), "can": (0.60, 0.25, 0.0)})
    o = reg.object("block")
    assert o.status == ObjectStatus.NOT_FOUND
    places = {tuple(p["candidates"]): p for p in o.match["hidden_behind"]}
    wall = places[(_wall(reg),)]  # it could hide the block: the wall is listed ...
    assert wall["pieces_px"] <= 15  # ... but nothing at the block's height shows along its edge


def test_with_nothing_taller_the_note_says_it_cannot_be_hidden(scene_of_fixture, make_view, demo_view, block_prompt):
    reg, _ = _register(scene_of_fixture, make_view, demo_view, block_prompt, {"can": (0.60, 0.25, 0.0)})
    o = reg.object("block")
    assert o.status == ObjectStatus.NOT_FOUND and o.match["hidden_behind"] == []
    assert any(n.startswith("block: no candidate") and "nothing taller" in n for n in reg.notes), reg.notes


def test_a_piece_of_the_face_too_small_to_pass_is_named_beside_its_occluder(scene_of_fixture, make_view, demo_view,
                                                                            block_prompt):
    # about a quarter of the block's top shows: a candidate of its height, below the area the filter takes
    reg, shot = _register(scene_of_fixture, make_view, demo_view, block_prompt,
                          {"block": (0.40, -0.16, 1.5), "wall": (0.50, -0.05, 0.0), "can": (0.60, 0.25, 0.0)})
    o = reg.object("block")
    assert o.status == ObjectStatus.NOT_FOUND
    (piece,) = [c.index for c in reg.segmentations[1].candidates if (c.top_mask & shot.top_masks["block"]).sum() > 100]
    place = o.match["hidden_behind"][0]
    assert place["candidates"] == [_wall(reg)] and place["parts"] == [piece]
    assert any(f"candidates [{piece}] of its height beside them" in n for n in reg.notes), reg.notes
