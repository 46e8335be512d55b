"""The clearance rows around a Use with a held tool and a tool lifted after its grasp: the hand and
fingers keep out of the Use's target (only the tool works in it, no deeper than the demonstration's
contact), the held tool keeps out of the clutter during a Use, and a lifted tool does not sink back onto
the table at the transport's first knot."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.therbligs import Therblig

PROBLEMS = Path(__file__).resolve().parents[2] / "problems" / "novel"


@pytest.fixture(scope="module")
def sp():
    from tbbf_planner.transfer.kinematics import symbolic_panda

    return symbolic_panda()


def _plan(task: str):
    from tbbf_planner.transfer import load_problem
    from tbbf_planner.transfer.retarget import build_plan

    prob = load_problem(PROBLEMS / f"{task}_com.yaml")
    return prob, build_plan(prob)


def _ik(sp, plan, knots, X=None):
    """Joint configurations of every knot (the demonstration's), those of ``knots`` by IK to ``X`` (default:
    the plan's references there)."""
    Q = np.array(plan.q_demo, float)
    for i, k in enumerate(knots):
        res = sp.kin.ik(plan.X_ref[k] if X is None else X[i], q_init=plan.q_demo[k])
        assert res.ok, f"IK failed at knot {k}"
        Q[k] = res.q
    return Q


def _rows(fam, Q, sp):
    from tbbf_planner.transfer.family import evaluate_numeric

    g, rows = evaluate_numeric(fam, Q, sp)
    return np.asarray(g, float).ravel(), rows


def _use(plan, obj):
    i = next(i for i, s in enumerate(plan.segments) if s.therblig is Therblig.USE and s.obj == obj)
    return np.flatnonzero(plan.seg == i)


@pytest.fixture(scope="module")
def spoon():
    return _plan("spoon_tilting")


def test_hand_keeps_out_of_the_use_target(spoon, sp):
    """The sugar bowl is an obstacle of the hand while the spoon scoops: at the reference the rows hold
    (the floor is the demonstration's own gap), with the hand moved over the bowl's middle they fail."""
    from tbbf_planner.transfer.clearance import wrist_gaps

    prob, plan = spoon
    ks = _use(plan, "sugar_bowl")
    assert all("sugar_bowl" in [o.name for o in plan.obstacles[k]] for k in ks)
    assert all(plan.use_target[k] == "sugar_bowl" for k in ks)
    at_ref = wrist_gaps(plan, sp, prob.limits.clearance, ks)
    on = at_ref.other == "sugar_bowl"
    assert on.sum() >= ks.size and at_ref.margin[on].min() >= -1e-9
    bowl = next(o for o in plan.obstacles[ks[0]] if o.name == "sugar_bowl")
    X = plan.X_ref[ks].copy()
    X[:, :2, 3] = bowl.xy
    X[:, 2, 3] = bowl.height - 0.02
    inside = wrist_gaps(plan, sp, prob.limits.clearance, ks, X)
    on = inside.other == "sugar_bowl"
    worst = np.full(plan.n, np.inf)
    np.minimum.at(worst, inside.knot[on], inside.margin[on])
    assert worst[ks].max() < -0.01  # every knot of the scoop: the fingers in the bowl


def test_held_tool_keeps_out_of_clutter_during_a_use(spoon, sp):
    """An object under the spoon's far end during the scoop: the held spoon's rows against it exist
    (bound 0) and fail at the reference; the rows against the bowl itself hold there."""
    from tbbf_planner.transfer.clearance import ObjectClearance
    from tbbf_planner.transfer.retarget import Obstacle

    prob, plan = spoon
    ks = _use(plan, "sugar_bowl")
    k = int(ks[ks.size // 2])
    H = plan.held[k]
    far = int(np.argmax(np.linalg.norm(H[:, :3], axis=1)))  # the sphere farthest from the TCP
    c = plan.X_ref[k, :3, :3] @ H[far, :3] + plan.X_ref[k, :3, 3]
    probe = Obstacle("probe", c[:2] + np.array([0.0, 0.05]), np.array([0.05, 0.05]), 0.0, 0.05, float(c[2]))
    obstacles = tuple(o + (probe,) if plan.seg[j] == plan.seg[k] else o for j, o in enumerate(plan.obstacles))
    plan_p = dataclasses.replace(plan, obstacles=obstacles)
    Q = _ik(sp, plan_p, ks)
    fam = ObjectClearance(plan_p, sp, prob.limits.clearance)
    g, rows = _rows(fam, Q, sp)
    S = sp.n_spheres
    at = np.isin(rows.knot, ks) & (rows.item >= S)
    on_probe = at & (rows.other == "probe")
    assert on_probe.any() and np.all(rows.lb[on_probe] == 0.0)
    assert (g[on_probe] - rows.lb[on_probe]).min() < -0.01
    on_bowl = at & (rows.other == "sugar_bowl")
    assert on_bowl.any() and np.all(rows.lb[on_bowl] <= 0.0)
    assert (g[on_bowl] - rows.lb[on_bowl]).min() >= -1e-3  # IK to 0.1 mm / 1 mrad
    # the held spheres at contact knots count among the ones the keyframes fix (the grasp search sees them)
    assert fam.keyframe_fixed(rows)[on_probe].all()


def test_lifted_tool_clears_the_table_after_its_grasp(sp):
    """Paper stamping: at the first knot of the transport after the grasp the held stamp's table rows
    hold at the reference and fail with the hand 3 mm lower."""
    from tbbf_planner.transfer.clearance import TableClearance

    prob, plan = _plan("paper_stamping")
    g_i = next(i for i, s in enumerate(plan.segments) if s.therblig is Therblig.GRASP)
    assert plan.segments[g_i + 1].therblig is Therblig.TRANSPORT_LOADED
    k0 = int(np.flatnonzero(plan.seg == g_i + 1)[0])
    assert plan.held[k0].shape[0] and not plan.held_vs_table[k0]
    X = plan.X_ref[k0]
    z_ref = X[2, :3] @ plan.held[k0][:, :3].T + X[2, 3] - plan.held[k0][:, 3]
    assert z_ref.min() < prob.limits.clearance  # the stamp still near the table there
    fam = TableClearance(plan, sp, prob.limits.clearance)
    for dz, ok in ((0.0, True), (-0.003, False)):
        Xk = X.copy()
        Xk[2, 3] += dz
        g, rows = _rows(fam, _ik(sp, plan, [k0], [Xk]), sp)
        at = (rows.knot == k0) & (rows.item >= sp.n_spheres)
        assert at.sum() == plan.held[k0].shape[0]
        m = (g[at] - rows.lb[at]).min()
        assert (m >= -1e-3) if ok else (m < -0.002), (dz, m)
        np.testing.assert_allclose(rows.lb[at], np.minimum(prob.limits.clearance, z_ref), atol=1e-12)


def test_the_grasp_search_keeps_the_held_spoon_off_the_clutter():
    """Spoon com trial 1514 (oracle poses, ``use_clutter_spoon_com_1514.yaml``): at the sugar bowl's turn
    the search used to choose (0.867 rad) the scooping spoon's far end lies in ``green_apple`` at the
    reference; the search now sees the held spoon's spheres at the contact knots and takes a turn whose
    scoop keeps the whole spoon out of the apple."""
    from tbbf_planner.transfer import load_problem
    from tbbf_planner.transfer.grasp_search import choose_symmetry
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.retarget import build_plan

    prob = load_problem(Path(__file__).with_name("use_clutter_spoon_com_1514.yaml"))

    def worst(plan):
        ks = _use(plan, "sugar_bowl")
        apple = next(o for o in plan.obstacles[ks[0]] if o.name == "green_apple")
        H = plan.held[ks[0]]
        C = np.einsum("nij,pj->npi", plan.X_ref[ks, :3, :3], H[:, :3]) + plan.X_ref[ks, None, :3, 3]
        return float((apple.signed_distance(C.reshape(-1, 3)).reshape(ks.size, -1) - H[:, 3]).min())

    assert worst(build_plan(prob, {"sugar_bowl": 0.8674})) < -0.01
    sp = symbolic_panda()
    plan, _, _ = choose_symmetry(prob, sp.kin, build_plan(prob), sp)
    assert worst(plan) >= 0.0
