"""The grasps turned about the fingers' axis, searched where they can help (foam sim 1408, captured from a
fresh end-to-end trial with ``conftest.captured_problem``): the warm start leaves contact knots of
foam_block_b's grasp unreached while foam_block_a's grasp is clear. Turning a clear grasp cannot free
another's (the keyframes fix the hand to the object held), so foam_block_b's rolls are scored first and its
search stops at the smallest roll that frees it. Before, foam_block_a's 16 rolls were scored first and the
search spent the whole budget: the first solve got 3 iterations and the trial ended at the iteration
limit.
"""

from pathlib import Path

import pytest

import tbbf_planner.transfer.grasp_search as G
from tbbf_planner.transfer.solve import unreached_contact
from tbbf_planner.transfer.warm_start import warm_start_score

SIM_1408 = Path(__file__).parent / "roll_order_foam_sim_1408.json"
A, B = "foam_block_a", "foam_block_b"


@pytest.fixture(scope="module")
def case(captured_start):
    return captured_start(SIM_1408)


def test_the_blocked_grasp_is_turned_first_and_the_smallest_freeing_roll_kept(case):
    prob, sp, kin, whole, plan, Q0, ok = case
    assert unreached_contact(plan, ok) > 0 and not plan.grasp_roll
    sc, _, _, short = warm_start_score(plan, kin, prob.panda_limits(), prob.limits.joint_margin, prob, sp)
    start = (plan, Q0, ok, short, sc)
    # the premise: foam_block_a's own grasp is clear, foam_block_b's is not
    assert not G._roll_key(prob, sp, A, *start)[0]
    assert G._roll_key(prob, sp, B, *start)[0]
    before = whole.ledger.counts.get("candidate", 0)
    p, Q, o = G.roll_grasps(prob, kin, sp, plan, Q0, ok, sc, short, whole)
    scored = whole.ledger.counts.get("candidate", 0) - before
    assert set(p.grasp_roll) == {B}, p.grasp_roll
    assert not G._own_bad(prob, sp, p, Q, o, B)
    # foam_block_b's rolls in the order of GRASP_ROLLS up to the first that frees it; none of foam_block_a's
    assert scored == G.GRASP_ROLLS.index(p.grasp_roll[B]) + 1, scored
    assert unreached_contact(p, o) == 0
