"""The Fatrop option of the CasADi back-end (:mod:`tbbf_planner.transfer.fatrop_backend`): the NLP written
in stages is the transfer's NLP, in the block structure Fatrop takes, and Fatrop solves it to IPOPT's
solution; bad options and rows that cannot be staged are named errors."""

from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer import load_problem, solve
from tbbf_planner.transfer.options import check_options

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"


@pytest.fixture(scope="module")
def staged(nlp_inputs):
    from tbbf_planner.transfer.backends import CasadiBackend
    from tbbf_planner.transfer.fatrop_backend import staged_nlp

    fams, sp, plan, Q0, masks = nlp_inputs("paper_stamping_sim_coarse.yaml")
    st = staged_nlp(fams, sp, plan, masks)
    lifted = CasadiBackend().build_lifted(fams, sp, plan, masks, custom_derivatives=False)
    return st, lifted, Q0


def _viol(g, lb, ub):
    g = np.asarray(g, float).ravel()
    return np.maximum(np.maximum(lb - g, g - ub), 0.0)


def test_staged_nlp_is_the_lifted_nlp(staged):
    import casadi as ca

    st, (nlp, *_, lbx, ubx, lbg, ubg, _e), Q0 = staged
    F = ca.Function("f", [nlp["x"]], [nlp["f"], nlp["g"]])
    Fs = ca.Function("fs", [st.nlp["x"]], [st.nlp["f"], st.nlp["g"]])
    rng = np.random.default_rng(3)
    for _ in range(2):
        Q = Q0 + 0.05 * rng.standard_normal(Q0.shape)
        f, g = F(Q.reshape(-1))
        w = st.layout.w_from_q(Q)
        np.testing.assert_allclose(st.layout.q_from_w(w), Q, atol=0, rtol=0)
        fs, gs = Fs(w)
        assert abs(float(fs) - float(f)) <= 1e-10 * max(1.0, abs(float(f)))
        # the same rows (the gaps, zero on a consistent w, besides), so the same violations
        lb, ub = np.where(lbg < -1e19, -np.inf, lbg), np.where(ubg > 1e19, np.inf, ubg)
        v, vs = _viol(g, lb, ub), _viol(gs, st.lbg, st.ubg)
        assert np.asarray(gs).size == np.asarray(g).size + sum(st.layout.nx[1:])
        np.testing.assert_allclose(np.sort(vs)[-v.size:], np.sort(v), atol=1e-12, rtol=0)
        assert np.count_nonzero(vs) == np.count_nonzero(v) > 0
    # the joint range bounds the knots' own copies, nothing else
    assert np.isfinite(st.lbw).sum() == np.isfinite(lbx).sum() > 0


def test_staged_nlp_has_fatrops_block_structure(staged):
    """Each stage's rows read its own (x_k, u_k) only (x_{k+1} with the identity, in its gaps); the Hessian
    of the Lagrangian is block diagonal by stage (Fatrop's interface keeps those blocks only)."""
    import casadi as ca

    st = staged[0]
    lay, W, g = st.layout, st.nlp["x"], st.nlp["g"]
    stage_of_col = np.zeros(lay.size, int)
    for k in range(lay.n):
        stage_of_col[lay.off[k]:lay.off[k] + lay.nx[k] + lay.nu[k]] = k
    row_stage, r = [], 0
    for k in range(lay.n):
        gap = lay.nx[k + 1] if k < lay.n - 1 else 0
        row_stage += [(k, True)] * gap + [(k, False)] * st.ng[k]
    assert len(row_stage) == g.shape[0]
    J = ca.Function("j", [W], [ca.jacobian(g, W)])(lay.w_from_q(staged[2]))
    rr, cc = J.sparsity().get_triplet()
    vals = np.asarray(J.nonzeros())
    for r, c, v in zip(rr, cc, vals):
        k, is_gap = row_stage[r]
        s = stage_of_col[c]
        assert s == k or (is_gap and s == k + 1 and v == 1.0), (r, c, k, s)
    lam = ca.MX.sym("lam", g.shape[0])
    H = ca.hessian(st.nlp["f"] + ca.dot(lam, g), W)[0]
    hr, hc = H.sparsity().get_triplet()
    assert len(hr) and np.array_equal(stage_of_col[np.asarray(hr)], stage_of_col[np.asarray(hc)])


