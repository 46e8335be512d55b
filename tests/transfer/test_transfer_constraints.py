"""Constraint families against analytic cases, and retargeting invariants."""

import dataclasses

import numpy as np
import pytest

from tbbf_planner.geometry import make_pose, rot_z
from tbbf_planner.transfer.constraints import (JointVelocity, PoseOrientation, PosePosition, Singularity,
                                               TableClearance, Torque, build_families, evaluate_numeric)
from tbbf_planner.transfer.kinematics import HAND_LINKS, symbolic_panda
from tbbf_planner.transfer.problem import _generated, make_problem
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.therbligs import Therblig


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


@pytest.fixture(scope="module")
def demo():
    return _generated("paper_stamping", "sim", 0, 0, 60.0)


@pytest.fixture(scope="module")
def plan(demo):
    return build_plan(make_problem(demo, {}))


def test_joint_velocity_is_the_finite_difference(plan, sp):
    Q = np.outer(plan.t, np.ones(7)) * 0.3  # 0.3 rad/s on every joint
    f = JointVelocity(plan, np.full(7, 0.2), 1.0)
    g, rows = evaluate_numeric(f, Q, sp)
    np.testing.assert_allclose(g, 0.3, atol=1e-12, rtol=0)
    viol, margin = f.measure(g, rows.lb, rows.ub)
    np.testing.assert_allclose(viol, 0.1, atol=1e-12, rtol=0)


def test_pose_position_and_orientation_measure_distance_and_angle(plan, sp):
    k = int(plan.keyframes[0])
    Q = np.tile(plan.q_demo[k], (plan.n, 1))
    X = sp.kin.fk(plan.q_demo[k])
    shifted = dataclasses.replace(plan, X_ref=plan.X_ref.copy())
    shifted.X_ref[k] = X @ make_pose(rot_z(0.1), (0.0, 0.0, 0.0))
    shifted.X_ref[k, :3, 3] = X[:3, 3] + np.array([0.003, 0.004, 0.0])  # 5 mm away
    fp = PosePosition("keyframe_position", shifted, np.array([k]), 0.001)
    g, rows = evaluate_numeric(fp, Q, sp)
    viol, margin = fp.measure(g, rows.lb, rows.ub)
    assert viol[0] == pytest.approx(0.004, abs=1e-9)
    fo = PoseOrientation("keyframe_orientation", shifted, np.array([k]), 0.01)
    g, rows = evaluate_numeric(fo, Q, sp)
    viol, margin = fo.measure(g, rows.lb, rows.ub)
    assert viol[0] == pytest.approx(0.09, abs=1e-7)


def test_singularity_and_torque_match_pinocchio(plan, sp):
    kin = sp.kin
    Q = plan.q_demo
    f = Singularity(plan, 0.005)
    g, rows = evaluate_numeric(f, Q, sp)
    _, margin = f.measure(g, rows.lb, rows.ub)
    expect = np.array([kin.manipulability(q) for q in Q]) - 0.005
    np.testing.assert_allclose(margin, expect, atol=1e-9, rtol=0)
    t = Torque(plan, kin.limits.tau_max, 0.1)
    g, _ = evaluate_numeric(t, Q, sp)
    k = 40
    np.testing.assert_allclose(g.reshape(plan.n, 7)[k], kin.gravity(Q[k]) - kin.jacobian(Q[k]).T @ plan.wrench_W[k],
                               atol=1e-9, rtol=0)


def test_table_clearance_is_sphere_height_minus_radius(plan, sp):
    f = TableClearance(plan, sp, 0.01)
    Q = plan.q_demo
    g, rows = evaluate_numeric(f, Q, sp)
    i = int(np.flatnonzero(rows.item < sp.n_spheres)[0])
    k, j = int(rows.knot[i]), int(rows.item[i])
    s = sp.sphere_list[j]
    X = sp.kin.frame_pose(Q[k], f"panda_joint{s.joint}")
    assert g[i] == pytest.approx((X[:3, :3] @ s.p_JS + X[:3, 3])[2] - s.radius, abs=1e-9)


