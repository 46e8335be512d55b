"""LAP-VC: the convex prompt corrector on a rendered scene with known answers, its record in the
registration, the shift it undoes, and the alignment score (the vision-LLM backend: test_perc_llm_corrector.py)."""

import math

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.correct import LocalCorrector, alignment_score, make_corrector
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.register import register_views
from tbbf_planner.perception.segment import ClassicalBackend
from tbbf_planner.therbligs import Therblig


def _prompts(scene, shift=(0.0, 0.0), own=None):
    """A Grasp on the block, a Use over the pad's centre and a Grasp on the can, every one moved by
    ``shift`` (m) and the ones named in ``own`` by their own (dx, dy) too."""
    own = own or {}
    out = []
    for i, (name, th, dz) in enumerate([("block", Therblig.GRASP, -0.01), ("pad", Therblig.USE, 0.05),
                                        ("can", Therblig.GRASP, -0.02)]):
        o = scene.object(name)
        dx, dy = own.get(name, (0.0, 0.0))
        out.append(Prompt(i, th, 10 * i, (o.x + shift[0] + dx, o.y + shift[1] + dy, o.spec.height + dz),
                          (math.nan, math.nan), name))
    return out


@pytest.fixture(scope="module")
def demo_seg(demo_view):
    return ClassicalBackend().segment(demo_view[0])


def _candidate_of(seg, obj):
    return min(seg.candidates, key=lambda c: math.hypot(c.footprint.x - obj.x, c.footprint.y - obj.y))


def test_no_fault_no_correction(demo_seg, demo_scene):
    corr = LocalCorrector().correct(_prompts(demo_scene), demo_seg)
    assert corr.status == "ok"
    for rec, name in zip(corr.points, ("block", "pad", "can")):
        assert rec["candidate"] == _candidate_of(demo_seg, demo_scene.object(name)).index
        assert np.hypot(*rec["correction_mm"]) < 1.0, rec
        assert rec["score_after"] >= 0.95


def test_shared_calibration_shift_is_found_and_points_land_on_their_objects(demo_seg, demo_scene):
    """Every prompt 3 cm off one way (a calibration error): the correction is shared, points the other way,
    and brings each point onto its own object."""
    shift = np.array([0.024, -0.018])
    corr = LocalCorrector().correct(_prompts(demo_scene, tuple(shift)), demo_seg)
    t = np.asarray(corr.shift_mm) / 1e3
    assert np.dot(t, -shift) / (np.linalg.norm(t) * np.linalg.norm(shift)) > 0.9, corr.shift_mm
    assert 0.3 * np.linalg.norm(shift) < np.linalg.norm(t) < 1.3 * np.linalg.norm(shift)
    assert corr.shift_support >= 2
    for rec, p, name in zip(corr.points, corr.prompts, ("block", "pad", "can")):
        c = _candidate_of(demo_seg, demo_scene.object(name))
        assert rec["candidate"] == c.index
        assert rec["score_after"] > rec["score_before"] - 1e-9
        assert rec["score_after"] >= 0.9, (name, rec)
        assert np.hypot(*rec["own_mm"]) < 5.0  # the shared part did it
        assert np.hypot(*rec["correction_px"]) > 1.0 and np.isfinite(p.uv).all()


def test_one_grasp_off_axis_moves_on_its_own(demo_seg, demo_scene):
    """The block's grasp 3 cm across its axis, the other prompts right: only the block's prompt moves
    (most of it its own offset), onto the block's axis."""
    b = demo_scene.object("block")
    off = 0.03 * np.array([-math.sin(b.yaw), math.cos(b.yaw)])
    corr = LocalCorrector().correct(_prompts(demo_scene, own={"block": tuple(off)}), demo_seg)
    block, pad, can = corr.points
    assert block["score_after"] >= 0.95 and block["score_after"] > block["score_before"] + 0.2
    moved = np.asarray(block["correction_mm"]) / 1e3
    assert np.dot(moved, -off) > 0.5 * np.dot(off, off)
    assert corr.shift_support <= 1
    for rec in (pad, can):
        assert rec["score_after"] >= 0.9


def test_alignment_score_defined_on_the_top_face(demo_seg, demo_scene, demo_view):
    view = demo_view[0]
    b = demo_scene.object("block")
    c = _candidate_of(demo_seg, b)
    assert alignment_score(view, demo_seg.plane, np.array([b.x, b.y]), c.height, c.top_mask) >= 0.97
    assert alignment_score(view, demo_seg.plane, np.array([b.x + 0.3, b.y]), c.height, c.top_mask) == 0.0


def test_registration_records_the_correction_and_can_undo_the_shift(demo_scene, new_scene, demo_view, new_view):
    from tbbf_planner.perception.register import RegisterConfig

    shift = (0.024, -0.018)  # both grasps need it: the shift has two objects' support
    prompts = _prompts(demo_scene, shift)
    plain = register_views(demo_view[0], new_view[0], prompts)
    reg = register_views(demo_view[0], new_view[0], prompts, corrector=LocalCorrector())
    undone = register_views(demo_view[0], new_view[0], prompts, corrector=LocalCorrector(),
                            config=RegisterConfig(undo_shift=True))
    assert plain.correction is None and "correction" in plain.to_dict()
    doc = reg.to_dict()["correction"]
    assert doc["backend"] == "local" and len(doc["points"]) == 3 and len(doc["prompts_given"]) == 3
    assert doc["prompts_given"][0]["p_WE"][0] == pytest.approx(prompts[0].p_WE[0])
    assert reg.objects[0].prompts[0]["p_WE"][0] != pytest.approx(prompts[0].p_WE[0])  # the corrected ones
    assert undone.correction.get("undone_in_poses") is True
    t = np.asarray(reg.correction["shift_mm"]) / 1e3
    for o, u in zip(reg.objects, undone.objects):
        assert o.status.value == "ok" and u.status.value == "ok"
        # the pose moves back by the shared shift (the turn is below a tenth of a degree here)
        assert abs(reg.correction["turn_deg"]) < 0.5
        assert math.hypot(u.new_pose.x - (o.new_pose.x - t[0]), u.new_pose.y - (o.new_pose.y - t[1])) < 0.002
        assert math.hypot(u.demo_pose.x - (o.demo_pose.x - t[0]), u.demo_pose.y - (o.demo_pose.y - t[1])) < 0.002


def test_make_corrector_names_an_unknown_backend():
    with pytest.raises(ValidationError) as ei:
        make_corrector("gpt")
    assert ei.value.field == "corrector"
    assert isinstance(make_corrector("local"), LocalCorrector)