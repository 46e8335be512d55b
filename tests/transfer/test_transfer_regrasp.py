"""The grasps looked past where the ARM, not the hand, is blocked (foam com 1422, captured from a fresh
end-to-end trial with ``conftest.captured_problem``): the grasp search keeps foam_block_b's demonstrated
grasp, whose hand clears every object, but at its contact knots link 6 stays in the water bottle beside the
block whatever the arm's self-motion, and the solve was infeasible at G(foam_block_b) (13.4 mm off its
keyframe, at 30 ws and at 120 ws alike). Its grasp turned about the fingers' axis clears the arm and
solves.
"""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import tbbf_planner.transfer.regrasp as R
from tbbf_planner.transfer import TransferStatus, solve
from tbbf_planner.transfer.warm_start import warm_start_score

COM_1422 = Path(__file__).parent / "regrasp_foam_com_1422.json"
A, B = "foam_block_a", "foam_block_b"


@pytest.fixture(scope="module")
def case(captured_start):
    return captured_start(COM_1422)


def test_the_arm_is_blocked_where_the_hand_is_clear(case):
    prob, sp, kin, whole, plan, Q0, ok = case
    assert not plan.grasp_roll  # the grasp search keeps the demonstrated grasps
    assert not R.hand_blocked(prob, sp, plan, B)
    assert R.own_arm_shortfall(prob, sp, plan, Q0, ok, B) > R.ARM_BLOCK_TOL
    assert B in R.arm_blocked(prob, sp, plan, Q0, ok)


def test_the_other_grasps_are_ranked_and_the_best_clears_the_arm(case):
    prob, sp, kin, whole, plan, Q0, ok = case
    alts = R.regrasp_plans(prob, kin, sp, plan, [B], {R.grasp_key(plan)}, whole)
    assert alts
    ranks = [r for r, *_ in alts]
    assert ranks == sorted(ranks)
    keys = [R.grasp_key(p) for _, p, _, _ in alts]
    assert R.grasp_key(plan) not in keys and len(set(keys)) == len(keys)
    for _, p, Q, o in alts:
        assert set(p.grasp_roll) <= {B} and p.symmetry_turn.get(A) == plan.symmetry_turn.get(A)
        assert not R.hand_blocked(prob, sp, p, B)
    best, p, Q, o = alts[0]
    assert R.own_arm_shortfall(prob, sp, p, Q, o, B) <= R.ARM_BLOCK_TOL
    sc = warm_start_score(plan, kin, prob.panda_limits(), prob.limits.joint_margin, prob, sp)[0]
    assert best < R.grasp_rank(prob, sp, plan, Q0, ok, sc, B)


def test_culprits_are_the_objects_held_where_the_report_is_violated(case):
    prob, sp, kin, whole, plan, Q0, ok = case
    seg = {(s.therblig.code, s.obj): i for i, s in enumerate(plan.knot_segments)}
    g_b = plan.knot_segments[seg[("G", B)]]
    u_pad_knots = [s for s in plan.knot_segments if s.therblig.code == "U"]
    report = SimpleNamespace(entries=[
        SimpleNamespace(satisfied=True, segment=0, knot=0),
        SimpleNamespace(satisfied=False, segment=seg[("G", B)], knot=g_b.start),
        # block a's flip, held by a: its grasp placed the hand there
        SimpleNamespace(satisfied=False, segment=plan.seg[u_pad_knots[0].start], knot=u_pad_knots[0].start)])
    assert R.culprits(prob, plan, report) == [A, B]  # in the order of the segments
    # a reach with an empty hand is charged to the grasp it ends at
    r0 = plan.knot_segments[0]
    assert r0.therblig.code == "R"
    first = next(s.obj for s in plan.knot_segments if s.therblig.code == "G")
    assert R.culprits(prob, plan, SimpleNamespace(entries=[SimpleNamespace(satisfied=False, segment=0,
                                                                            knot=r0.start)])) == [first]


def test_the_solve_takes_the_grasp_that_clears_the_arm(captured_problem):
    """End to end on the trial's own budget (30 ws): solved, on the first solve, with foam_block_b's grasp
    turned about the fingers' axis; every constraint satisfied. Before: infeasible at G(foam_block_b)."""
    r = solve(captured_problem(COM_1422))
    assert r.status is TransferStatus.SOLVED, r.message
    assert r.report.satisfied
    assert set(r.stats["grasp_rolls"]) == {B} and r.stats["attempts"] == 1
    assert np.isfinite(r.path.q).all()