def test_moving_an_object_moves_its_keyframes_by_the_same_transform(demo):
    scene = demo.scene_obj()
    o = scene.object("stamp")
    dx, dy, dyaw = 0.04, -0.03, 0.3
    p0 = build_plan(make_problem(demo, {}))
    p1 = build_plan(make_problem(demo, {"stamp": [o.x + dx, o.y + dy, o.yaw + dyaw]}))
    # the stamp is a cylinder: its yaw is a symmetry, so only its translation moves the hand
    T = make_pose(rot_z(o.yaw), (o.x + dx, o.y + dy, 0)) @ np.linalg.inv(make_pose(rot_z(o.yaw), (o.x, o.y, 0)))
    assert p1.symmetry_turn == {"stamp": pytest.approx(-dyaw)}
    g = [i for i, s in enumerate(p0.segments) if s.therblig is Therblig.GRASP][0]
    ks = [k for k in p0.keyframes if p0.seg[k] == g]
    assert len(ks) >= 2  # approach, grasp (the lowest frame, possibly the last) and end
    for k in ks:
        np.testing.assert_allclose(p1.X_ref[k], T @ p0.X_ref[k], atol=1e-12, rtol=0)
    # an object no segment acts on: keyframes of the others do not move
    u = [i for i, s in enumerate(p0.segments) if s.therblig is Therblig.USE][0]
    for k in [k for k in p0.keyframes if p0.seg[k] == u]:
        np.testing.assert_allclose(p1.X_ref[k], p0.X_ref[k], atol=1e-12, rtol=0)


def test_demonstration_satisfies_its_own_pose_families(demo, sp):
    problem = make_problem(demo, {})
    plan = build_plan(problem)
    for f in build_families(problem, plan, sp):
        if f.name.startswith(("keyframe", "path")):
            g, rows = evaluate_numeric(f, plan.q_demo, sp)
            viol, _ = f.measure(g, rows.lb, rows.ub)
            assert viol.max(initial=0.0) < 1e-6, f.name


def test_gripper_events_at_grasp_and_release_ends(plan):
    acts = [(a, o) for _, a, o in plan.events]
    assert acts == [("close", "stamp"), ("open", "stamp")]
    for k, a, _ in plan.events:
        s = plan.knot_segments[plan.seg[k]]
        assert k == s.stop - 1
        assert s.therblig is (Therblig.GRASP if a == "close" else Therblig.RELEASE)


