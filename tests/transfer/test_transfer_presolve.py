"""The presolve: what it proves before the solve (an object out of the arm's reach, a hand that cannot fit
beside another object at any grasp), within its time, and that it rejects none of the shipped problems.

``TBBF_HEAVY_TESTS=1`` adds the cross-check that the full solve does not solve the blocked-grasp layout
either (about 10 s)."""

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.errors import TbbfError
from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer import TransferStatus, load_problem, make_problem, solve
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.clearance import ObjectClearance, wrist_gaps
from tbbf_planner.transfer.family import evaluate_numeric
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.presolve import PRESOLVE_TIME_S, hand_slack, presolve, reach_bound
from tbbf_planner.transfer.problem import _generated
from tbbf_planner.transfer.retarget import build_plan

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
SHIPPED = sorted(PROBLEMS.glob("*.yaml")) + sorted((PROBLEMS / "novel").glob("*.yaml"))


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


def test_the_reach_bound_holds_for_every_posture_and_is_tight(sp):
    """No configuration (seeded uniform samples within the limits, and the stretched-out arm) puts the TCP
    farther from the shoulder point than the bound; the best sample comes within 2 cm of it."""
    S, R = reach_bound(sp.kin)
    kin = sp.kin
    rng = np.random.default_rng(3)
    Q = rng.uniform(kin.lower, kin.upper, size=(4000, 7))
    Q[0] = np.clip([0.0, 0.0, 0.0, -0.0698, 0.0, math.pi / 2, 0.0], kin.lower, kin.upper)  # near straight
    d = np.array([np.linalg.norm(kin.fk(q)[:3, 3] - S) for q in Q])
    assert d.max() <= R + 1e-9
    assert d.max() >= R - 0.02, (d.max(), R)
    assert S[2] == pytest.approx(0.333, abs=1e-3)  # the Panda's shoulder


def test_an_object_out_of_reach_is_rejected_before_the_solve_with_the_shortfall(sp):
    prob = load_problem(PROBLEMS / "paper_stamping_sim_unreachable.yaml")
    pre = presolve(prob, sp)
    assert pre.work_ws <= PRESOLVE_TIME_S  # its share, counted in deterministic work (not a clock)
    assert pre.infeasible and pre.complete is True
    f = pre.findings[0]
    assert (f.reason, f.therblig, f.object, f.unit, f.proof) == ("out_of_reach", "G", "stamp", "m", True)
    # the stamp lies about 1.05 m out: its grasp is a good 5 cm beyond the reach bound
    assert f.shortfall > 0.05
    S, R = reach_bound(sp.kin)
    plan = build_plan(prob)
    k = f.knot
    assert np.linalg.norm(plan.X_ref[k, :3, 3] - S) - R - prob.tolerances.keyframe_position >= f.shortfall - 1e-9
    # solve() gives the verdict without running a solver
    r = solve(prob, diagnose=False)
    assert r.status is TransferStatus.INFEASIBLE and r.stats["attempts"] == 0
    assert r.stats["raw_status"] == "presolve" and r.path is None and r.report is None
    assert r.stats["presolve"]["time_s"] <= PRESOLVE_TIME_S
    assert "G(stamp)" in r.message and "out of reach" in r.message
    assert r.blocking["presolve"][0]["shortfall"] == pytest.approx(f.shortfall)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_no_shipped_problem_is_rejected(sp, path):
    """Every problem of problems/ and of the regression suite that the solve can do reaches the solve:
    the presolve rejects only the one placed out of reach, and in its time."""
    try:
        prob = load_problem(path)
    except TbbfError as exc:  # a problem whose demonstration no longer matches its file: the suite's own test says
        pytest.skip(f"does not load: {exc}")
    pre = presolve(prob, sp)
    assert pre.time_s <= PRESOLVE_TIME_S + 0.5
    if path.stem == "paper_stamping_sim_unreachable":
        assert pre.infeasible
    else:
        assert not pre.infeasible, pre.message()


