"""A Use done with a held tool is prompted where the tool acts: the tool's perceived box, carried by the
hand from its Grasp to the Use, puts the prompt at its lowest ends, not under the hand. Rendered scenes
with known answers: the hand over one object, the tool's end over another."""

import math
import types

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tbbf_planner.perception.correct import LocalCorrector
from tbbf_planner.perception.prompts import (Prompt, carried_tool, held_tool_prompts, keyframe_prompts,
                                             tool_points)
from tbbf_planner.perception.register import register_views
from tbbf_planner.perception.result import ObjectStatus, RegistrationStatus
from tbbf_planner.scene import ObjectSpec, Scene, SceneObject
from tbbf_planner.therbligs import Segment, Therblig

SPOON = ObjectSpec("spoon", "box", (0.16, 0.035, 0.02), 0.05, (0.75, 0.75, 0.8), "text")
BOWL = ObjectSpec("bowl", "cylinder", (0.05, 0.07), 0.3, (0.3, 0.5, 0.8), "chelsea")
APPLE = ObjectSpec("apple", "cylinder", (0.04, 0.075), 0.2, (0.4, 0.8, 0.2), "rocket")
POSES = {"spoon": (0.45, -0.25, 0.0), "bowl": (0.62, 0.0, 0.0), "apple": (0.51, 0.0, 0.0)}
NEW = {"spoon": (0.40, 0.25, 0.5), "bowl": (0.42, -0.15, 0.0), "apple": (0.62, 0.10, 0.0)}
DOWN = Rotation.from_rotvec([math.pi, 0.0, 0.0])  # the hand pointing down, fingers across the spoon
GRASP_P = (0.45, -0.25, 0.015)
HAND_USE = (0.53, 0.0, 0.115)  # over the apple, 2 cm from its centre
HAND_LEVEL = (0.56, 0.0, 0.115)  # between them: a level spoon's ends 1 cm inside the apple and the bowl


def _rvec(turn: Rotation) -> tuple:
    return tuple(float(v) for v in (turn * DOWN).as_rotvec())


def _prompts(turn: Rotation, with_orientation: bool = True, hand=HAND_USE):
    r_g, r_u = (_rvec(Rotation.identity()), _rvec(turn)) if with_orientation else (None, None)
    return [Prompt(0, Therblig.GRASP, 10, GRASP_P, (math.nan, math.nan), "spoon", rvec_WE=r_g),
            Prompt(2, Therblig.USE, 40, hand, (math.nan, math.nan), "bowl", rvec_WE=r_u)]


def _scene(poses):
    s = Scene(objects=tuple(SceneObject(sp, *poses[sp.name]) for sp in (SPOON, BOWL, APPLE)))
    s.check_layout()
    return s


@pytest.fixture(scope="module")
def views(make_view):
    return make_view(_scene(POSES), 31)[0], make_view(_scene(NEW), 32, new_light=True)[0]


def test_the_tool_is_carried_by_the_hand():
    pts = tool_points("box", 0.45, -0.25, 0.0, 0.16, 0.035, 0.0, 0.02)
    X_g, X_u = np.eye(4), np.eye(4)
    X_g[:3, 3] = GRASP_P
    X_u[:3, :3] = Rotation.from_rotvec([0.0, 0.4, 0.0]).as_matrix()  # the +x end down by 0.4 rad
    X_u[:3, 3] = HAND_USE
    Q, ends = carried_tool(pts, X_g, X_u)
    assert len(ends) == 1  # one end lowest: the +x end, 8 cm along the tool from the hand
    c, s = math.cos(0.4), math.sin(0.4)
    # the +x bottom corners at (0.08, +-0.0175, -0.015) from the hand at the Grasp, turned about y
    assert ends[0][0] == pytest.approx(HAND_USE[0] + 0.08 * c - 0.015 * s, abs=1e-9)
    assert ends[0][1] == pytest.approx(HAND_USE[1], abs=1e-9)
    assert ends[0][2] == pytest.approx(HAND_USE[2] - 0.08 * s - 0.015 * c, abs=1e-9)
    assert np.linalg.norm(Q[0] - Q[1]) == pytest.approx(0.035)  # a rigid motion


def test_held_tool_prompts_record_how_they_were_made():
    cam_free = _prompts(Rotation.from_rotvec([0.0, 0.4, 0.0]))
    pts = tool_points("box", *POSES["spoon"], 0.16, 0.035, 0.0, 0.02)
    out = held_tool_prompts(cam_free, {0: (7, pts)})
    assert out[0] == cam_free[0]  # the Grasp stays at the hand
    u = out[1]
    assert u.made == "held_tool" and u.tcp == HAND_USE and u.tool == (7, 10)
    assert u.p_WE[0] > 0.59 and abs(u.p_WE[1]) < 1e-9  # over the bowl, not under the hand
    d = u.to_dict()
    assert d["made"] == "held_tool" and d["tcp"] == list(HAND_USE) and d["tool_candidate"] == 7
    # without the hand's orientation the prompt stays at the hand
    assert held_tool_prompts(_prompts(Rotation.identity(), False), {0: (7, pts)})[1].made == "hand"


def test_keyframe_prompts_carry_the_orientation():
    from tbbf_planner.camera import Camera

    p = np.tile([0.4, 0.0, 0.2], (20, 1))
    r = np.tile([math.pi, 0.0, 0.0], (20, 1))
    r[4] = [3.0, 0.1, 0.0]
    p[4, 2] = 0.01
    (q,) = keyframe_prompts(p, [Segment(Therblig.GRASP, 0, 10, "a")], Camera.default(), rvec_WE=r)
    assert q.frame == 4 and q.rvec_WE == (3.0, 0.1, 0.0) and q.made == "hand"


