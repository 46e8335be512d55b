"""Registration misses and their causes: a keyframe bound to another object, a face partly hidden by a
nearer object, a few chance inliers on a wrong shape. Rendered scenes with known answers, and the rules
on hand-made inputs."""

import dataclasses
import math

import numpy as np
import pytest

from tbbf_planner.perception.planar import Footprint2D
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.register import RegisterConfig, _decide, _group, register_views
from tbbf_planner.perception.result import ObjectStatus, RegistrationStatus
from tbbf_planner.scene import ObjectSpec
from tbbf_planner.therbligs import Therblig

G, U, RL = Therblig.GRASP, Therblig.USE, Therblig.RELEASE


def _on(scene, name, i, th, label, dz=-0.01):
    """A prompt of segment ``i`` over object ``name`` of ``scene`` (``dz`` from its top), named ``label``."""
    o = scene.object(name)
    return Prompt(i, th, 10 * i, (o.x, o.y, o.spec.height + dz), (math.nan, math.nan), label)


def _err(pose, obj):
    return math.hypot(pose.x - obj.x, pose.y - obj.y)


# --- a keyframe bound to another object ------------------------------------------------------------------

def test_a_use_bound_to_the_wrong_object_is_outvoted(demo_scene, demo_view, new_view, new_scene):
    # the pad's first Use keyframe is over the can (a segmentation that split the can's handling in two and
    # a binding that named the piece "pad"): the can's Grasp and Release outvote it there
    ps = [_on(demo_scene, "block", 0, G, "block"), _on(demo_scene, "can", 1, G, "can"),
          _on(demo_scene, "can", 2, U, "pad", 0.05), _on(demo_scene, "pad", 3, U, "pad", 0.05),
          _on(demo_scene, "can", 4, RL, "can")]
    reg = register_views(demo_view[0], new_view[0], ps)
    assert reg.status == RegistrationStatus.OK, reg.notes
    pad, can = reg.object("pad"), reg.object("can")
    assert pad.demo_candidate != can.demo_candidate
    for o in reg.objects:
        assert _err(o.new_pose, new_scene.object(o.name)) < 0.003, o.name
    assert any("pad" in n and "outvoted" in n and "[20]" in n for n in reg.notes), reg.notes


def test_a_grasp_outweighs_uses_on_another_object(demo_scene, demo_view, new_view, new_scene):
    # a stamp's inking: its two Use keyframes over the pad are bound to the can (the stamp), while the
    # pad's own prompt is a Grasp there; by count the can's prompts split 2 : 2
    ps = [_on(demo_scene, "can", 0, G, "can"), _on(demo_scene, "pad", 1, G, "pad"),
          _on(demo_scene, "pad", 2, U, "can", 0.06), _on(demo_scene, "pad", 3, U, "can", 0.06),
          _on(demo_scene, "can", 4, RL, "can")]
    reg = register_views(demo_view[0], new_view[0], ps)
    assert reg.status == RegistrationStatus.OK, reg.notes
    for name in ("can", "pad"):
        assert _err(reg.object(name).new_pose, new_scene.object(name)) < 0.003, name


def test_prompts_split_evenly_are_ambiguous_not_guessed(demo_scene, demo_view, new_view):
    ps = [_on(demo_scene, "block", 0, U, "thing", 0.05), _on(demo_scene, "pad", 1, U, "thing", 0.05)]
    reg = register_views(demo_view[0], new_view[0], ps)
    o = reg.object("thing")
    assert reg.status == RegistrationStatus.AMBIGUOUS and o.status == ObjectStatus.AMBIGUOUS
    assert o.new_pose is None and o.demo_candidate is None and "thing" not in reg.new_poses()
    assert len({a["demo_candidate"] for a in o.alternatives}) == 2
    assert any("thing" in n and "equal votes" in n for n in reg.notes)


def _prompt(i, th, label):
    return Prompt(i, th, i, (0.0, 0.0, 0.0), (math.nan, math.nan), label)