def _blocked_layout(gap: float):
    """Foam-block flipping with the second block set ``gap`` m beside the first along the fingers' closing
    axis at its grasp (and turned like it), where an open finger would be."""
    d = _generated("foam_block_flipping", "sim", 0, 0, 60.0)
    sc = d.scene_obj()
    a = sc.object("foam_block_a")
    poses = {o.name: [o.x, o.y, o.yaw] for o in sc.objects}
    plan = build_plan(make_problem(d, poses))
    seg = next(s for s in plan.knot_segments if s.therblig is Therblig.GRASP and s.obj == "foam_block_a")
    k = [k for k in plan.keyframes if seg.start <= k < seg.stop][-1]
    y = plan.X_ref[k, :3, 1]
    u = y[:2] / np.linalg.norm(y[:2])
    ex, ey = np.array([math.cos(a.yaw), math.sin(a.yaw)]), np.array([-math.sin(a.yaw), math.cos(a.yaw)])
    half = abs(u @ ex) * a.spec.size[0] / 2 + abs(u @ ey) * a.spec.size[1] / 2
    c = np.array([a.x, a.y]) + u * (2 * half + gap)
    return make_problem(d, dict(poses, foam_block_b=[float(c[0]), float(c[1]), a.yaw]))


def test_a_grasp_no_turn_of_the_box_frees_is_rejected_naming_the_neighbour(sp):
    prob = _blocked_layout(0.008)
    pre = presolve(prob, sp)
    assert pre.infeasible, pre.to_dict()
    f = pre.findings[0]
    assert (f.reason, f.therblig, f.object, f.against, f.proof) == ("hand_blocked", "G", "foam_block_a",
                                                                    "foam_block_b", True)
    assert f.grasps == 18  # both sides of the box x the 9 turns about the fingers' axis
    assert f.shortfall > 0.005 and f.unit == "m"
    assert "foam_block_b" in pre.message()
    # with the neighbour well away, nothing is found
    assert not presolve(_blocked_layout(0.06), sp).infeasible


@pytest.mark.skipif(not os.environ.get("TBBF_HEAVY_TESTS"), reason="set TBBF_HEAVY_TESTS=1 (a 10-s solve)")
def test_the_full_solve_does_not_solve_the_blocked_grasp_either():
    r = solve(_blocked_layout(0.008), diagnose=False, time_limit=60.0, max_cpu_time=60.0)
    assert r.status is TransferStatus.INFEASIBLE and r.stats["attempts"] == 0
    from tbbf_planner.transfer.solve import _attempts, _Setup  # the attempts alone, the presolve bypassed
    from tbbf_planner.transfer.grasp_search import choose_symmetry

    prob = _blocked_layout(0.008)
    sp = symbolic_panda()
    plan, Q0, ok = choose_symmetry(prob, sp.kin, build_plan(prob), sp)
    att, _, _, _ = _attempts(_Setup(prob, sp, "casadi", {}), plan, Q0, ok, 2)
    assert not att.satisfied


def test_the_wrist_rows_from_poses_are_the_familys_rows(sp):
    """:func:`wrist_gaps` (no configuration) gives the object-clearance rows of the hand, fingers and
    link 7 that the family computes from joint angles whose TCP is at those poses."""
    prob = _blocked_layout(0.02)
    plan = build_plan(prob)
    fam = ObjectClearance(plan, sp, prob.limits.clearance)
    Q = np.array(plan.q_demo, float)
    knots = []
    for k in range(plan.n):
        if fam.contact[k] and len(plan.obstacles[k]):
            r = sp.kin.ik(plan.X_ref[k], plan.q_demo[k], position_tol=1e-7, rotation_tol=1e-7, max_iters=200)
            if r.ok:
                Q[k] = r.q
                knots.append(k)
    assert len(knots) >= 5
    X = np.array([sp.kin.fk(Q[k]) for k in knots])
    g = wrist_gaps(plan, sp, prob.limits.clearance, knots, X)
    d, rows = evaluate_numeric(fam, Q, sp)
    ref = {(int(kn), int(it), str(o)): float(v - lb) for v, lb, kn, it, o in
           zip(d, rows.lb, rows.knot, rows.item, rows.other)}
    assert g.margin.size > 0
    for m, kn, it, o in zip(g.margin, g.knot, g.sphere, g.other):
        assert m == pytest.approx(ref[(int(kn), int(it), str(o))], abs=1e-6)