def test_a_tilted_tool_finds_the_object_under_its_end_not_under_the_hand(views):
    demo_view, new_view = views
    tilt = Rotation.from_rotvec([0.0, 0.4, 0.0])  # the spoon's +x end dips into the bowl
    hand_only = register_views(demo_view, new_view, _prompts(tilt, with_orientation=False))
    seg_d = hand_only.segmentations[0]

    def near(name, cand):
        c = seg_d.candidates[cand].footprint
        return math.hypot(c.x - POSES[name][0], c.y - POSES[name][1]) < 0.02

    # under the hand lies the apple: the old prompt names the apple "bowl", a wrong identity
    assert near("apple", hand_only.object("bowl").demo_candidate)
    reg = register_views(demo_view, new_view, _prompts(tilt))
    bowl = reg.object("bowl")
    assert bowl.status == ObjectStatus.OK and near("bowl", bowl.demo_candidate)
    assert math.hypot(bowl.new_pose.x - NEW["bowl"][0], bowl.new_pose.y - NEW["bowl"][1]) < 0.02
    (u,) = [p for p in bowl.prompts if p["therblig"] == "U"]
    assert u["made"] == "held_tool" and u["tcp"] == list(HAND_USE)


def test_a_level_tool_over_two_objects_is_ambiguous(views):
    demo_view, new_view = views
    roll = Rotation.from_rotvec([0.5, 0.0, 0.0])  # turned about its own long axis: both ends level
    reg = register_views(demo_view, new_view, _prompts(roll, hand=HAND_LEVEL))
    bowl = reg.object("bowl")
    # one end over the bowl, the other over the apple: reported, never a silent choice
    assert reg.status == RegistrationStatus.AMBIGUOUS and bowl.status == ObjectStatus.AMBIGUOUS
    seg_d = reg.segmentations[0]
    where = sorted(round(seg_d.candidates[a["demo_candidate"]].footprint.x, 1) for a in bowl.alternatives)
    assert where == [0.5, 0.6]  # the apple (0.51) and the bowl (0.62)
    assert any("held tool's ends" in n for n in reg.notes)
    assert reg.object("spoon").status == ObjectStatus.OK
    # LAP-VC, fitted on the hand's prompts, leaves the tool's ends where they are: still ambiguous
    corrected = register_views(demo_view, new_view, _prompts(roll, hand=HAND_LEVEL), corrector=LocalCorrector())
    assert corrected.object("bowl").status == ObjectStatus.AMBIGUOUS
    assert corrected.correction["prompts_given"][1]["made"] == "hand"


@pytest.fixture(scope="module")
def seen(make_view):
    from tbbf_planner.perception.demo_scene import perceive_demo_scene

    scene = _scene(POSES)
    view, _ = make_view(scene, 31)
    demo = types.SimpleNamespace(image=view.rgb, depth=view.depth, source=None,
                                 scene={"camera": scene.camera.to_dict(), "X_WB": np.asarray(scene.X_WB).tolist()})
    return perceive_demo_scene(demo)


def _binding_demo(turn: Rotation, hand):
    n = 60
    p = np.tile([0.45, -0.1, 0.25], (n, 1))
    r = np.tile(_rvec(Rotation.identity()), (n, 1))
    p[10:20] = GRASP_P
    p[40:50] = hand
    r[25:50] = _rvec(turn)
    p[45, 2] -= 0.001  # the Use's keyframe
    return types.SimpleNamespace(p_WE=p, rvec_WE=r)


@pytest.mark.parametrize("turn, hand, want", [([0.0, 0.4, 0.0], HAND_USE, "bowl"),
                                              ([0.5, 0.0, 0.0], HAND_LEVEL, None)])
def test_the_binding_follows_the_tool(seen, turn, hand, want):
    from tbbf_planner.perception.demo_scene import held_tool_uses
    from tbbf_planner.transfer.binding import BindingSource, bind_segments

    def named(obj):  # the recorded object a perceived one stands for (its centre within 2 cm)
        o = next((o for o in seen.scene.objects if o.name == obj), None)
        return None if o is None else next(k for k, v in POSES.items() if math.hypot(o.x - v[0], o.y - v[1]) < 0.02)

    demo = _binding_demo(Rotation.from_rotvec(turn), hand)
    segs = [Segment(Therblig.TRANSPORT_EMPTY, 0, 10), Segment(Therblig.GRASP, 10, 20),
            Segment(Therblig.TRANSPORT_LOADED, 20, 40), Segment(Therblig.USE, 40, 50),
            Segment(Therblig.RELEASE, 50, 60)]
    bound = bind_segments(segs, demo, origin=BindingSource.GIVEN, use_rule=True, scene=seen.scene)
    hand_obj = named(bound.segments[3].obj)  # the hand's rule: the footprint nearest the TCP
    out = held_tool_uses(bound, demo, seen)
    assert [named(s.obj) for s in out.segments[1:4]] == ["spoon", want, want]
    ev = out.decisions[3].evidence
    assert named(ev["hand_rule"]) == hand_obj and ev["keyframe"] == 45
    if want:  # the old rule bound the Use to the apple under the hand
        assert hand_obj == "apple"
    over = sorted(str(named(o)) for o in ev["tool_ends_over"] if o is not None)
    assert over == (["bowl"] if want else ["apple", "bowl"])