def test_group_votes_by_owner_and_keeps_a_shared_object_reported():
    ps = [_prompt(0, G, "a"), _prompt(1, RL, "a"), _prompt(2, U, "b"), _prompt(3, U, "b"), _prompt(4, U, "c")]
    notes = []
    # b: one vote on a's candidate 1, one on 2 -> 2; c: its only prompt on a's candidate -> shared
    groups = _group(ps, [1, 1, 1, 2, 1], notes)
    assert {k: v[1:] for k, v in groups.items()} == {"a": (1, [], False), "b": (2, [], False), "c": (1, [], True)}
    assert any(n.startswith("b:") and "[2]" in n for n in notes)
    # unlabelled prompts group by the candidate they select, as before
    free = [dataclasses.replace(p, obj=None) for p in ps[:2]]
    assert {k: v[1] for k, v in _group(free, [4, 5], []).items()} == {"object_4": 4, "object_5": 5}


# --- a face partly hidden by a nearer object -------------------------------------------------------------

def test_hidden_fraction_sees_a_higher_neighbour_and_the_border():
    from tbbf_planner.perception.occlusion import hidden_fraction

    h = np.zeros((120, 160), np.float32)
    yy, xx = np.mgrid[:120, :160]
    disc = (yy - 60) ** 2 + (xx - 80) ** 2 <= 20 ** 2
    h[disc] = 0.08
    assert hidden_fraction(disc, h, 0.08) == 0.0
    occluded = h.copy()
    occluded[:, 86:110] = 0.15  # a taller object in front covers the disc's right part
    top = disc & (xx < 86)
    f = hidden_fraction(top, occluded, 0.08)
    assert 0.15 < f < 0.5
    lower = h.copy()
    lower[:, 86:110] = 0.05  # a lower neighbour hides nothing
    assert hidden_fraction(top, lower, 0.08) == 0.0
    assert hidden_fraction(disc & (xx > 64), h, 0.08) == 0.0
    edge = (yy - 60) ** 2 + (xx - 5) ** 2 <= 20 ** 2  # cut by the image's left border
    assert hidden_fraction(edge, np.where(edge, 0.08, 0.0).astype(np.float32), 0.08) > 0.2


def test_a_disc_of_known_radius_is_centred_from_an_arc():
    from tbbf_planner.perception.occlusion import fit_circle_radius

    rng = np.random.default_rng(3)
    t = np.linspace(-0.9, 0.9, 60)  # a 103-degree arc
    c, r = np.array([0.30, -0.20]), 0.025
    xy = c + r * np.stack([np.cos(t), np.sin(t)], axis=1) + rng.normal(0, 3e-4, (60, 2))
    start = xy.mean(axis=0)
    assert np.hypot(*(start - c)) > 0.005  # the seen part's centroid is well off the centre
    assert np.hypot(*(fit_circle_radius(xy, r, start) - c)) < 5e-4


TALL = ObjectSpec("tall", "box", (0.10, 0.12, 0.16), 0.3, (0.3, 0.3, 0.9), "coffee")


@pytest.fixture(scope="module")
def hidden_can_view(scene_of_fixture, make_view):
    """A new scene where a taller box in front of the can (nearer the camera) hides about half its top."""
    scene_of, specs = scene_of_fixture
    new = scene_of({"can": (0.38, -0.05, 0.0), "tall": (0.50, -0.05, 0.0), "block": (0.55, 0.25, 1.0)},
                   (specs["BOX"], specs["CYL"], TALL))
    return new, make_view(new, 12, new_light=True)[0]


def test_a_partly_hidden_cylinder_is_found_at_its_centre(demo_scene, demo_view, hidden_can_view):
    new, view = hidden_can_view
    ps = [_on(demo_scene, "can", 0, G, "can", -0.02)]
    blind = register_views(demo_view[0], view, ps, config=RegisterConfig(hidden_from=1.01))
    assert blind.object("can").status == ObjectStatus.NOT_FOUND  # its visible top is too small a share
    reg = register_views(demo_view[0], view, ps)
    o = reg.object("can")
    assert reg.status == RegistrationStatus.OK and o.status == ObjectStatus.OK, reg.notes
    assert o.match["hidden"] >= 0.3 and o.match["centre_from"] == "rim"
    assert _err(o.new_pose, new.object("can")) < 0.004
    seen = o.match["centroid_seen"]
    assert math.hypot(seen[0] - 0.38, seen[1] + 0.05) > 0.01  # what the centroid would have said
    assert len(reg.obstacles) == 2  # the tall box and the block


