"""Grasps at the Uses and Releases of an object acted on under two grasps (a flip pad that takes one block,
then the other), on problems captured from fresh end-to-end trials (``conftest.captured_problem``):

* the presolve proves a Use / Release blocked under every grasp the transfer may use
  (``presolve._contact_blocked``), and stays silent where one grasp clears it;
* the other grasps tried for a blocked pad turn the grasp that places the hand where it is blocked
  (``grasp_search._blocking_holder``), not the first grasp that used the pad;
* the turned grasps are ranked per object (``grasp_search._roll_key``): a roll that frees one block's
  grasp is not lost because the other block, handled later, is still blocked.
"""

import math
from pathlib import Path

import numpy as np
import pytest

import tbbf_planner.transfer.grasp_search as G
import tbbf_planner.transfer.presolve as P
from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer import make_problem
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.problem import _generated
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.warm_start import IKMemo, warm_start_score

HERE = Path(__file__).parent
SIM_1405 = HERE / "contact_holder_foam_sim_1405.json"
COM_1404 = HERE / "roll_rank_foam_com_1404.json"


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


def _pad_blocked_layout(sp, depth: float):
    """Foam-block flipping (seed 0) with a tall thin post beside the flip pad where an open finger is at
    the first Release (the finger ``depth`` m into it; negative: that far clear), and its twin where the
    finger is with the pad taken the other way round (its half turn): every grasp the transfer may use
    puts the finger in a post. Returns the problem and the Release's segment index."""
    import dataclasses

    from tbbf_planner.scene import ObjectSpec, SceneObject
    from tbbf_planner.transfer.symmetry import rz

    d = _generated("foam_block_flipping", "sim", 0, 0, 60.0)
    sc = d.scene_obj()
    base = make_problem(d, {o.name: [o.x, o.y, o.yaw] for o in sc.objects})
    plan = build_plan(base)
    i = next(i for i, s in enumerate(plan.knot_segments) if s.therblig is Therblig.RELEASE)
    seg = plan.knot_segments[i]
    k = [k for k in plan.keyframes if seg.start <= k < seg.stop][-1]
    p, R, C = (np.asarray(v, float) for v in sp.chain(sp.kin.q_nominal))
    fingers = [j for j, s in enumerate(sp.sphere_list) if s.link == "panda_leftfinger"]
    p_ES = R.T @ (C[:, fingers] - p.reshape(3, 1))
    X = plan.X_ref[k]
    C_W = X[:3, :3] @ p_ES + X[:3, 3:4]
    u = X[:2, 1] / np.linalg.norm(X[:2, 1])  # the fingers' closing axis, horizontal
    side = np.sign(u @ (C_W[:2].mean(axis=1) - X[:2, 3])) or 1.0
    u = side * u  # towards the left finger
    reach = C_W[:2].T @ u + sp.sphere_radii[fingers]
    m = int(np.argmax(reach))
    thick = 0.02
    centre = X[:2, 3] + u * (reach[m] - X[:2, 3] @ u - depth + thick / 2)
    spec = ObjectSpec(name="post", shape="box", size=(thick, 0.14, 0.30), mass=0.5, color=(0.5, 0.5, 0.5),
                      texture="plain", category="distractor")
    twin = ObjectSpec(name="post_2", shape="box", size=(thick, 0.14, 0.30), mass=0.5, color=(0.5, 0.5, 0.5),
                      texture="plain", category="distractor")
    yaw = math.atan2(u[1], u[0])
    X_post = np.eye(4)
    X_post[:3, :3] = rz(yaw)[:3, :3]
    X_post[:2, 3] = centre
    X_pad = np.asarray(base.X_WO_new["flip_pad"], float)
    X_twin = X_pad @ rz(math.pi) @ np.linalg.inv(X_pad) @ X_post
    objs = sc.objects + tuple(SceneObject(sp_, float(Xp[0, 3]), float(Xp[1, 3]),
                                          math.atan2(Xp[1, 0], Xp[0, 0])) for sp_, Xp in ((spec, X_post), (twin, X_twin)))
    scene = dataclasses.replace(base.scene, objects=objs)
    new = dict(base.X_WO_new, post=X_post, post_2=X_twin)
    return dataclasses.replace(base, scene=scene, X_WO_new=new, perceived=True), i


