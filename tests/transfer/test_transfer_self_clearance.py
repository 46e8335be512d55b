"""The arm's self-clearance family: which sphere pairs it checks, that it fails a folded arm, that the
solver's rows agree with the report's, and that a solve keeps the pairs apart."""

import numpy as np
import pytest

from tbbf_planner.transfer.family import evaluate_numeric
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.self_clearance import MIN_JOINT_GAP, SelfClearance, self_pairs

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: the elbow folded shut and the wrist bent back: the fingers inside link 3 (about 41 mm deep)
FOLDED = np.array([0.0, -0.785, 0.0, -3.0, 0.0, 0.5, 0.785])


@pytest.fixture(scope="module")
def setup():
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.transfer import make_problem
    from tbbf_planner.transfer.retarget import build_plan

    sp = symbolic_panda()
    demo = generate_demonstration("board_rolling", "sim", 0)  # a long tool carried: held-object rows
    plan = build_plan(make_problem(demo, {}))
    return sp, plan, SelfClearance(plan, sp, 0.01)


def test_the_pairs_are_far_apart_in_the_chain_and_apart_at_the_nominal_posture(setup):
    sp, _, _ = setup
    pairs = self_pairs(sp)
    joints = np.array([s.joint for s in sp.sphere_list])
    assert pairs.size and (np.abs(joints[pairs[:, 1]] - joints[pairs[:, 0]]) >= MIN_JOINT_GAP).all()
    P = np.asarray(sp.spheres(HOME))
    gap = np.linalg.norm(P[:, pairs[:, 0]] - P[:, pairs[:, 1]], axis=0) - sp.sphere_radii[pairs].sum(axis=1)
    assert gap.min() > 0.05  # no pair overlaps (nor nearly) where the arm is at rest


def test_a_folded_arm_violates_it_and_the_demonstration_does_not(setup):
    sp, plan, fam = setup
    g, rows = evaluate_numeric(fam, plan.q_demo, sp)
    assert g.min() > fam.clearance, "the demonstration keeps its links apart"
    assert rows.knot.max() == plan.n - 1 and np.any(rows.item >= sp.n_spheres)  # the held rolling pin too
    Q = plan.q_demo.copy()
    Q[plan.n // 2] = FOLDED
    g, rows = evaluate_numeric(fam, Q, sp)
    bad = g < fam.clearance
    assert bad.any() and set(rows.knot[bad]) == {plan.n // 2}
    arm = rows.item[bad] < sp.n_spheres  # (the held pin's spheres meet the elbow there too)
    assert g.min() < -0.03 and {sp.sphere_list[i].link for i in rows.item[bad][arm]} >= {"panda_link3"}


def test_the_solver_rows_are_the_report_rows(setup):
    import casadi as ca

    sp, plan, fam = setup
    Q = plan.q_demo.copy()
    Q[3] = FOLDED
    g, _ = evaluate_numeric(fam, Q, sp)
    active = g < fam.clearance + 0.06
    X = ca.MX.sym("q", 7, plan.n)
    r = fam.evaluate(X, sp, active=active)
    f = ca.Function("g", [X], [r.g])
    assert np.allclose(np.asarray(f(Q.T)).ravel(), g[active], atol=1e-9)


def test_the_lifted_hessian_with_these_rows_equals_automatic_differentiation(setup):
    """Rows coupling two spheres (and the held pin's spheres, which move with the hand, against the
    elbow) at a folded knot: the lifted NLP's assembled Hessian of the Lagrangian is CasADi's own AD of it."""
    import casadi as ca

    from tbbf_planner.robot.limits import PandaLimits
    from tbbf_planner.transfer.backends import CasadiBackend
    from tbbf_planner.transfer.constraints import JointPosition

    sp, plan, fam = setup
    lim = PandaLimits.load()
    fams = [JointPosition(plan, lim.q_min, lim.q_max, 0.0), fam]
    Q0 = plan.q_demo.copy()
    Q0[plan.n // 2] = FOLDED
    g0, rows = evaluate_numeric(fam, Q0, sp)
    masks = {fam.name: g0 < fam.clearance + 0.06}
    assert np.any(rows.item[masks[fam.name]] >= sp.n_spheres)  # held-object rows among them
    nlp, hess, *_ = CasadiBackend().build_lifted(fams, sp, plan, masks, custom_derivatives=False)
    X, f, g = nlp["x"], nlp["f"], nlp["g"]
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", int(g.shape[0]))
    H_ref = ca.Function("h", [X, lf, lg], [ca.triu(ca.hessian(lf * f + ca.dot(lg, g), X)[0])])
    rng = np.random.default_rng(3)
    x = Q0.reshape(-1) + 0.01 * rng.standard_normal(Q0.size)
    lam = rng.standard_normal(int(g.shape[0]))
    H, Hr = hess(x, [], 0.5, lam).full(), H_ref(x, 0.5, lam).full()
    assert np.abs(Hr).max() > 1.0
    np.testing.assert_allclose(H, Hr, atol=1e-9 * np.abs(Hr).max(), rtol=0)


def test_a_solve_from_a_folded_warm_start_unfolds_the_arm(setup):
    """IPOPT on the lifted NLP (the default) and on the plain one, this family and the joint limits only:
    the folded knot is pulled apart, to the same solution."""
    from tbbf_planner.robot.limits import PandaLimits
    from tbbf_planner.transfer.backends import BackendOutcome, get_backend
    from tbbf_planner.transfer.constraints import JointPosition

    sp, plan, fam = setup
    lim = PandaLimits.load()
    fams = [JointPosition(plan, lim.q_min, lim.q_max, 0.0), fam]
    Q0 = plan.q_demo.copy()
    k = plan.n // 2
    Q0[k] = FOLDED
    g0, _ = evaluate_numeric(fam, Q0, sp)
    masks = {fam.name: g0 < fam.clearance + 0.06}
    assert g0[masks[fam.name]].min() < 0.0
    sols = []
    for form in ("lifted", "plain"):
        res = get_backend("casadi").solve(fams, sp, plan, Q0, {"max_iter": 200, "print_level": 0,
                                                               "formulation": form}, masks)
        assert res.outcome is BackendOutcome.SOLVED, res
        g, _ = evaluate_numeric(fam, res.Q, sp)
        assert g[masks[fam.name]].min() >= fam.clearance - 1e-6
        sols.append(res)
    assert sols[0].iterations == sols[1].iterations
    np.testing.assert_allclose(sols[0].Q, sols[1].Q, atol=1e-6, rtol=0)
