"""Knot refinement where no knot fits: a chord between two adjacent demonstration frames that cuts an object
both knots clear. The refinement raises the two knots' rows by the chord's shortfall
(:attr:`~tbbf_planner.transfer.retarget.Plan.lifts`) and solves again.

The regression case is stamping com layout 1403 as the evaluation built it from the images
(``chord_stamping_com_1403.json``): the chord between frames 350 and 351 of the stamp's last transport takes
the hand sphere 2.9 mm into a perceived obstacle, and the solve used to spend its budget repeating that
refinement and end as an iteration limit. The solve takes about 15-25 s of CPU."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.transfer.clearance import TABLE, ObjectClearance, TableClearance, chord_shortfalls, sample_clearance
from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.evaluator import build_plan_from_meta, plan_meta
from tbbf_planner.transfer.family import evaluate_numeric
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.refine import unrefinable_chord
from tbbf_planner.transfer.retarget import TRANSPORT, build_plan

CASE = Path(__file__).with_name("chord_stamping_com_1403.json")


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


@pytest.fixture(scope="module")
def problem(captured_problem):
    """The captured problem (``conftest._captured_problem``)."""
    return captured_problem(CASE)


def test_lifts_raise_exactly_the_named_rows(problem, sp):
    """A lift raises the lower bound of the rows of its (frame, sphere, object) and of no other row; the
    table's rows are named ``TABLE``."""
    plan = build_plan(problem)
    Q = plan.q_demo
    k = int(np.flatnonzero([bool(o) and plan.hand_vs_table[i] for i, o in enumerate(plan.obstacles)])[5])
    fr = int(plan.frames[k])
    hand = [i for i, s in enumerate(sp.sphere_list) if s.link == "panda_hand"][0]
    obj = plan.obstacles[k][0].name
    lifted = dataclasses.replace(plan, lifts={(fr, hand, obj): 0.004, (fr, hand, TABLE): 0.002})
    for fam, against, v in ((ObjectClearance, obj, 0.004), (TableClearance, None, 0.002)):
        g0, r0 = evaluate_numeric(fam(plan, sp, 0.01), Q, sp)
        g1, r1 = evaluate_numeric(fam(lifted, sp, 0.01), Q, sp)
        np.testing.assert_array_equal(g0, g1)
        hit = (r0.knot == k) & (r0.item == hand)
        if against is not None:
            hit &= r0.other == against
        assert hit.sum() == 1
        np.testing.assert_allclose(r1.lb[hit], r0.lb[hit] + v)
        np.testing.assert_array_equal(r1.lb[~hit], r0.lb[~hit])


def test_the_plan_record_keeps_the_lifts(problem, sp):
    """A plan's lifts survive its record (:func:`plan_meta` -> :func:`build_plan_from_meta`), so a later
    stage checks the same, lifted, bounds; a record without lifts rebuilds none; a malformed entry is named."""
    plan = build_plan(problem)
    hand = [i for i, s in enumerate(sp.sphere_list) if s.link == "panda_hand"][0]
    lifts = {(int(plan.frames[3]), hand, TABLE): 0.002, (int(plan.frames[4]), hand, "obstacle_1"): 0.001}
    meta = plan_meta(problem, dataclasses.replace(plan, lifts=lifts), {}, "casadi")
    meta = json.loads(json.dumps(meta))
    assert build_plan_from_meta(problem, meta).lifts == lifts
    assert build_plan_from_meta(problem, {k: v for k, v in meta.items() if k != "lifts"}).lifts == {}
    with pytest.raises(ValidationError, match=r"lifts\[0\]"):
        build_plan_from_meta(problem, dict(meta, lifts=[[3, hand, "table"]]))


def test_a_chord_between_adjacent_frames_is_lifted_out_of_the_obstacle(problem, sp):
    """The captured problem solves, and its final path clears every object and the table along every
    Transport chord, sampled every 2 % of the chord (the refinement's own check samples by sphere travel);
    the knots the chord cut between carry lifts against that obstacle."""
    from tbbf_planner.transfer import TransferStatus, solve

    r = solve(problem)
    assert r.status is TransferStatus.SOLVED, r.message
    assert unrefinable_chord(r.report) == ""
    assert all(e.satisfied for e in r.report.entries if e.family == "between_knot_clearance")
    assert r.stats["interval_clearance_min_m"] >= 0.5 * problem.limits.clearance
    plan = build_plan_from_meta(problem, r.path.meta["plan"])
    Q = np.asarray(r.path.q, float)
    assert Q.shape[0] == plan.n
    ks = [k for k in range(plan.n - 1) if plan.seg[k] == plan.seg[k + 1]
          and plan.segments[plan.seg[k]].therblig in TRANSPORT]
    s = np.linspace(0.02, 0.98, 49)
    pos = np.repeat(ks, s.size)
    Qv = (1 - np.tile(s, len(ks)))[:, None] * Q[pos] + np.tile(s, len(ks))[:, None] * Q[pos + 1]
    gap = sample_clearance(plan, sp, Qv, pos, problem.limits.clearance)
    assert gap.min() >= 0.0, (int(plan.frames[pos[int(np.argmin(gap))]]), float(gap.min()))
    # the interval of frames 350-351 is the one that needed the lift
    k = int(np.searchsorted(plan.frames, 350))
    assert plan.frames[k] == 350 and plan.frames[k + 1] == 351
    assert not chord_shortfalls(plan, sp, Q, k, problem.limits.clearance, 0.0)
    # the rebuilt plan is the one solved: it carries the lifts of those two knots
    assert {f for (f, _, _) in plan.lifts} >= {350, 351}, plan.lifts


def test_a_chord_that_cannot_be_lifted_is_named_in_the_verdict(problem, monkeypatch):
    """With no lift allowed, the chord stays in the obstacle: the verdict names the segment, the two
    frames, the sphere, the obstacle and how deep, instead of an iteration limit."""
    import tbbf_planner.transfer.refine as refine
    from tbbf_planner.transfer import TransferStatus, solve

    monkeypatch.setattr(refine, "MAX_LIFT", 0.0)
    r = solve(problem, retries=0, diagnose=False)
    assert r.status is not TransferStatus.SOLVED
    c = r.report.meta["unrefinable_chord"]
    assert (c["segment"], c["frames"], c["against"], c["sphere"]) == (11, [350, 351], "obstacle_2", "panda_hand")
    assert 0.002 < c["depth_m"] < 0.004 and c["lift_m"] == 0.0
    assert "frames 350-351 of segment 11 (TL stamp)" in r.message and "into obstacle_2" in r.message