def test_a_release_no_grasp_frees_is_proved_blocked_naming_the_object(sp):
    prob, i = _pad_blocked_layout(sp, 0.008)
    plan = build_plan(prob)
    c = P._Ctx(prob, plan, sp, Budget.begin(30.0))
    found = P._contact_blocked(c)
    assert 0.0 < c.budget.used() <= P.PRESOLVE_TIME_S  # the work it charged: within the presolve's share
    hits = [f for f in found if f.segment == i]
    assert hits, [f.to_dict() for f in found]
    f = hits[0]
    assert (f.reason, f.therblig, f.object, f.proof) == ("hand_blocked", "RL", "flip_pad", True)
    assert f.against in ("post", "post_2")
    assert f.grasps == 18  # both turns of the pad x the 9 turns of foam_block_a's grasp about the fingers' axis
    assert f.shortfall > 0.002 and f.unit == "m"
    # the presolve says so before any solve, in its time
    pre = P.presolve(prob, sp)
    assert pre.infeasible and pre.time_s <= P.PRESOLVE_TIME_S + 0.5
    assert any(x.segment == i and x.reason == "hand_blocked" for x in pre.findings), pre.message()
    assert "RL(flip_pad)" in pre.message() and "foam_block_a's grasp" in pre.message()
    # it is what every grasp gives: no variant of the 18 clears that Release
    for turns, rolls in P._grasp_variants(c, "flip_pad", "foam_block_a"):
        w = P._segment_shortfall(c, c.variant(turns, rolls), i, prob.limits.clearance, prob.tolerances)
        assert w is not None and w[0] >= f.shortfall - 1e-12
    # with the posts clear of the whole hand (its body reaches well past the fingers along their axis)
    far, j = _pad_blocked_layout(sp, -0.15)
    cf = P._Ctx(far, build_plan(far), sp, Budget.begin(30.0))
    assert not [f for f in P._contact_blocked(cf) if f.segment == j]


def test_a_pad_blocked_under_the_second_grasp_turns_that_grasp(sp, captured_problem):
    """Foam sim 1405: at the second Release on the flip pad the hand is in foam_block_a (placed there by
    the first). The grasp that places the hand there is foam_block_b's; turning foam_block_a's grasp (the
    pad's first user) leaves the margin where it is."""
    prob = captured_problem(SIM_1405)
    plan = build_plan(prob, {}, rolls={"foam_block_a": -0.45})
    blocked = G.blocked_objects(prob, sp.kin, sp, {}, plan.grasp_roll)
    assert [(b["object"], b["against"]) for b in blocked] == [("flip_pad", "foam_block_a")]
    alt, still = G.free_grasps(prob, sp.kin, sp, plan, blocked)
    margins = {round(g["roll_rad"], 3): g["hand_margin_m"] for g in still[0]["grasps"]
               if g["trackable"] and g["turn_rad"] == 0.0} if still else {}
    # the rolls checked are foam_block_b's: they move the hand at that Release (foam_block_a's would not)
    assert alt is not None or max(margins.values()) - min(margins.values()) > 0.002, margins
    assert G._blocking_holder(prob, sp.kin, sp, plan, "flip_pad", plan.symmetry_turn.get("flip_pad", 0.0),
                              plan.grasp_roll) == "foam_block_b"
    # rolled far enough the other way, the hand clears foam_block_a there: the presolve proves nothing
    c = P._Ctx(prob, build_plan(prob), sp, Budget.begin(30.0))
    i = max(i for i, s in enumerate(c.plan.knot_segments) if s.therblig is Therblig.RELEASE)
    w = P._segment_shortfall(c, c.variant(dict(c.plan.symmetry_turn), {"foam_block_b": 0.45}), i,
                             prob.limits.clearance, prob.tolerances)
    assert w is None
    assert not [f for f in P._contact_blocked(c) if f.segment == i]
    # the demonstration itself put the hand as deep into foam_block_a there (the hand's collision model):
    # a finding on that Release says so
    w0 = P._segment_shortfall(c, c.plan, i, prob.limits.clearance, prob.tolerances)
    assert w0 is not None and w0[2] == "foam_block_a"
    f = P._contact_finding(c, i, "foam_block_b", [w0])
    assert "the demonstration's own hand there is" in f.detail and "into foam_block_a" in f.detail, f.detail


def test_the_turned_grasps_free_each_block_in_turn(sp, captured_problem):
    """Foam com 1404: foam_block_a's grasp is blocked by obstacle_5 unless turned by about 0.3 rad (more,
    and the hand at the pad's first Release goes into it); foam_block_b's by obstacle_1 unless turned the
    other way or taken from its other side. Ranked on the whole plan's clearance, every roll of
    foam_block_a looked blocked (foam_block_b still was) and the best score won: a roll that blocks the
    pad. Ranked per grasp, the result keeps the hand clear at every contact keyframe."""
    prob = captured_problem(COM_1404)
    kin = IKMemo(sp.kin)  # as the solve searches: the candidates repeat most of one another's IK calls
    plan = build_plan(prob)
    lim, margin = prob.panda_limits(), prob.limits.joint_margin
    sc, Q0, ok, bl = warm_start_score(plan, kin, lim, margin, prob, sp)
    assert bl > 0.03  # foam_block_a's grasp, link 7 in obstacle_5
    best, Q, ok1 = G.roll_grasps(prob, kin, sp, plan, Q0, ok, sc, bl)
    _, _, ok2, bl2 = warm_start_score(best, kin, lim, margin, prob, sp)
    assert bl2 <= G.HAND_BLOCK_TOL, (best.symmetry_turn, best.grasp_roll, bl2)
    assert not G._contact_unreached(best, ok2)
    assert best.grasp_roll.get("foam_block_a", 0.0) > 0.0