def test_fatrop_solves_to_ipopts_solution():
    """At a tight tolerance the two solvers meet (measured: 8e-4 rad, cost 3e-5 relative; at the default
    1e-4 they stop 1e-2 rad apart, each within its tolerance of the same optimum)."""
    prob = load_problem(PROBLEMS / "paper_stamping_sim_coarse.yaml")
    a = solve(prob, diagnose=False, tol=1e-6)
    b = solve(prob, diagnose=False, solver="fatrop", tol=1e-6)
    assert a.ok and b.ok, (a.message, b.message)
    assert b.stats["raw_status"] == "fatrop_0" and a.stats["raw_status"] == "Solve_Succeeded"
    assert b.stats["backend"] == "casadi" and b.report.satisfied
    assert abs(b.stats["cost"] - a.stats["cost"]) <= 1e-4 * abs(a.stats["cost"])
    np.testing.assert_allclose(b.path.q, a.path.q, atol=2e-3, rtol=0)
    # a different solver, not the same run twice: Fatrop's iterations are its own
    assert b.stats["iterations"] != a.stats["iterations"]


@pytest.mark.parametrize("options, field, match", [
    ({"solver": "fatropp"}, "options.solver", "'ipopt', 'fatrop'"),
    ({"solver": "fatrop", "fatrop": {"kappa_d": 1e-5}}, "options.fatrop.kappa_d", "unknown FATROP option"),
    ({"fatrop": {"max_iter": -1}}, "options.fatrop.max_iter", "an integer"),
])
def test_bad_fatrop_options_are_named(options, field, match):
    with pytest.raises(ValidationError, match=match) as ei:
        check_options("casadi", options, field="options")
    assert ei.value.field == field


def test_bad_fatrop_option_in_solve_is_invalid_input():
    prob = load_problem(PROBLEMS / "paper_stamping_sim_coarse.yaml")
    r = solve(prob, diagnose=False, solver="fatrop", fatrop={"max_itr": 5})
    assert r.status.value == "invalid_input" and "options.fatrop.max_itr" in r.message


def test_rows_are_staged_on_their_last_knots_stage_with_the_history_they_read():
    from tbbf_planner.transfer.fatrop_backend import FatropStructureError, _stage_of, stage_layout

    assert _stage_of(np.array([3, 4, 5]), 10, 0, True) == 4
    assert _stage_of(np.array([3, 4]), 10, 0, True) == 3
    assert _stage_of(np.array([2, 5]), 10, 0, True) == 4
    assert _stage_of(np.array([9]), 10, 0, False) == 9
    # a row on stage 4 reading knot 1: stage 4 holds 3 knots back, the stages before pass them on
    lay = stage_layout(6, np.array([0, 0, 0, 0, 3, 0]))
    assert lay.hist == (0, 0, 1, 2, 3, 0) and lay.nx == (7, 7, 14, 21, 28, 7) and lay.nu == (7,) * 5 + (0,)
    Q = np.arange(42.0).reshape(6, 7)
    w = lay.w_from_q(Q)
    assert w.size == lay.size == sum(lay.nx) + sum(lay.nu)
    assert w[lay.column(4, 1, 2)] == Q[1, 2] and w[lay.column(4, 5, 0)] == Q[5, 0] and w[lay.column(0, 0, 6)] == Q[0, 6]
    np.testing.assert_array_equal(lay.q_from_w(w), Q)
    with pytest.raises(FatropStructureError, match="knot 0 has no copy on stage 4"):
        lay.column(4, 0, 0)
    with pytest.raises(FatropStructureError, match="nonlinear row 7"):
        _stage_of(np.array([2, 3]), 10, 7, False)
    with pytest.raises(FatropStructureError, match="at least 2 knots"):
        stage_layout(1)


def test_fatrop_return_codes_claim_no_infeasibility():
    from tbbf_planner.transfer.backends import BackendOutcome
    from tbbf_planner.transfer.fatrop_backend import _outcome

    assert _outcome(0, 12, 300) is BackendOutcome.SOLVED
    assert _outcome(1, 301, 300) is BackendOutcome.ITERATION_LIMIT
    assert _outcome(1, 64, 300) is BackendOutcome.NUMERICAL_FAILURE
    assert _outcome(-1, 0, 300) is BackendOutcome.NUMERICAL_FAILURE