def test_a_hidden_part_of_another_shape_is_not_the_object(demo_scene, demo_view, scene_of_fixture, make_view):
    # no can in the new scene: a bar of the can's height lies behind the tall box, part of it hidden
    scene_of, specs = scene_of_fixture
    bar = ObjectSpec("bar", "box", (0.16, 0.02, 0.09), 0.2, (0.8, 0.5, 0.3), "rocket")
    new = scene_of({"bar": (0.37, -0.05, 0.0), "tall": (0.50, -0.05, 0.0), "block": (0.55, 0.25, 1.0)},
                   (specs["BOX"], bar, TALL))
    view, _ = make_view(new, 13, new_light=True)
    ps = [_on(demo_scene, "can", 0, G, "can", -0.02)]
    reg = register_views(demo_view[0], view, ps)
    seg_n = reg.segmentations[1]
    parts = [c for c in seg_n.candidates if abs(c.height - 0.09) < 0.01]
    assert len(parts) == 1 and seg_n.hidden_fraction(parts[0]) >= 0.1  # the scene does what it says
    assert reg.object("can").status == ObjectStatus.NOT_FOUND and reg.object("can").new_pose is None
    # without an area filter the bar would be taken for the can: the scene is a trap
    loose = register_views(demo_view[0], view, ps, config=RegisterConfig(area_range=(0.0, 1.6)))
    assert loose.object("can").status == ObjectStatus.OK


def test_a_hidden_face_passes_only_as_a_part_of_the_object():
    from tbbf_planner.perception.register import _passes

    cfg = RegisterConfig()
    can = _cand(0, "cylinder", 0.08, 0.08, 0.09)
    part = _cand(1, "box", 0.07, 0.03, 0.09)  # a third of the can's top: a hidden can
    sliver = _cand(2, "box", 0.13, 0.012, 0.09)  # as small, but longer than the can is wide
    for c in (part, sliver):
        assert c.footprint.area < cfg.area_range[0] * can.footprint.area
        assert not _passes(can, c, cfg)  # seen whole, too small
    assert _passes(can, part, cfg, (0.0, 0.6))
    assert not _passes(can, sliver, cfg, (0.0, 0.6))
    assert not _passes(can, _cand(3, "box", 0.07, 0.03, 0.05), cfg, (0.0, 0.6))  # the height still counts
    # hidden in the demonstration: a larger face in the new view may be the whole of it
    big = _cand(4, "cylinder", 0.12, 0.12, 0.09)
    assert not _passes(can, big, cfg) and _passes(can, big, cfg, (0.5, 0.0))


# --- a few chance inliers on a wrong shape ---------------------------------------------------------------

def _cand(i, kind, length, width, height, ab=(128.0, 128.0)):
    from tbbf_planner.perception.segment import Candidate

    r = length / 2 if kind == "cylinder" else 0.0
    area = math.pi * r * r if kind == "cylinder" else length * width
    fp = Footprint2D(0.0, 0.0, 0.0, kind, length, width, r, area, length / width)
    return Candidate(i, np.zeros((2, 2), bool), np.zeros((2, 2), bool), height, fp, (0, 0, 1, 1), ab)


def _match(inliers):
    from tbbf_planner.perception.match import Match

    return Match(0.0, (0.0, 0.0), 40, 40, inliers + 2, inliers, 0.001)


def test_chance_inliers_on_another_shape_do_not_win_or_tie():
    cfg = RegisterConfig()
    block = _cand(0, "box", 0.09, 0.07, 0.06)
    roll = _cand(5, "cylinder", 0.10, 0.10, 0.048)  # another shape, 5 chance inliers
    twin = _cand(7, "box", 0.09, 0.07, 0.06)  # the block itself, 3 inliers
    method, chosen, _, _ = _decide(block, [(roll, _match(5)), (twin, _match(3))], cfg)
    assert method == "shape" and [c.index for c, _ in chosen] == [7]
    # a well-supported match still wins whatever the runner-up's shape
    method, chosen, _, _ = _decide(block, [(twin, _match(30)), (roll, _match(3))], cfg)
    assert method == "sift" and [c.index for c, _ in chosen] == [7]
    # two of the right shape about equally supported stay ambiguous
    other = _cand(8, "box", 0.09, 0.07, 0.06)
    _, chosen, _, _ = _decide(block, [(twin, _match(12)), (other, _match(11)), (roll, _match(11))], cfg)
    assert sorted(c.index for c, _ in chosen) == [7, 8]