def test_object_clearance_rows_equal_a_brute_force_loop(sp):
    """The vectorised pairs (sphere centre, obstacle of its knot) give, row by row, the distance of a
    plain loop over the centres and their knots' obstacles (cluttered layout), followed by the held
    object's spheres against the robot's base column at every knot that holds it. Against a Use's target
    (a held tool's) the spheres rigid with the hand are bounded at what the reference does: the hand's no
    deeper than its gap there, the tool's less the path tolerances' reach."""
    import casadi as ca

    from tbbf_planner.transfer.clearance import BASE_COLUMN, ObjectClearance, _centres, _NoHeld

    d = _generated("paper_stamping", "com", 0, 0, 30.0)
    o = d.scene_obj().object("stamp")
    plan = build_plan(make_problem(d, {"stamp": [o.x - 0.04, o.y + 0.03, o.yaw + 0.2]}))
    f = [f for f in build_families(make_problem(d, {"stamp": [o.x - 0.04, o.y + 0.03, o.yaw + 0.2]}), plan, sp)
         if isinstance(f, ObjectClearance)][0]
    Q = plan.q_demo
    g, rows = evaluate_numeric(f, Q, sp)
    assert g.size > 100
    Qd = ca.DM(Q.T)
    knots = np.array([k for k in range(plan.n) if plan.obstacles[k]], dtype=int)
    no_held = np.array([plan.held[k].shape[0] == 0 for k in knots], bool)
    free = knots[plan.held_vs_table[knots] | (plan.hand_vs_table[knots] & no_held)]
    contact = np.setdiff1d(knots, free)
    # free knots: every sphere at the clearance; contact knots: the arm's at the clearance, the hand's
    # (and fingers') and the held object's out of the objects
    S = sp.n_spheres
    parts = [(p, lb) for p, lb in ((_centres(Qd, sp, plan, free, None) if free.size else None, 0.01),
                                   (_centres(Qd, sp, _NoHeld(plan), contact, ~f.hand) if contact.size else None, 0.01),
                                   (_centres(Qd, sp, _NoHeld(plan), contact, f.hand) if contact.size else None, 0.0),
                                   (_centres(Qd, sp, plan, contact, np.zeros(S, bool)) if contact.size else None, 0.0))
             if p is not None and p[2].size]
    held = np.array([k for k in range(plan.n) if plan.held[k].shape[0]], dtype=int)
    assert held.size
    base = _centres(Qd, sp, plan, held, np.zeros(sp.n_spheres, bool))
    parts.append((base, 0.01))
    C = np.hstack([np.asarray(p[0]) for p, _ in parts])
    r = np.concatenate([p[1] for p, _ in parts])
    kn = np.concatenate([p[2] for p, _ in parts])
    it = np.concatenate([p[3] for p, _ in parts])
    lbs = np.concatenate([np.full(p[2].size, lb) for p, lb in parts])
    on_base = np.arange(kn.size) >= kn.size - base[2].size
    X_WE = sp.kin.fk_batch(Q)
    wrist = f.wrist
    ref, ref_k, ref_lb, ref_o = [], [], [], []
    for m in range(kn.size):
        k = kn[m]
        for ob in ((BASE_COLUMN,) if on_base[m] else plan.obstacles[k]):
            ref.append(float(ob.signed_distance(C[:, m])[0]) - r[m])
            ref_k.append(k)
            lb = lbs[m]
            if (not on_base[m] and k in contact and plan.use_target[k] == ob.name
                    and (it[m] >= S or wrist[it[m]])):
                p_ES = X_WE[k, :3, :3].T @ (C[:, m] - X_WE[k, :3, 3])  # rigid with the TCP
                at_ref = float(ob.signed_distance(plan.X_ref[k, :3, :3] @ p_ES + plan.X_ref[k, :3, 3])[0]) - r[m]
                reach = plan.path_tol[0] + plan.path_tol[1] * np.linalg.norm(p_ES) if it[m] >= S else 0.0
                lb = min(lb, at_ref - reach)
            ref_lb.append(lb)
            ref_o.append(ob.name)
    np.testing.assert_allclose(g, ref, atol=1e-8, rtol=0)
    np.testing.assert_array_equal(rows.knot, ref_k)
    np.testing.assert_allclose(rows.lb, ref_lb, atol=1e-9, rtol=0)
    assert list(rows.other) == ref_o and len(set(ref_o)) > 2  # each row names the object it keeps off
    assert (rows.lb == 0.0).any() and (rows.lb == 0.01).any()
    floored = np.asarray(ref_lb) < 0.0  # the stamp in the ink pad and on the paper
    assert floored.any() and all(plan.use_target[k] == o for k, o in zip(rows.knot[floored], rows.other[floored]))



@pytest.mark.parametrize("lifted", [False, True])
def test_clearance_rows_in_numpy_equal_the_solver_expressions(sp, lifted):
    """Numbers take a numpy path through the clearance families (the report, the active set, the warm
    start); the solver gets CasADi expressions of the same code, plain or lifted (the kinematics as
    symbols, :meth:`SymbolicPanda.bind`). Both give the same rows, held object included (cluttered
    layout, the stamp carried), at an arbitrary configuration path."""
    import casadi as ca

    from tbbf_planner.transfer.constraints import ObjectClearance

    d = _generated("paper_stamping", "com", 0, 0, 30.0)
    o = d.scene_obj().object("stamp")
    prob = make_problem(d, {"stamp": [o.x - 0.04, o.y + 0.03, o.yaw + 0.2]})
    plan = build_plan(prob)
    assert any(h.shape[0] for h in plan.held) and any(plan.obstacles)
    rng = np.random.default_rng(0)
    Qn = plan.q_demo + rng.normal(0.0, 0.05, plan.q_demo.shape)
    for fam in (ObjectClearance(plan, sp, 0.01), TableClearance(plan, sp, 0.01)):
        g_num, rows = evaluate_numeric(fam, Qn, sp)
        assert isinstance(fam.evaluate(ca.DM(Qn.T), sp).g, np.ndarray)  # the numpy path was taken
        X = ca.MX.sym("q", 7, plan.n)
        if lifted:
            Yc = ca.MX.sym("y", sp.ny_chain, plan.n)
            sp.bind(X, Yc)
            try:
                sym = fam.evaluate(X, sp)
            finally:
                sp.unbind()
            g_sym = ca.Function("g", [X, Yc], [sym.g])(Qn.T, sp.mapped("knot_chain", plan.n)(Qn.T))
        else:
            sym = fam.evaluate(X, sp)
            g_sym = ca.Function("g", [X], [sym.g])(Qn.T)
        np.testing.assert_allclose(np.asarray(g_sym).ravel(), g_num, atol=1e-12, rtol=0)
        np.testing.assert_array_equal(sym.knot, rows.knot)
        np.testing.assert_array_equal(sym.lb, rows.lb)
        assert rows.other is None or list(sym.other) == list(rows.other)