def test_the_slack_is_the_tolerances_reach_at_the_sphere():
    from tbbf_planner.transfer.problem import Tolerances

    tol = Tolerances()
    assert hand_slack(tol, True, np.array([0.0]))[0] == pytest.approx(tol.keyframe_position, abs=1e-5)
    assert hand_slack(tol, False, np.array([0.2]))[0] == pytest.approx(
        tol.path_position + 0.2 * tol.path_rotation, rel=1e-3)


def test_the_poses_of_other_grasps_at_a_use_are_the_retargeted_ones(sp):
    """At the Use keyframes of a flip (the block held), the presolve's poses under another turn of the pad
    and another turn of the grasp about the fingers' axis are those retargeting builds for that grasp."""
    import tbbf_planner.transfer.presolve as P

    prob = _blocked_layout(0.06)
    plan = build_plan(prob)
    c = P._Ctx(prob, plan, sp, Budget.begin(60.0))
    turns = dict(plan.symmetry_turn, flip_pad=plan.symmetry_turn.get("flip_pad", 0.0) + math.pi)
    rolls = {"foam_block_a": 0.3}
    built = c.variant(turns, rolls)
    use = next(s for s in plan.knot_segments if s.therblig is Therblig.USE)
    ks = [int(k) for k in plan.keyframes if use.start <= k < use.stop]
    assert ks
    for k in ks:
        j = int(np.searchsorted(built.frames, plan.frames[k]))
        assert np.abs(P._variant_pose(c, k, use.obj, turns, rolls) - built.X_ref[j]).max() < 1e-6
        assert P._poses_exact(c, k, use.obj, [(turns, rolls)])


def _verdict(pre) -> dict:
    d = pre.to_dict()
    d.pop("time_s")  # CPU seconds: a record of the run, not part of the verdict
    return d


@pytest.mark.parametrize("share", [0.8, 0.1])
def test_the_presolve_gives_the_same_result_with_the_cpu_clock_3x_fast(sp, loaded_cpu_clock, share):
    """The blocked grasp's proof takes about 0.5 ws of the presolve's work (18 grasps checked, about 0.4 CPU
    s): within a share of 0.8 it is found, within 0.1 the checks stop short with no verdict; either way the
    result is the same when the CPU clock runs 3x fast (a loaded machine), as the work counted does not
    change (with a CPU-clock deadline of 0.8 s instead, the 3x clock cuts the proof short)."""
    prob = _blocked_layout(0.008)
    plan = build_plan(prob)
    ref = presolve(prob, sp, plan, time_s=share)
    assert ref.clock == "work" and ref.work_ws > 0.0
    if share >= 0.8:
        assert ref.infeasible and ref.complete and ref.findings[0].grasps == 18, ref.to_dict()
        assert ref.work_ws <= share
    else:
        assert not ref.infeasible and not ref.complete
        assert "cut short (time)" in ref.checks.values()
    loaded_cpu_clock(3.0)
    assert _verdict(presolve(prob, sp, plan, time_s=share)) == _verdict(ref)


def test_the_presolves_work_is_charged_to_the_transfers_budget_within_its_share(sp):
    """Given the transfer's budget, the presolve charges its work to that budget's ledger (its own kinds)
    and stops at its share of what is left; on a clock budget its share is seconds of that clock."""
    prob = _blocked_layout(0.008)
    plan = build_plan(prob)
    whole = Budget.begin(30.0)
    pre = presolve(prob, sp, plan, budget=whole)
    kinds = {k: v for k, v in whole.ledger.by_kind.items() if k.startswith("presolve_")}
    assert set(kinds) >= {"presolve_plan", "presolve_gaps"}
    assert sum(kinds.values()) == pytest.approx(pre.work_ws) and whole.ledger.work == pytest.approx(pre.work_ws)
    assert pre.infeasible and whole.left() == pytest.approx(30.0 - pre.work_ws)
    # a whole budget smaller than the share: the presolve gets what there is, and stops there
    small = Budget.begin(0.1)
    cut = presolve(prob, sp, plan, budget=small)
    assert not cut.complete and not cut.infeasible and small.spent()
    assert _verdict(cut) == _verdict(presolve(prob, sp, plan, time_s=0.1))
    on_cpu = presolve(prob, sp, plan, budget=Budget.begin(60.0, "cpu"))
    assert on_cpu.clock == "cpu" and on_cpu.infeasible
