"""Multipliers carried from one solve to the next (:mod:`tbbf_planner.transfer.duals`): their map onto the
solver's rows and back, onto the rows of a refined plan, and IPOPT restarted from them."""

from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.transfer.duals import Duals, from_solver, keyed, to_solver, unkeyed

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"


def test_solver_order_round_trip_and_missing_rows_start_at_zero():
    ids = [("a", np.array([4, 1, 7])), ("b", np.array([0, 2]))]
    lam = np.array([1.0, -2.0, 3.0, 0.5, -0.25])
    d = from_solver(lam, ids, np.arange(14.0), 2)
    assert d.lam_x.shape == (2, 7) and d.lam_x[1, 6] == 13.0
    np.testing.assert_array_equal(to_solver(d, ids), lam)
    # the next solve sees other rows: those it shares keep their values, the others (and a family the
    # previous solve did not have) start at zero
    ids2 = [("b", np.array([2, 3])), ("a", np.array([1, 5, 7])), ("c", np.array([0]))]
    np.testing.assert_array_equal(to_solver(d, ids2), [-0.25, 0.0, -2.0, 0.0, 3.0, 0.0])
    assert to_solver(None, ids) is None
    assert d.norm_inf() == 13.0


@pytest.fixture(scope="module")
def stamping(nlp_inputs):
    return nlp_inputs("paper_stamping_sim_coarse.yaml")


def _random_duals(fams, sp, plan, Q, rng):
    from tbbf_planner.transfer.family import evaluate_numeric

    lam_g = {}
    for f in fams:
        if f.name == "joint_position":
            continue
        _, rows = evaluate_numeric(f, Q, sp)
        m = rows.lb.size
        if m:
            lam_g[f.name] = (np.arange(m), rng.standard_normal(m))
    return Duals(lam_g, rng.standard_normal((plan.n, 7)))


def test_keyed_multipliers_follow_the_knots_onto_a_refined_plan(stamping):
    from tbbf_planner.transfer import load_problem
    from tbbf_planner.transfer.constraints import build_families
    from tbbf_planner.transfer.retarget import build_plan

    fams, sp, plan, Q0, _ = stamping
    d = _random_duals(fams, sp, plan, Q0, np.random.default_rng(0))
    kd = keyed(d, fams, plan, Q0, sp)
    same = unkeyed(kd, fams, plan, Q0, sp)  # read back on the same plan: every value where it was
    for name, (idx, vals) in d.lam_g.items():
        np.testing.assert_array_equal(same.lam_g[name][1][idx], vals)
    np.testing.assert_array_equal(same.lam_x, d.lam_x)
    # a knot added midway between two Transport knots (the knot refinement's): the other knots keep their
    # multipliers, the new one starts at zero
    prob = load_problem(PROBLEMS / "paper_stamping_sim_coarse.yaml")
    f = plan.frames
    k = next(i for i in range(plan.n - 1) if f[i + 1] - f[i] >= 2 and i not in set(plan.keyframes))
    turns = {o: plan.symmetry_turn.get(o, 0.0) for o in prob.X_WO_demo}
    plan_r = build_plan(prob, turns, [(int(f[k]), int(f[k] + f[k + 1]) // 2, int(f[k + 1]))], rolls=plan.grasp_roll)
    assert plan_r.n == plan.n + 1
    Q_r = np.stack([np.interp(plan_r.frames, plan.frames, Q0[:, j]) for j in range(7)], axis=1)
    fams_r = build_families(prob, plan_r, sp)
    r = unkeyed(kd, fams_r, plan_r, Q_r, sp)
    new = int(np.flatnonzero(~np.isin(plan_r.frames, plan.frames))[0])
    old = np.searchsorted(plan_r.frames, plan.frames)
    np.testing.assert_array_equal(r.lam_x[old], d.lam_x)
    assert not r.lam_x[new].any()
    from tbbf_planner.transfer.family import evaluate_numeric

    for fam, fam_r in zip(fams, fams_r):
        if fam.name not in d.lam_g or fam.name == "refined_knot":
            continue
        _, rows = evaluate_numeric(fam, Q0, sp)
        _, rows_r = evaluate_numeric(fam_r, Q_r, sp)
        vals_r = r.lam_g[fam.name][1]
        at_new = rows_r.knot == new
        assert not vals_r[at_new].any()
        if rows.lb.size == rows_r.lb.size - at_new.sum():  # per-knot rows: the same rows at the old knots
            np.testing.assert_array_equal(vals_r[~at_new], d.lam_g[fam.name][1])


def test_ipopt_restarted_from_a_solution_with_its_multipliers_stops_at_once(stamping):
    """From a solution with its multipliers IPOPT is done within a few iterations (from the primal point
    alone, with the multipliers at zero, it wanders off: the reason they are carried)."""
    from tbbf_planner.transfer.backends import BackendOutcome, CasadiBackend

    fams, sp, plan, Q0, masks = stamping
    be = CasadiBackend()
    first = be.solve(fams, sp, plan, Q0, {}, masks)
    assert first.outcome is BackendOutcome.SOLVED and first.duals is not None
    again = be.solve(fams, sp, plan, first.Q, {}, masks, duals=first.duals)
    assert again.outcome is BackendOutcome.SOLVED
    assert again.iterations <= 3, again.iterations
    np.testing.assert_allclose(again.Q, first.Q, atol=5e-3, rtol=0)


def test_the_option_is_checked():
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.transfer.active_set import warm_duals_on
    from tbbf_planner.transfer.options import check_options

    assert check_options("casadi", {"warm_duals": True}, file=None, field="options") == {"warm_duals": True}
    with pytest.raises(ValidationError, match="warm_duals"):
        check_options("casadi", {"warm_duals": 1}, file=None, field="options")
    assert warm_duals_on("casadi", {"warm_duals": True})
    assert not warm_duals_on("casadi", {"warm_duals": True, "solver": "fatrop"})
    assert not warm_duals_on("drake", {"warm_duals": True})


def test_row_keys_are_frame_item_object_and_rank_row_by_row(stamping):
    """The array-wise keys equal the definition row by row: (frame of the knot, item, the object cleared or
    None, how many earlier rows share those three), as Python ints and strings."""
    from tbbf_planner.transfer.duals import _ranks, _row_keys
    from tbbf_planner.transfer.family import evaluate_numeric

    fams, sp, plan, Q0, _ = stamping
    checked = 0
    for f in fams:
        _, rows = evaluate_numeric(f, Q0, sp)
        other = rows.other if rows.other is not None else [None] * rows.lb.size
        seen, want = {}, []
        for k, it, o in zip(rows.knot, rows.item, other):
            base = (int(plan.frames[int(k)]), int(it), None if o is None else str(o))
            want.append(base + (seen.get(base, 0),))
            seen[base] = seen.get(base, 0) + 1
        got = _row_keys(f, plan, Q0, sp, None)
        assert got == want, f.name
        assert all(type(a) is type(b) for g, w in zip(got, want) for a, b in zip(g, w))
        checked += any(w[3] > 0 for w in want)
    assert checked  # some family has rows sharing frame, item and object (ranks above 0 were checked)
    # ranks on their own: repeated, interleaved kinds
    a, b = np.array([3, 1, 3, 3, 1, 0]), np.array([0, 2, 0, 1, 2, 0])
    np.testing.assert_array_equal(_ranks(a, b), [0, 0, 1, 0, 1, 0])