def test_obstacles_bound_boxes_by_rectangles_and_round_objects_by_circles():
    """A 19 x 7 cm box turned 0.4 rad is its own rectangle (not a 10-cm disc); a can is its circle; the
    reference distance is exact on analytic points (outside a face, beyond a corner, above, inside)."""
    from tbbf_planner.scene import ObjectSpec
    from tbbf_planner.transfer.retarget import _object_box

    yaw = 0.4
    X = np.eye(4)
    X[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    X[:3, 3] = [0.5, 0.1, 0.0]
    box = _object_box(ObjectSpec(name="cereal", shape="box", size=(0.19, 0.07, 0.25), mass=0.4), X)
    assert box.corner == 0.0 and np.allclose(np.sort(box.half), [0.035, 0.095], atol=1e-9)
    assert np.allclose(box.xy, [0.5, 0.1], atol=1e-9) and box.height == pytest.approx(0.25)
    ex, ey = X[:3, 0], X[:3, 1]  # the box's own axes in the world
    c0 = np.array([0.5, 0.1, 0.1])
    pts = np.array([c0 + 0.095 * ex + 0.02 * ex,  # 2 cm off the short face
                    c0 + 0.095 * ex + 0.035 * ey + 0.03 * ex + 0.04 * ey,  # beyond a corner: 5 cm
                    c0 + np.array([0, 0, 0.15 + 0.03]),  # 3 cm above the top's centre
                    c0 + 0.01 * ey])  # inside: 2.5 cm from the long face
    np.testing.assert_allclose(box.signed_distance(pts), [0.02, 0.05, 0.03, -0.025], atol=1e-9)
    assert box.radius == pytest.approx(np.hypot(0.095, 0.035))
    can = _object_box(ObjectSpec(name="can", shape="cylinder", size=(0.033, 0.12), mass=0.35), X)
    assert can.corner == pytest.approx(can.half[0]) and can.half[0] == pytest.approx(can.half[1])
    assert 0.033 <= can.radius < 0.0335
    d = can.signed_distance(np.array([[0.5 + can.radius + 0.01, 0.1, 0.05]]))
    assert d[0] == pytest.approx(0.01)


def test_retreat_knots_follow_each_release_and_rows_are_the_upward_cone(sp):
    """Each transport after a Release starts with retreat knots tied to that Release's last knot; a
    retreat row is ``max(slope h + slack - d, h - height)`` of the TCP's rise ``h`` and horizontal
    distance ``d`` from the reference place position (checked against forward kinematics)."""
    from tbbf_planner.transfer.constraints import Retreat, evaluate_numeric

    d = _generated("spoon_tilting", "sim", 0, 0, 60.0)
    o = d.scene_obj().object("spoon")
    prob = make_problem(d, {"spoon": [o.x + 0.03, o.y - 0.02, o.yaw]})
    plan = build_plan(prob)
    # the spoon is put back once: the transport's knots up to the hand's demonstrated rise of 1.5
    # retreat heights are retreat knots of that Release
    assert plan.retreat.shape[0] >= 2 and np.unique(plan.retreat[:, 1]).size == 1
    k_r = plan.retreat[:, 0]
    np.testing.assert_array_equal(k_r, np.arange(k_r[0], k_r[-1] + 1))
    assert k_r[0] == plan.retreat[0, 1] + 1
    for k, k0 in plan.retreat:
        assert plan.knot_segments[plan.seg[k0]].therblig is Therblig.RELEASE and k0 == plan.knot_segments[plan.seg[k0]].stop - 1
        assert plan.knot_segments[plan.seg[k]].therblig in (Therblig.TRANSPORT_EMPTY, Therblig.TRANSPORT_LOADED)
    f = Retreat(plan, 0.03, 0.5)
    g, rows = evaluate_numeric(f, plan.q_demo, sp)
    K = plan.retreat.shape[0]
    np.testing.assert_array_equal(rows.knot, np.r_[plan.retreat[:, 0], plan.retreat[-1, 0]])
    np.testing.assert_array_equal(rows.item, np.r_[np.zeros(K, int), 1])
    # the last retreat knot has backed off the height: its rise minus the height
    k, k0 = plan.retreat[-1]
    e = sp.kin.fk(plan.q_demo[k])[:3, 3] - plan.X_ref[k0, :3, 3]
    assert abs(g[K] - (e @ -plan.X_ref[k0, :3, 2] - 0.03)) < 1e-9
    for gi, (k, k0) in zip(g, plan.retreat):
        e = sp.kin.fk(plan.q_demo[k])[:3, 3] - plan.X_ref[k0, :3, 3]
        u = -plan.X_ref[k0, :3, 2]  # back along the approach axis (up for a hand pointing down)
        h = e @ u
        dist = np.linalg.norm(e - h * u)
        assert abs(gi - (0.5 * h + Retreat.SLACK * max(1.0, h / 0.03) - dist)) < 1e-9
    # narrower along the fingers' closing axis: that component of the offset weighs slope / finger slope
    f2 = Retreat(plan, 0.03, 0.5, 0.1)
    g2, _ = evaluate_numeric(f2, plan.q_demo, sp)
    for gi, (k, k0) in zip(g2, plan.retreat):
        e = sp.kin.fk(plan.q_demo[k])[:3, 3] - plan.X_ref[k0, :3, 3]
        u, y = -plan.X_ref[k0, :3, 2], plan.X_ref[k0, :3, 1]
        h = e @ u
        r = e - h * u
        dist = np.sqrt(r @ r - (r @ y) ** 2 + (5.0 * (r @ y)) ** 2)
        assert abs(gi - (0.5 * h + Retreat.SLACK * max(1.0, h / 0.03) - dist)) < 1e-9
    assert Retreat(plan, 0.0, 0.5).knots.size == 0  # height 0: no retreat


def test_interval_clearance_is_the_distance_at_the_chord_samples(sp):
    """Between two Transport knots the check evaluates the object-, table- and self-clearance rows at the
    chord's samples: per interval, the smallest distance of a plain loop over the arm and held-object
    spheres at ``(q_k + q_(k+1)) / 2``; intervals of other segments are not checked (inf). Near a
    transport's ends the held object keeps out of the objects (bound 0) and no lower over the table than
    the reference puts it at either knot."""
    from tbbf_planner.transfer.constraints import interval_clearance
    from tbbf_planner.transfer.retarget import TRANSPORT

    d = _generated("paper_stamping", "com", 0, 0, 30.0)
    o = d.scene_obj().object("stamp")
    plan = build_plan(make_problem(d, {"stamp": [o.x - 0.04, o.y + 0.03, o.yaw + 0.2]}))
    Q = plan.q_demo
    gaps = interval_clearance(plan, sp, Q, 0.01, samples=(0.5,))
    radii = np.array([s.radius for s in sp.sphere_list])
    hand = np.array([s.link in HAND_LINKS for s in sp.sphere_list])
    hand7 = np.array([s.link in ("panda_hand", "panda_link7") for s in sp.sphere_list])
    finger = hand & ~np.array([s.link == "panda_hand" for s in sp.sphere_list])
    checked = with_objects = held_floors = 0
    for k in range(plan.n - 1):
        transport = plan.seg[k] == plan.seg[k + 1] and plan.segments[plan.seg[k]].therblig in TRANSPORT
        if not transport:
            assert np.isinf(gaps[k])
            continue
        q = 0.5 * (Q[k] + Q[k + 1])
        C0 = np.asarray(sp.spheres(q))
        C, r = C0, radii
        hand_free = plan.hand_vs_table[k] and plan.hand_vs_table[k + 1]
        free = (plan.held_vs_table[k] and plan.held_vs_table[k + 1]) or (hand_free and plan.held[k].shape[0] == 0)
        T = sp.kin.fk(q)
        Ch = T[:3, :3] @ plan.held[k][:, :3].T + T[:3, 3:4] if plan.held[k].shape[0] else np.zeros((3, 0))
        if free and plan.held[k].shape[0]:
            C = np.hstack([C, Ch])
            r = np.concatenate([r, plan.held[k][:, 3]])
        # near a contact the hand's spheres only have to stay out of the objects (lower bound 0)
        slack = np.zeros(C.shape[1])
        if not free:
            slack[:sp.n_spheres] = 0.01 * hand
        if not free and Ch.shape[1]:  # the held object near a transport's end: out of the objects
            C = np.hstack([C, Ch])
            r = np.concatenate([r, plan.held[k][:, 3]])
            slack = np.concatenate([slack, np.full(Ch.shape[1], 0.01)])
        best = np.inf
        for ob in plan.obstacles[k]:
            best = min(best, float((ob.signed_distance(C.T) - r + slack).min()))
        with_objects += bool(plan.obstacles[k])
        if Ch.shape[1] and not (plan.held_vs_table[k] and plan.held_vs_table[k + 1]):
            # over the table no lower than the reference at the lower of the two knots (at most the clearance)
            H = plan.held[k]
            floor = np.full(H.shape[0], 0.01)
            for j in (k, k + 1):
                if not plan.held_vs_table[j]:
                    z_ref = plan.X_ref[j, 2, :3] @ H[:, :3].T + plan.X_ref[j, 2, 3] - H[:, 3]
                    floor = np.minimum(floor, z_ref)
            best = min(best, float((Ch[2] - H[:, 3] - floor + 0.01).min()))
            held_floors += 1
        # the table: every sphere above it by the clearance; near a contact the hand and link 7 only
        # out of it, the fingers unchecked
        if hand_free:
            z, rr = C0[2], radii
            if plan.held_vs_table[k] and plan.held_vs_table[k + 1] and Ch.shape[1]:
                z, rr = np.concatenate([z, Ch[2]]), np.concatenate([rr, plan.held[k][:, 3]])
            best = min(best, float((z - rr).min()))
        else:
            arm = ~hand7 & ~finger
            best = min(best, float((C0[2, arm] - radii[arm]).min()),
                       float((C0[2, hand7] - radii[hand7] + 0.01).min()))
        # the arm's far-apart links (three joints or more) apart, and the held object off links 3 and 4
        joints = np.array([s.joint for s in sp.sphere_list])
        for a in range(sp.n_spheres):
            for b in range(a + 1, sp.n_spheres):
                if joints[b] - joints[a] >= 3:
                    best = min(best, float(np.linalg.norm(C0[:, a] - C0[:, b]) - radii[a] - radii[b]))
            if joints[a] in (3, 4) and Ch.shape[1]:
                best = min(best, float((np.linalg.norm(Ch - C0[:, a:a + 1], axis=0) - plan.held[k][:, 3]
                                        - radii[a]).min()))
        assert abs(gaps[k] - best) < 1e-8, k
        checked += 1
    assert checked > 10 and with_objects > 10 and held_floors > 2


def test_refined_knot_is_tied_to_the_chord_it_splits(demo, sp):
    from tbbf_planner.transfer.constraints import RefinedKnot

    prob = make_problem(demo, {})
    plan0 = build_plan(prob)
    k = int(np.flatnonzero(np.diff(plan0.frames) >= 4)[0])
    fa, fb = int(plan0.frames[k]), int(plan0.frames[k + 1])
    plan = build_plan(prob, refine=[(fa, (fa + fb) // 2, fb)])
    assert plan.n == plan0.n + 1
    np.testing.assert_array_equal(plan.ties, [[k, k + 1, k + 2]])
    Q = np.array(plan.q_demo, dtype=float)
    Q[k + 1] = 0.5 * (Q[k] + Q[k + 2]) + 0.01
    g, rows = evaluate_numeric(RefinedKnot(plan), Q, sp)
    np.testing.assert_allclose(g, 0.01, atol=1e-12)
    np.testing.assert_array_equal(rows.knot, np.full(7, k + 1))
    with pytest.raises(ValueError, match="not knots"):
        build_plan(prob, refine=[(fa + 1, fa + 2, fb)])