def test_the_only_candidate_of_the_right_height_is_not_the_object_for_that():
    # textureless: the mug is hidden from view; an apple of about its height is all that is left
    cfg = RegisterConfig()
    mug = _cand(0, "cylinder", 0.09, 0.09, 0.09, (143.0, 164.0))
    apple = _cand(6, "cylinder", 0.08, 0.08, 0.075, (94.0, 165.0))
    assert _decide(mug, [(apple, _match(0))], cfg)[1] == []
    same = _cand(3, "cylinder", 0.088, 0.088, 0.09, (140.0, 160.0))
    method, chosen, _, _ = _decide(mug, [(apple, _match(0)), (same, _match(0))], cfg)
    assert method == "shape" and [c.index for c, _ in chosen] == [3]


def test_a_hidden_face_may_look_smaller_never_larger():
    from tbbf_planner.perception.register import _shape_distance

    whole = _cand(0, "cylinder", 0.09, 0.09, 0.09)
    part = _cand(1, "box", 0.09, 0.05, 0.09)  # what is seen of it behind something
    assert _shape_distance(whole, part) > 0.5
    assert _shape_distance(whole, part, b_hidden=True) == pytest.approx(0.0)
    assert _shape_distance(part, whole, a_hidden=True) == pytest.approx(0.0)  # hidden in the demonstration
    # a hidden face larger than the object is another object
    big = _cand(2, "box", 0.15, 0.12, 0.09)
    assert _shape_distance(whole, big, b_hidden=True) == pytest.approx(_shape_distance(whole, big))


def test_an_unlabelled_prompt_joins_the_object_it_selects():
    ps = [_prompt(0, G, "a"), _prompt(1, U, "b"), _prompt(2, RL, None), _prompt(3, U, None)]
    groups = _group(ps, [1, 2, 1, 7], [])
    assert [p.segment for p in groups["a"][0]] == [0, 2] and groups["a"][1] == 1
    assert groups["object_7"][1] == 7 and set(groups) == {"a", "b", "object_7"}


def test_an_object_whose_prompts_lie_only_on_another_is_not_registered(demo_scene, demo_view, new_view):
    # "pad" is named by one Use over the can, which the can's Grasp and Release claim: the pad is not
    # registered (it would otherwise take whatever new candidate is left of the can's area and height)
    ps = [_on(demo_scene, "can", 0, G, "can"), _on(demo_scene, "can", 1, U, "pad", 0.05),
          _on(demo_scene, "can", 2, RL, "can")]
    reg = register_views(demo_view[0], new_view[0], ps)
    assert reg.object("can").status == ObjectStatus.OK
    pad = reg.object("pad")
    assert pad.status == ObjectStatus.NOT_FOUND and pad.new_pose is None
    assert reg.status == RegistrationStatus.INCOMPLETE
    assert any("can, pad" in n and "same object" in n for n in reg.notes)


def test_a_partly_hidden_box_is_placed_as_its_whole_top(demo_scene, demo_view, scene_of_fixture, make_view, yaw_err):
    scene_of, specs = scene_of_fixture
    wall = ObjectSpec("wall", "box", (0.06, 0.16, 0.11), 0.3, (0.3, 0.3, 0.9), "coffee")
    new = scene_of({"block": (0.38, -0.05, 1.2), "wall": (0.48, -0.05, 0.0), "can": (0.60, 0.25, 0.0)},
                   (specs["BOX"], specs["CYL"], wall))
    view, _ = make_view(new, 12, new_light=True)
    reg = register_views(demo_view[0], view, [_on(demo_scene, "block", 0, G, "block")])
    o = reg.object("block")
    assert o.status == ObjectStatus.OK and o.match["hidden"] >= 0.3 and o.match["centre_from"] == "rim"
    assert _err(o.new_pose, new.object("block")) < 0.004
    assert math.hypot(o.match["centroid_seen"][0] - 0.38, o.match["centroid_seen"][1] + 0.05) > 0.01
    assert math.degrees(yaw_err(o.new_pose.yaw, 1.2)) < 2.0
    assert o.new_pose.footprint["length"] == pytest.approx(o.demo_pose.footprint["length"])
