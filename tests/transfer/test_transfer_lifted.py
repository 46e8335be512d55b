"""The lifted CasADi formulation (per-knot kinematics mapped over knots, Jacobian and Hessian assembled
knot by knot) is the same NLP as the direct one: its derivatives equal CasADi's own AD of the NLP."""

from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.transfer import load_problem, solve

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"


@pytest.fixture(scope="module")
def lifted(nlp_inputs):
    import casadi as ca

    from tbbf_planner.transfer.backends import CasadiBackend

    fams, sp, plan, Q0, masks = nlp_inputs("paper_stamping_com_moved.yaml")
    # every row of the dynamics families too, so that every per-knot kernel is exercised
    masks["torque"] = np.ones_like(masks["torque"])
    masks["singularity"] = np.ones_like(masks["singularity"])
    # the interpreted chain for the values, so that CasADi's AD of the NLP is the reference
    nlp, hess, jac_g, grad_f, lbx, ubx, lbg, ubg, expressed = CasadiBackend().build_lifted(
        fams, sp, plan, masks, custom_derivatives=False)
    return ca, nlp, hess, jac_g, grad_f, Q0


def test_lifted_hessian_and_jacobian_equal_automatic_differentiation(lifted):
    ca, nlp, hess, jac_g, grad_f, Q0 = lifted
    X, f, g = nlp["x"], nlp["f"], nlp["g"]
    ng = int(g.shape[0])
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", ng)
    H_ref = ca.Function("h", [X, lf, lg], [ca.triu(ca.hessian(lf * f + ca.dot(lg, g), X)[0])])
    J_ref = ca.Function("j", [X], [g, ca.jacobian(g, X)])
    F_ref = ca.Function("gf", [X], [f, ca.gradient(f, X)])
    rng = np.random.default_rng(0)
    for _ in range(2):
        x = Q0.reshape(-1) + 0.02 * rng.standard_normal(Q0.size)
        lam = rng.standard_normal(ng)
        H, Hr = hess(x, [], 0.7, lam).full(), H_ref(x, 0.7, lam).full()
        np.testing.assert_allclose(H, Hr, atol=1e-9 * max(1.0, np.abs(Hr).max()), rtol=0)
        gv, Jv = jac_g(x, [])
        gr, Jr = J_ref(x)
        np.testing.assert_allclose(np.asarray(gv), np.asarray(gr), atol=1e-12, rtol=0)
        np.testing.assert_allclose(Jv.full(), Jr.full(), atol=1e-9 * max(1.0, np.abs(Jr.full()).max()), rtol=0)
        fv, gf = grad_f(x, [])
        fr, gr = F_ref(x)
        assert abs(float(fv) - float(fr)) <= 1e-12 * max(1.0, abs(float(fr)))
        np.testing.assert_allclose(np.asarray(gf).ravel(), np.asarray(gr).ravel(),
                                   atol=1e-9 * max(1.0, np.abs(np.asarray(gr)).max()), rtol=0)


def test_compiled_chain_values_equal_the_interpreted_chain():
    """The lifted NLP's values read the compiled ``knot_chain_value``: the same numbers as ``knot_chain``."""
    from tbbf_planner.transfer.kinematics import symbolic_panda

    sp = symbolic_panda()
    Q = np.random.default_rng(1).uniform(-2.0, 2.0, (7, 9))
    a = np.asarray(sp.mapped("knot_chain_value", 9)(Q))
    b = np.asarray(sp.mapped("knot_chain", 9)(Q))
    np.testing.assert_allclose(a, b, atol=1e-14, rtol=0)


def test_lifted_and_plain_formulations_reach_the_same_solution():
    prob = load_problem(PROBLEMS / "paper_stamping_sim_coarse.yaml")
    a = solve(prob, backend="casadi", diagnose=False)
    b = solve(prob, backend="casadi", diagnose=False, formulation="plain")
    assert a.status is b.status
    assert a.stats["iterations"] == b.stats["iterations"]
    np.testing.assert_allclose(a.path.q, b.path.q, atol=1e-6, rtol=0)
    assert [(e.family, e.segment, e.satisfied) for e in a.report.entries] == \
        [(e.family, e.segment, e.satisfied) for e in b.report.entries]
