"""The other grasps for an object blocked under the grasps chosen (foam sim 1405, captured from a fresh
end-to-end trial with ``conftest.captured_problem``: at the second Release on the flip pad the hand is in
foam_block_a, and only foam_block_b's grasp turned about the fingers' axis, with the pad taken the other
way round, clears it):

* a roll the search gave another grasp (foam_block_a's, which freed nothing) does not keep the grasp that
  frees the pad from being found (the search is repeated with that grasp as demonstrated);
* a grasp whose keyframes inverse kinematics reaches one by one with the hand clear, but whose contact
  runs it does not track continuously (``grasp_checks.keyframe_check``), is handed to the solve, ranked
  after the tracked ones;
* the grasp search hands the first solve the freed grasps, not the blocked ones.
"""

import math
from pathlib import Path

import pytest

import tbbf_planner.transfer.grasp_search as G
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.warm_start import IKMemo

SIM_1405 = Path(__file__).parent / "contact_holder_foam_sim_1405.json"
PAD, A, B = "flip_pad", "foam_block_a", "foam_block_b"


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


@pytest.fixture(scope="module")
def prob(captured_problem):
    return captured_problem(SIM_1405)


def _all_clear(prob, sp, plan):
    """Each object a Grasp / Use / Release acts on, tracked at ``plan``'s grasps: its hand margin (m)."""
    return {o: G.turn_check(prob, sp.kin, o, plan.symmetry_turn.get(o, 0.0), sp, plan.grasp_roll)
            for o in G._contact_objects(prob)}


def test_another_grasps_roll_does_not_hide_the_grasp_that_frees_the_pad(prob, sp):
    # the trial's grasps: foam_block_a's turned -0.45 rad (the turned grasps' best score; the pad stayed
    # blocked); with it, the pad's other side puts the first Use's keyframes out of reach
    plan = build_plan(prob, {}, rolls={A: -0.45})
    assert G.keyframe_check(prob, sp.kin, PAD, math.pi, sp, {A: -0.45, B: 0.45}) is None
    blocked = G.blocked_objects(prob, sp.kin, sp, {}, plan.grasp_roll)
    assert [b["object"] for b in blocked] == [PAD]
    alt, still = G.free_grasps(prob, sp.kin, sp, plan, blocked)
    assert alt is not None and not still
    p = alt[0]
    assert G.same_turn(p.symmetry_turn.get(PAD, 0.0), math.pi)
    assert A not in p.grasp_roll and 0.3 <= p.grasp_roll.get(B, 0.0) <= 0.6, p.grasp_roll
    checks = _all_clear(prob, sp, p)
    assert all(c.trackable and c.hand_margin >= -G.HAND_BLOCK_TOL for c in checks.values()), checks


def test_keyframe_check_is_the_tracked_margin_where_tracking_succeeds(prob, sp):
    for turn, rolls in ((math.pi, {B: 0.45}), (math.pi, {B: 0.3}), (0.0, {})):
        c = G.turn_check(prob, sp.kin, PAD, turn, sp, rolls)
        k = G.keyframe_check(prob, sp.kin, PAD, turn, sp, rolls)
        assert c.trackable and k is not None and not k.trackable
        assert abs(k.hand_margin - c.hand_margin) < 1e-4 and k.against == c.against, (c, k)
    # b's grasp turned 0.6: the pad's first keyframe out of reach at its demonstrated side
    assert G.keyframe_check(prob, sp.kin, PAD, 0.0, sp, {B: 0.6}) is None


def test_an_untracked_grasp_with_every_keyframe_clear_goes_to_the_solve_after_the_tracked(prob, sp, monkeypatch):
    plan = build_plan(prob)
    blocked = G.blocked_objects(prob, sp.kin, sp, {}, plan.grasp_roll)
    assert [b["object"] for b in blocked] == [PAD]
    # b's grasp turned 0.6 with the pad the other way round: tracking loses the pad's runs, yet every
    # keyframe is reached and the hand clears foam_block_a there
    c = G.turn_check(prob, sp.kin, PAD, math.pi, sp, {B: 0.6})
    k = G.keyframe_check(prob, sp.kin, PAD, math.pi, sp, {B: 0.6})
    assert not c.trackable and k is not None and k.hand_margin >= -G.HAND_BLOCK_TOL, (c, k)
    monkeypatch.setattr(G, "GRASP_ROLLS", (0.6,))  # the only roll of the grid: no tracked grasp frees the pad
    alt, still = G.free_grasps(prob, sp.kin, sp, plan, blocked)
    assert alt is not None and not still
    assert G.same_turn(alt[0].symmetry_turn.get(PAD, 0.0), math.pi) and alt[0].grasp_roll == {B: 0.6}
    # a tracked grasp that frees it wins, though checked after
    monkeypatch.setattr(G, "GRASP_ROLLS", (0.6, 0.45))
    alt, still = G.free_grasps(prob, sp.kin, sp, plan, blocked)
    assert alt is not None and alt[0].grasp_roll == {B: 0.45}
    # where nothing is clear even knot by knot, nothing is handed on
    monkeypatch.setattr(G, "GRASP_ROLLS", (-0.15,))
    alt, still = G.free_grasps(prob, sp.kin, sp, plan, blocked)
    assert alt is None and [s["object"] for s in still] == [PAD]
    assert not any(g.get("keyframes_clear") for g in still[0]["grasps"])


def test_the_search_hands_the_first_solve_the_freed_grasps(prob, sp):
    plan, Q0, ok = G.choose_symmetry(prob, IKMemo(sp.kin), build_plan(prob), sp)
    checks = _all_clear(prob, sp, plan)
    assert all(c.trackable and c.hand_margin >= -G.HAND_BLOCK_TOL for c in checks.values()), \
        (plan.symmetry_turn, plan.grasp_roll, checks)
