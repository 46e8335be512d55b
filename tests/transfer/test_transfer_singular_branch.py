"""A warm start on an IK branch below the manipulability floor is not an iteration limit.

``singular_stamping_sim_1407.yaml`` (paper stamping, a fresh demonstration and an unfiltered layout) puts
the stamp 0.31 m from the base. Tracked from the demonstration's posture, the arm reaches every keyframe
and path knot of the stamp's Grasp and Release with the elbow folded against its limit, where the
manipulability is 0.0035 against a floor of 0.005: on that branch the hand's poses and the floor conflict
(the self-motion cannot raise it), and IPOPT spent its whole budget trading the poses for it. Another branch
reaches the same poses with a manipulability near 0.04."""

import importlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tbbf_planner.transfer.backends import BackendOutcome
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.problem import load_problem
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.solve import TransferStatus, solve
from tbbf_planner.transfer.warm_start import singular_knots, warm_start

solve_mod = importlib.import_module("tbbf_planner.transfer.solve")  # the package exports the function `solve`

HERE = Path(__file__).resolve().parent
#: the grasp search's symmetry turn of the stamp on this layout
STAMP_TURN = 0.20937224840837043


@pytest.fixture(scope="module")
def problem():
    return load_problem(HERE / "singular_stamping_sim_1407.yaml")


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


def test_the_warm_start_leaves_the_branch_below_the_manipulability_floor(problem, sp):
    plan = build_plan(problem, {"stamp": STAMP_TURN})
    lim, margin, w_min = problem.panda_limits(), problem.limits.joint_margin, problem.limits.manipulability_min
    Q_old, ok_old = warm_start(plan, sp.kin, lim, margin)  # no floor: the tracked branch, as before
    assert ok_old.all()
    low = singular_knots(plan, sp.kin, Q_old, w_min)
    assert low.sum() >= 10  # the stamp's Grasp and Release, on the folded elbow
    assert {plan.knot_segments[int(plan.seg[k])].obj for k in np.flatnonzero(low)} == {"stamp"}
    Q, ok = warm_start(plan, sp.kin, lim, margin, w_min)
    assert ok.all()
    assert not singular_knots(plan, sp.kin, Q, w_min).any()
    w = np.array([sp.kin.manipulability(Q[k]) for k in np.flatnonzero(low)])
    assert w.min() > 2 * w_min
    # the poses are still reached there (the keyframes within their tolerance)
    X = sp.kin.fk_batch(Q[low])
    assert np.abs(X[:, :3, 3] - plan.X_ref[low, :3, 3]).max() < problem.tolerances.keyframe_position


def test_singular_knots_reads_the_pose_constrained_knots_only(problem, sp):
    plan = build_plan(problem, {"stamp": STAMP_TURN})
    Q = np.zeros((plan.n, 7))  # joint 4 at 0: singular everywhere
    low = singular_knots(plan, sp.kin, Q, problem.limits.manipulability_min)
    fixed = np.ones(plan.n, bool)
    fixed[np.asarray(plan.free, int)] = False
    assert (low == fixed).all()
    assert not singular_knots(plan, sp.kin, Q, 0.0).any()


def test_the_transfer_solves_on_its_first_attempt(problem):
    # before: iteration_limit after 30 ws of work (five attempts, 300 iterations each on the first two)
    r = solve(problem)
    assert r.status is TransferStatus.SOLVED, r.message
    assert r.report.satisfied
    assert r.stats["attempts"] == 1
    assert r.stats["iterations"] < 100
    assert r.stats["work_used_ws"] < 10.0


def test_unreached_contact_knots_look_at_the_turned_grasps_before_the_first_attempt(problem, sp, monkeypatch):
    """A plan whose warm start leaves a keyframe unreached: the turned grasps are searched first and the
    first attempt solves the plan they return (and the search is not repeated after it)."""
    plan = build_plan(problem, {"stamp": STAMP_TURN})
    Q0 = np.tile(plan.q_demo[:1], (plan.n, 1))
    ok = np.ones(plan.n, bool)
    ok[int(plan.keyframes[1])] = False
    assert solve_mod.unreached_contact(plan, ok) == 1
    assert solve_mod.unreached_contact(plan, np.ones(plan.n, bool)) == 0
    rolled = build_plan(problem, {"stamp": STAMP_TURN}, rolls={"stamp": 0.3})
    calls = []

    def fake_roll(problem_, kin, sp_, plan_, Q0_, ok_, score, blocked, budget=None):
        calls.append(("roll", plan_))
        return rolled, np.tile(rolled.q_demo[:1], (rolled.n, 1)), np.ones(rolled.n, bool)

    class Done:
        satisfied = True
        result = SimpleNamespace(outcome=BackendOutcome.SOLVED)
        report = None

    def fake_attempt(su, plan_, Q0_, ok_, duals=None):
        calls.append(("attempt", plan_))
        return Done()

    monkeypatch.setattr(solve_mod, "roll_grasps", fake_roll)
    monkeypatch.setattr(solve_mod, "warm_start_score", lambda *a, **k: (0.0, None, None, 0.0))
    monkeypatch.setattr(solve_mod, "_attempt", fake_attempt)
    su = solve_mod._Setup(problem, sp, "casadi", {})
    out, attempts, blocked, short = solve_mod._attempts(su, plan, Q0, ok, retries=2)
    assert [c[0] for c in calls] == ["roll", "attempt"]
    assert calls[0][1] is plan and calls[1][1] is rolled
    assert attempts == 1 and out.satisfied and not short
    # every contact knot reached: the first attempt solves the plan as chosen, with no search before it
    calls.clear()
    solve_mod._attempts(su, plan, Q0, np.ones(plan.n, bool), retries=2)
    assert [c[0] for c in calls] == ["attempt"] and calls[0][1] is plan
