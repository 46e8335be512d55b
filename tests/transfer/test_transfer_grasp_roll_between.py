"""The grasp search's rolls between the grid's: a grasp that leans just enough away from an obstacle at the
pick and not yet into it at the placement, which the 0.15-rad grid of :data:`GRASP_ROLLS` steps over; and
the ranking of turned grasps, where a warm start that never reached the contact keyframes cannot count as
"not blocked".

The regression case is foam flipping com layout 1402 as the evaluation built it from the images
(``grasp_roll_foam_com_1402.json``): a water bottle (perceived as a box, ``obstacle_4``) beside the block.
Taken from its other side, foam_block_a's grasp clears the pick at roll 0 but puts the hand into the bottle
at the flip pad; at -0.15 rad it clears the flip pad but not the pick; near -0.11 rad it clears both.
The file's tests take about 10-20 s of CPU."""

import math
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.transfer import grasp_search as G
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.grasp_search import (GRASP_ROLLS, HAND_BLOCK_TOL, ROLL_BISECTIONS, blocked_objects,
                                                free_grasps, roll_grasps, turn_check)
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.warm_start import contact_chains

CASE = Path(__file__).with_name("grasp_roll_foam_com_1402.json")
#: the grasps the planner had chosen for the trial (its warm start's turns about the fingers' axis)
TRIAL_ROLLS = {"foam_block_a": -0.45, "foam_block_b": -0.15}


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


@pytest.fixture(scope="module")
def problem(captured_problem):
    """The captured problem (``conftest._captured_problem``)."""
    return captured_problem(CASE)


def _both(problem, sp, roll):
    """The hand margins (m) of foam_block_a from its other side and of the flip pad, foam_block_a's grasp
    turned ``roll`` about the fingers' axis."""
    rl = dict(TRIAL_ROLLS, foam_block_a=roll)
    return (turn_check(problem, sp.kin, "foam_block_a", math.pi, sp, rl).hand_margin,
            turn_check(problem, sp.kin, "flip_pad", 0.0, sp, rl).hand_margin)


def test_a_roll_between_the_grid_frees_a_grasp_the_grid_leaves_blocked(problem, sp):
    plan = build_plan(problem, {}, rolls=TRIAL_ROLLS)
    blocked = blocked_objects(problem, sp.kin, sp, {}, plan.grasp_roll)
    assert [(b["object"], b["against"]) for b in blocked] == [("foam_block_a", "obstacle_4")]
    # the grid's neighbours: each clears one of the two and blocks the other
    pick0, pad0 = _both(problem, sp, 0.0)
    pick1, pad1 = _both(problem, sp, -0.15)
    assert pick0 >= -HAND_BLOCK_TOL and pad0 < -0.01
    assert pick1 < -HAND_BLOCK_TOL and pad1 >= -HAND_BLOCK_TOL
    alt, still = free_grasps(problem, sp.kin, sp, plan, blocked)
    assert still == [] and alt is not None
    freed, Q0, ok = alt
    r = freed.grasp_roll["foam_block_a"]
    assert -0.15 < r < 0.0 and not any(abs(r - g) < 1e-9 for g in GRASP_ROLLS)
    assert freed.grasp_roll["foam_block_b"] == TRIAL_ROLLS["foam_block_b"]
    assert G.same_turn(freed.symmetry_turn.get("foam_block_a", 0.0), math.pi)
    pick, pad = _both(problem, sp, r)
    assert pick >= -HAND_BLOCK_TOL and pad >= -HAND_BLOCK_TOL
    assert Q0.shape == (freed.n, 7) and ok.shape == (freed.n,)
    # with no time left nothing is checked, on the grid or between it
    _, cut = free_grasps(problem, sp.kin, sp, plan, blocked, Budget.begin(0.0))
    assert cut[0]["grasps"] == [] and not cut[0]["complete"]


def test_the_bisection_narrows_onto_the_crossing_and_only_where_the_margins_trade_places():
    calls = []

    def own(r):  # within the tolerance from -0.105 up
        calls.append(r)
        return 0.2 * (r + 0.1)

    def others(r):  # within the tolerance up to -0.08
        return -0.2 * (r + 0.085)

    grid = {r: own(r) for r in (-0.3, -0.15, 0.0, 0.15)}
    calls.clear()
    r, complete = G._roll_between(own, others, grid, None)
    assert complete and r is not None and -0.105 <= r <= -0.08
    assert min(own(r), others(r)) >= -HAND_BLOCK_TOL
    assert 0 < len(calls) <= ROLL_BISECTIONS + 1
    # margins that never trade places between neighbours: nothing is searched
    calls.clear()
    r, complete = G._roll_between(own, lambda r: -0.05, grid, None)
    assert (r, complete) == (None, True) and calls == []
    # trading places, but too deep into the obstacle for the crossing to clear either
    deep = {k: 0.2 * (k + 0.1) - 0.02 for k in grid}
    r, complete = G._roll_between(lambda r: 0.2 * (r + 0.1) - 0.02, lambda r: -0.2 * (r + 0.085) - 0.02, deep, None)
    assert r is None and complete
    # no time left: the search stops and says so
    r, complete = G._roll_between(own, others, grid, Budget.begin(0.0))
    assert (r, complete) == (None, False)


def test_a_turned_grasp_that_never_reached_its_keyframes_does_not_count_as_clear(problem, sp, monkeypatch):
    """Two turned grasps: one whose warm start leaves a contact knot unreached (its hand clearance, measured
    off the keyframes, looks clear; a poor score), one that reaches every knot with the hand 3.9 mm short
    (a good score). The second is kept."""
    plan = build_plan(problem, {}, rolls={})
    contact = [k for ch in contact_chains(plan) for k in range(ch.start, ch.stop)]
    assert contact

    def fake(p, kin, lim, margin, prob=None, sp_=None):
        ok = np.ones(p.n, bool)
        r = p.grasp_roll.get("foam_block_a", 0.0)
        if abs(r - 0.15) < 1e-9:
            ok[contact[len(contact) // 2]] = False
            return 2000.0, p.q_demo, ok, 0.0
        if abs(r + 0.15) < 1e-9:
            return 6.9, p.q_demo, ok, 3.9e-3
        return 1e4, p.q_demo, ok, 0.05

    monkeypatch.setattr(G, "warm_start_score", fake)
    monkeypatch.setattr(G, "_hand_table_shortfall", lambda *a: 0.0)
    ok = np.ones(plan.n, bool)
    assert not G._contact_unreached(plan, ok)
    ok[contact[0]] = False
    assert G._contact_unreached(plan, ok)
    best, _, _ = roll_grasps(problem, sp.kin, sp, plan, plan.q_demo, np.ones(plan.n, bool), 1e5, 0.05)
    assert best.grasp_roll.get("foam_block_a") == -0.15
